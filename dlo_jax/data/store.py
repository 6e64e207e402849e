"""Dataset directory: fixed id-range shards of ``.npy`` files and a JSON manifest.

Layout::

    <dir>/manifest.json          config, hash, seed, counts, versions, shard list
    <dir>/shards/00003/<field>.npy

Shard s holds the accepted trajectories among ids [s * shard_size, (s+1) * shard_size).
A shard is written to a temporary directory and renamed into place, then the manifest
(itself written to a temporary file and renamed) records it with the sha256 of each file:
a shard is complete exactly when the manifest lists it, so a killed run leaves at most a
stray temporary directory that the next run deletes.
"""
from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlo_jax import faults
from dlo_jax.config import (ConfigError, DatasetConfig, RepresentationConfig, SimConfig,
                            cable_values, config_hash, randomized_sim)
from dlo_jax.data.representation import model_state
from dlo_jax.sim.model import node_dim

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
FIELDS = ("traj_id", "waypoints", "capsule_pos", "tcp_pose", "tcp_vel")
# written only by the datasets that have them: params [n, P] float64, the cable parameters
# each trajectory drew (dataset.randomize; their names: the manifest's "param_names")
OPTIONAL_FIELDS = ("params",)


class DatasetError(RuntimeError):
    """A dataset directory is missing, corrupt or belongs to another config."""


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_atomic(path: Path, mode: str, write) -> None:
    """``write(file)`` into a temporary name beside ``path``, synced, then renamed: a
    reader sees the old file or the whole new one, never a part."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, mode) as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_json_atomic(path: Path, obj) -> None:
    _write_atomic(path, "w", lambda f: json.dump(obj, f, indent=1, sort_keys=True))


def write_text_atomic(path: Path, text: str) -> None:
    _write_atomic(path, "w", lambda f: f.write(text))


def write_npy_atomic(path: Path, array: np.ndarray) -> None:
    _write_atomic(path, "wb", lambda f: np.save(f, np.ascontiguousarray(array)))


MAX_JSON_BYTES = 64 << 20  # our JSON files are kilobytes; a manifest of 1e5 shards < 64 MB


def read_json(path: Path, error: type[Exception], missing: str, what: str = "") -> dict:
    """Reads a JSON object from a regular file of at most ``MAX_JSON_BYTES``; a missing,
    oversized or corrupt one (or a link to a device) raises ``error`` naming the file."""
    path = Path(path)
    try:
        if not path.is_file():  # follows links: /dev/zero is no regular file
            if path.exists():
                raise error(f"{path}: not a regular file")
            raise FileNotFoundError(path)
        if path.stat().st_size > MAX_JSON_BYTES:
            raise error(f"{path}: {path.stat().st_size} bytes, more than a JSON file of "
                        f"ours can be ({MAX_JSON_BYTES})")
        obj = json.loads(path.read_bytes().decode())
    except FileNotFoundError:
        raise error(f"{path}: {missing}") from None
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        why = "nested too deeply" if isinstance(e, RecursionError) else e
        raise error(f"{path}: corrupt{' ' + what if what else ''} ({why})") from None
    if not isinstance(obj, dict):
        raise error(f"{path}: corrupt{' ' + what if what else ''} (a JSON "
                    f"{type(obj).__name__}, not an object)")
    return obj


SEAL = "sha256"  # the key of a JSON file's checksum over the rest of itself


def _digest(obj: dict) -> str:
    body = {k: v for k, v in obj.items() if k != SEAL}
    blob = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def seal(obj: dict) -> dict:
    """``obj`` with its checksum (over everything else in it) under ``SEAL``."""
    return {**obj, SEAL: _digest(obj)}


def check_seal(obj: dict, path, error: type[Exception]) -> dict:
    """Verifies a sealed JSON object: a missing seal (deleted, or a file of a version
    before seals) is refused like a wrong one. Returns the object without its seal."""
    if not isinstance(obj, dict):
        raise error(f"{path}: corrupt (not a JSON object)")
    if SEAL not in obj:
        raise error(f"{path}: no checksum ({SEAL!r} missing: deleted, or written before "
                    "seals existed); regenerate it rather than trust it")
    if obj[SEAL] != _digest(obj):
        raise error(f"{path}: checksum mismatch (the file was edited or corrupted)")
    return {k: v for k, v in obj.items() if k != SEAL}


def write_manifest(root: Path, man: dict) -> None:
    write_json_atomic(Path(root) / MANIFEST, seal(man))


def read_manifest(root: Path) -> dict:
    path = Path(root) / MANIFEST
    return check_seal(read_json(path, DatasetError, "no dataset manifest here", "manifest"),
                      path, DatasetError)


def clean_stray_json(root: Path) -> None:
    """Removes the ``.<name>.tmp<pid>`` files ``write_json_atomic`` leaves when killed
    before its rename. Call only under the artifact's lock: a live writer's file is safe
    then, because every writer of ``root`` holds that lock."""
    root = Path(root)
    if root.is_dir():
        for p in root.glob(".*.tmp*"):
            if p.is_file():
                p.unlink(missing_ok=True)


def check_shard_list(root: Path, man: dict) -> None:
    """The manifest's shard list against itself: ids, names, counts, order, gaps."""
    path = Path(root) / MANIFEST
    try:
        shards, size = man["shards"], man["config"]["dataset"]["shard_size"]
        done, total = man["n_trajectories_done"], man["n_trajectories"]
    except (KeyError, TypeError) as e:
        raise DatasetError(f"{path}: corrupt manifest (lacks {e})") from None
    seen = set()
    for e in shards:
        try:
            i, name, n, ids = e["index"], e["name"], e["n"], e.get("ids")
            e["sha256"][FIELDS[0]]
        except (KeyError, TypeError) as err:
            raise DatasetError(f"{path}: corrupt shard entry {e!r} (lacks {err})") from None
        if i in seen:
            raise DatasetError(f"{path}: shard {i} is listed twice")
        seen.add(i)
        if name != f"{i:05d}":
            raise DatasetError(f"{path}: shard {i} is named {name!r}, not {i:05d}")
        if ids is not None and list(ids) != [i * size, (i + 1) * size - 1]:
            raise DatasetError(f"{path}: shard {i} lists ids {ids}, not "
                               f"[{i * size}, {(i + 1) * size - 1}] (dataset.shard_size={size})")
        if not 0 <= n <= size:
            raise DatasetError(f"{path}: shard {i} holds {n} trajectories, more than "
                               f"dataset.shard_size={size}")
    if sum(e["n"] for e in shards) != done:
        raise DatasetError(f"{path}: the shards hold {sum(e['n'] for e in shards)} trajectories, "
                           f"the manifest counts {done}")
    if man.get("complete"):
        # shards are filled in id order until enough are accepted: a complete dataset's
        # shards are 0 .. k-1, every one listed
        if sorted(seen) != list(range(len(shards))):
            missing = sorted(set(range(max(seen, default=-1) + 1)) - seen)
            raise DatasetError(f"{path}: complete, but shards {missing[:8]} are missing")
        if done != total:
            raise DatasetError(f"{path}: complete with {done} of {total} trajectories")


