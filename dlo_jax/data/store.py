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

import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dlo_jax import faults

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
FIELDS = ("traj_id", "waypoints", "capsule_pos", "tcp_pose", "tcp_vel")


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


def write_npy_atomic(path: Path, array: np.ndarray) -> None:
    _write_atomic(path, "wb", lambda f: np.save(f, np.ascontiguousarray(array)))


def read_json(path: Path, error: type[Exception], missing: str, what: str = "") -> dict:
    """Reads a JSON file; a missing or corrupt one raises ``error`` naming the file."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise error(f"{path}: {missing}") from None
    except json.JSONDecodeError as e:
        raise error(f"{path}: corrupt{' ' + what if what else ''} ({e})") from None


def read_manifest(root: Path) -> dict:
    return read_json(Path(root) / MANIFEST, DatasetError, "no dataset manifest here", "manifest")


def write_shard(root: Path, index: int, arrays: dict[str, np.ndarray]) -> dict:
    """Writes one shard atomically; returns its manifest entry."""
    shards = Path(root) / "shards"
    shards.mkdir(parents=True, exist_ok=True)
    name = f"{index:05d}"
    tmp = shards / f".{name}.tmp{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    files = {}
    for k in FIELDS:
        p = tmp / f"{k}.npy"
        with open(p, "wb") as f:
            np.save(f, np.ascontiguousarray(arrays[k]))
            f.flush()
            os.fsync(f.fileno())
        files[k] = sha256(p)
    faults.point()
    final = shards / name
    if final.exists():  # left by a run killed between rename and manifest update
        shutil.rmtree(final)
    os.replace(tmp, final)
    faults.point()
    return {"index": index, "name": name, "n": int(len(arrays["traj_id"])), "sha256": files}


def clean_temporaries(root: Path) -> None:
    shards = Path(root) / "shards"
    if shards.exists():
        for p in shards.glob(".*.tmp*"):
            shutil.rmtree(p, ignore_errors=True)


@dataclass(frozen=True)
class Dataset:
    """A loaded dataset: arrays over all trajectories, and the manifest.

    traj_id [N], waypoints [N, W+1, 4], capsule_pos [N, T, n_capsules, 3],
    tcp_pose [N, T, 4], tcp_vel [N, T, 4] (float32, SI units); ``model_state()`` gives
    the paper's representation.
    """

    path: Path
    manifest: dict
    traj_id: np.ndarray
    waypoints: np.ndarray
    capsule_pos: np.ndarray
    tcp_pose: np.ndarray
    tcp_vel: np.ndarray

    @property
    def sample_dt(self) -> float:
        c = self.manifest["config"]
        return c["dataset"]["record_every"] * c["sim"]["timestep"]

    def model_state(self) -> dict:
        from dlo_jax.config import RepresentationConfig
        from dlo_jax.data.representation import model_state

        rep = RepresentationConfig(**self.manifest["config"]["dataset"]["representation"])
        return model_state(self.capsule_pos, self.tcp_pose, self.tcp_vel, rep, self.sample_dt)

    def __len__(self) -> int:
        return len(self.traj_id)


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
    parts: dict[str, list] = {k: [] for k in FIELDS}
    for entry in man["shards"]:
        for k in FIELDS:
            p = root / "shards" / entry["name"] / f"{k}.npy"
            if not p.exists():
                raise DatasetError(f"{p}: missing shard file")
            if verify and sha256(p) != entry["sha256"][k]:
                raise DatasetError(f"{p}: checksum mismatch (file altered or truncated)")
            try:
                a = np.load(p, mmap_mode="r" if mmap else None)
            except Exception as e:  # truncated headers and the like
                raise DatasetError(f"{p}: unreadable ({e})") from None
            parts[k].append(a)
    arrays = {k: (v[0] if len(v) == 1 else np.concatenate(v)) for k, v in parts.items()}
    for k in ("capsule_pos", "tcp_pose", "tcp_vel"):
        if not np.isfinite(arrays[k]).all():
            raise DatasetError(f"{root}: field {k} holds non-finite values")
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