def write_shard(root: Path, index: int, arrays: dict[str, np.ndarray]) -> dict:
    """Writes one shard atomically; returns its manifest entry. A disk without room for
    it is refused before the shard is written, and a disk that fills while it is written
    ends in one DatasetError naming the file (the partial shard removed): the manifest
    still lists every complete shard, so the next run resumes."""
    shards = Path(root) / "shards"
    shards.mkdir(parents=True, exist_ok=True)
    name = f"{index:05d}"
    fields = FIELDS + tuple(f for f in OPTIONAL_FIELDS if f in arrays)
    kept = f"the dataset keeps the shards its {MANIFEST} lists"
    ensure_free(shards, sum(np.asarray(arrays[k]).nbytes + 256 for k in fields), DatasetError,
                f"shard {name}", kept)
    tmp = shards / f".{name}.tmp{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    files = {}
    for k in fields:
        p = tmp / f"{k}.npy"
        try:
            with open(p, "wb") as f:
                np.save(f, np.ascontiguousarray(arrays[k]))
                f.flush()
                os.fsync(f.fileno())
        except OSError as e:
            shutil.rmtree(tmp, ignore_errors=True)
            if not disk_full(e):
                raise
            raise DatasetError(f"{p}: the disk is full ({e.strerror or e}); {kept}: free "
                               "space and run the command again to resume") from None
        files[k] = sha256(p)
    faults.point()
    final = shards / name
    if final.exists():  # left by a run killed between rename and manifest update
        shutil.rmtree(final)
    os.replace(tmp, final)
    faults.point()
    return {"index": index, "name": name, "n": int(len(arrays["traj_id"])), "sha256": files,
            "bytes": {k: (final / f"{k}.npy").stat().st_size for k in fields}}


# a file system needs some room for its own metadata beyond what a write adds
DISK_MARGIN = 16 << 20


def free_bytes(path: Path) -> int:
    """Free bytes on the disk that holds ``path`` (or its nearest existing ancestor)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return shutil.disk_usage(p).free


def disk_full(e: BaseException) -> bool:
    """Whether ``e`` (or what caused it) is a full disk: ``OSError`` ENOSPC/EDQUOT, numpy's
    short write ("N requested and M written"), or a library's wrapped "No space left"."""
    while e is not None:
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            return True
        if "No space left" in str(e) or ("requested and" in str(e) and "written" in str(e)):
            return True
        e = e.__cause__ or e.__context__
    return False


def ensure_free(path: Path, need: int, error: type[Exception], what: str, kept: str) -> None:
    """Refuses (``error``, one line) to write ``need`` bytes at ``path`` on a disk with
    less free, before anything of it is written. ``kept``: what the artifact still holds."""
    free = free_bytes(path)
    if free < need + DISK_MARGIN:
        raise error(f"{path}: {free / 1e6:.4g} MB free on its disk, {what} needs "
                    f"~{(need + DISK_MARGIN) / 1e6:.4g} MB; {kept}: free space and run the "
                    "command again to resume")


def clean_temporaries(root: Path) -> None:
    clean_stray_json(root)
    shards = Path(root) / "shards"
    if shards.exists():
        for p in shards.glob(".*.tmp*"):
            shutil.rmtree(p, ignore_errors=True)


@dataclass(frozen=True)
class Dataset:
    """A loaded dataset: arrays over all trajectories, and the manifest.

    traj_id [N], waypoints [N, W+1, 4], capsule_pos [N, T, n_capsules, 3],
    tcp_pose [N, T, 4], tcp_vel [N, T, 4] (float32, SI units); ``model_state()`` gives
    the paper's representation (nodes in xyz for a spatial dataset). A domain-randomized
    dataset also has ``params [N, P]`` (float64), the cable parameters each trajectory
    drew, named by ``param_names``; otherwise ``params`` is None.
    """

    path: Path
    manifest: dict
    traj_id: np.ndarray
    waypoints: np.ndarray
    capsule_pos: np.ndarray
    tcp_pose: np.ndarray
    tcp_vel: np.ndarray
    params: np.ndarray | None = None

    @property
    def param_names(self) -> list[str]:
        """The columns of ``params`` (``dataset.randomize`` keys); [] if not randomized."""
        return list(self.manifest.get("param_names", []))

    @property
    def sample_dt(self) -> float:
        c = self.manifest["config"]
        return c["dataset"]["record_every"] * c["sim"]["timestep"]

    @property
    def sim(self) -> SimConfig:
        """The scene the dataset was generated with (each trajectory's own cable, if
        randomized: ``randomized_sim(ds.sim, its draws)``)."""
        return SimConfig.from_content(self.manifest["config"]["sim"])

    def cable_values(self, names) -> np.ndarray:
        """[N, P] float64: each trajectory's values of the cable parameters ``names``
        (``dataset.randomize`` keys; ``config.cable_values``): its stored draw where the
        key was randomized, else the value of the cable it was simulated with (for most
        keys the dataset's sim value; a key derived from drawn ones, EI = E pi r^4 / 4
        with only the radius drawn, follows them). An unrandomized dataset: constant
        columns."""
        names = list(names)
        base, drawn = self.sim, self.param_names
        rows = self.params if drawn else np.zeros((len(self), 0))
        out = np.empty((len(self), len(names)))
        for i, row in enumerate(rows):
            draws = dict(zip(drawn, map(float, row)))
            sim_i = randomized_sim(base, draws) if draws else base
            vals = cable_values(sim_i, names)
            out[i] = [draws.get(k, vals[k]) for k in names]
        return out

    def model_state(self) -> dict:

        rep = RepresentationConfig(**self.manifest["config"]["dataset"]["representation"])
        dim = node_dim(self.manifest["config"]["sim"]["model"])  # xyz for the spatial model
        return model_state(self.capsule_pos, self.tcp_pose, self.tcp_vel, rep, self.sample_dt,
                           dim)

    def __len__(self) -> int:
        return len(self.traj_id)


def _n_samples(c: dict) -> int:
    """Samples per trajectory of the manifest's config ``c``."""
    steps = int(round(c["dataset"]["duration"] / c["sim"]["timestep"]))
    return steps // c["dataset"]["record_every"] + 1


def _check_field(p: Path, k: str, a: np.ndarray, man: dict) -> None:
    """A shard array against what the manifest's config declares: its dtype and the
    shape of one trajectory (another cable's or precision's shard would load silently)."""
    c = man["config"]
    S, n = _n_samples(c), c["sim"]["cable"]["n_capsules"]
    want = {"capsule_pos": ((S, n, 3), np.float32), "tcp_pose": ((S, 4), np.float32),
            "tcp_vel": ((S, 4), np.float32),
            "params": ((len(man.get("param_names", ())),), np.float64)}.get(k)
    if k == "traj_id":
        ok = a.ndim == 1 and np.issubdtype(a.dtype, np.integer)
    elif k == "waypoints":
        ok = a.ndim == 3 and a.shape[2] == 4 and a.dtype == np.float32
    else:
        ok = want is not None and a.shape[1:] == want[0] and a.dtype == want[1]
    if not ok:
        what = f"[N, {', '.join(map(str, want[0]))}] {np.dtype(want[1])}" if want else "as written"
        raise DatasetError(f"{p}: {a.dtype} {list(a.shape)}, the manifest's config declares "
                           f"{what}")


def _check_config(root: Path, man: dict) -> None:
    """The manifest's config as valid as the one it was generated from (a resealed and
    rehashed manifest with a string time step would fail later, inside numpy)."""
    try:
        c = man["config"]
        if not (isinstance(c, dict) and isinstance(c["sim"], dict)
                and isinstance(c["dataset"], dict)):
            raise TypeError("config, config.sim and config.dataset must be objects")
        SimConfig.from_content(c["sim"])
        DatasetConfig.from_content(c["dataset"])
    except KeyError as e:
        raise DatasetError(f"{root / MANIFEST}: corrupt manifest config (lacks {e})") from None
    except ConfigError as e:  # before ValueError, which it is
        raise DatasetError(f"{root / MANIFEST}: its config is not a valid one ({e})") from None
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{root / MANIFEST}: corrupt manifest config ({e})") from None


def load_dataset(path, verify: bool = True, mmap: bool = True) -> Dataset:
    """Loads a complete dataset directory in one call.

    Each shard file is memory-mapped (``mmap=True``) and checked against the manifest's
    sha256 (``verify=True``); with one shard the arrays stay memory-mapped, with several
    they are concatenated. Raises DatasetError naming the offending file.
    """
    root = Path(path).expanduser()
    man = read_manifest(root)
    if man.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{root / MANIFEST}: format_version {man.get('format_version')} "
                           f"is not {FORMAT_VERSION}")
    if not man.get("complete"):
        raise DatasetError(f"{root}: dataset is incomplete ({man.get('n_trajectories_done', 0)}"
                           f" of {man['n_trajectories']}); rerun the generation command to finish it")
    # the config it was generated with, against the hash that names it: an edited value
    # (record_every changes sample_dt) would otherwise be believed
    if config_hash(man.get("config")) != man.get("config_hash"):
        raise DatasetError(f"{root / MANIFEST}: its config does not hash to its config_hash "
                           f"{man.get('config_hash')} (edited?)")
    _check_config(root, man)
    check_shard_list(root, man)
    size = man["config"]["dataset"]["shard_size"]
    fields = FIELDS + (("params",) if "param_names" in man else ())
    parts: dict[str, list] = {k: [] for k in fields}
    for entry in man["shards"]:
        for k in fields:
            if k not in entry["sha256"]:
                raise DatasetError(f"{root / MANIFEST}: shard {entry['name']} lacks field {k}")
            p = root / "shards" / entry["name"] / f"{k}.npy"
            if not p.exists():
                raise DatasetError(f"{p}: missing shard file")
            if p.is_symlink() or not p.is_file():  # a link to a device would be read forever
                raise DatasetError(f"{p}: not a regular file (a link or a device)")
            sizes = entry.get("bytes") or {}
            declared = sizes.get(k) if isinstance(sizes, dict) else -1  # -1: never a size
            if declared is not None and p.stat().st_size != declared:  # before reading it
                raise DatasetError(f"{p}: {p.stat().st_size} bytes, the manifest lists "
                                   f"{declared} (file altered or truncated)")
            if verify and sha256(p) != entry["sha256"][k]:
                raise DatasetError(f"{p}: checksum mismatch (file altered or truncated)")
            try:
                a = np.load(p, mmap_mode="r" if mmap else None)
            except Exception as e:  # truncated headers and the like
                raise DatasetError(f"{p}: unreadable ({e})") from None
            if len(a) != entry["n"]:
                raise DatasetError(f"{p}: holds {len(a)} trajectories, the manifest lists "
                                   f"{entry['n']}")
            _check_field(p, k, a, man)
            parts[k].append(a)
        # a shard's ids lie in its own range: a copy of another shard (checksums and all)
        # holds the other's ids
        ids = parts["traj_id"][-1]
        lo, hi = entry["index"] * size, (entry["index"] + 1) * size
        if len(ids) and not ((ids >= lo) & (ids < hi)).all():
            raise DatasetError(f"{root / 'shards' / entry['name']}: holds trajectory ids "
                               f"{int(ids.min())}..{int(ids.max())}, outside shard "
                               f"{entry['index']}'s [{lo}, {hi})")
    arrays = {k: (v[0] if len(v) == 1 else np.concatenate(v)) for k, v in parts.items()}
    if len(np.unique(arrays["traj_id"])) != len(arrays["traj_id"]):
        raise DatasetError(f"{root}: a trajectory id occurs twice")
    for k in ("waypoints", "capsule_pos", "tcp_pose", "tcp_vel") + fields[len(FIELDS):]:
        if not np.isfinite(arrays[k]).all():
            raise DatasetError(f"{root}: field {k} holds non-finite values")
    S = _n_samples(man["config"])
    if arrays["tcp_pose"].shape[1:2] != (S,):
        raise DatasetError(f"{root}: trajectories of {arrays['tcp_pose'].shape[1]} samples, "
                           f"the manifest's config records {S}")
    return Dataset(root, man, **arrays)


def versions() -> dict:
    import importlib.metadata as md

    out = {}
    for p in ("dlo_jax", "mujoco", "mujoco-mjx", "jax", "numpy"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")
