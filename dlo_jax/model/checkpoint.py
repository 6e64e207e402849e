"""Checkpoints of a model directory (Orbax), with the model config as JSON beside them.

    <dir>/config.json   model, train and data config, dataset hash, sample dt, n_nodes
    <dir>/norm.json     the training split's normalisation statistics
    <dir>/latest/<epoch>/  weights + optimizer state after the last finished epoch
    <dir>/best/<epoch>/    weights of the best validation loss so far
    <dir>/state.json    epoch, best validation loss, history (written after each save)

``load_model(dir)`` rebuilds the dynamics from these files alone. ``state.json``, written
last and atomically after each epoch, is the checkpoint's manifest: it commits the sha256
of every weight step (``weights_sha256``) and of ``config.json`` and ``norm.json``
(``files_sha256``), and carries a sha256 over itself (``store.seal``), as the other JSON
files do. ``verify`` checks the whole set before any array is used (load, resume): a
file swapped in from another run, or one without its commitment, is refused.
"""
from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax import faults
from dlo_jax.config import MAX_NODES, ConfigError, ModelConfig, config_hash
from dlo_jax.data.store import (check_seal, clean_stray_json, disk_full, ensure_free,
                                read_json, seal, sha256, write_json_atomic)
from dlo_jax.model.networks import COND_FIELDS, Normalizer


class CheckpointError(RuntimeError):
    """A checkpoint directory is missing, corrupt or belongs to another config."""


# the fields of config.json that its "hash" is computed over (train_stage.model_meta)
_META_KEY = ("model", "train", "dataset_hash", "n_nodes", "dt")
# the files besides the weights that state.json binds to them
BOUND_FILES = ("config.json", "norm.json")


def _norm_to_json(norm) -> dict:
    """The statistics as JSON lists; an unconditioned model's (empty) cond_* are left out,
    so its norm.json (and a card's "norm") is what it was before they existed."""
    return {k: np.asarray(getattr(norm, k)).tolist() for k in norm.__dataclass_fields__
            if norm.n_cond or k not in COND_FIELDS}


def _norm_from_json(d: dict, where="norm.json"):
    """Normalisation statistics -> Normalizer; refuses missing, non-finite or (for the
    standard deviations) non-positive values, which would scale every prediction wrongly.
    The cond_* statistics are all there (a conditioned model, P each) or none (-> empty)."""
    base = set(Normalizer.__dataclass_fields__) - set(COND_FIELDS)
    fields = base | (set(COND_FIELDS) if isinstance(d, dict) and set(COND_FIELDS) & set(d)
                     else set())
    if not isinstance(d, dict) or set(d) != fields:
        have = sorted(d) if isinstance(d, dict) else type(d).__name__
        raise CheckpointError(f"{where}: expected the statistics {sorted(fields)}, found {have}")
    out = {}
    for k, v in d.items():
        try:
            a = np.asarray(v, np.float64)
        except (TypeError, ValueError):
            raise CheckpointError(f"{where}: {k} is not a list of numbers") from None
        if a.ndim != 1 or not a.size or not np.isfinite(a).all():
            raise CheckpointError(f"{where}: {k} holds non-finite or no values")
        if k.endswith("_std") and not (a > 0).all():
            raise CheckpointError(f"{where}: {k} holds a standard deviation <= 0")
        out[k] = jnp.asarray(a, jnp.float32)
    if "cond_mean" in out:
        sizes = {k: int(out[k].shape[0]) for k in COND_FIELDS}
        if len(set(sizes.values())) != 1:
            raise CheckpointError(f"{where}: the cond statistics differ in length ({sizes})")
        if not (out["cond_min"] <= out["cond_max"]).all():
            raise CheckpointError(f"{where}: cond_min exceeds cond_max")
    return Normalizer(**out)


def read_meta(root) -> dict:
    """A checkpoint's config.json, its seal and its config hash checked, and the model it
    declares (architecture, node count, sample interval) valid and bounded: every reader
    (load, ``train.init_from``, the CLI's ``checkpoint=``) sees a checked one."""
    path = Path(root) / "config.json"
    meta = check_seal(read_json(path, CheckpointError, "missing; is it a model checkpoint?"),
                      path, CheckpointError)
    if "hash" in meta and all(k in meta for k in _META_KEY):
        if config_hash({k: meta[k] for k in _META_KEY}) != meta["hash"]:
            raise CheckpointError(f"{path}: its config does not hash to its hash "
                                  f"{meta['hash']} (edited?)")
    check_declared_model(meta, path)
    return meta


MAX_DECLARED_WEIGHTS = 1e9  # layers x hidden^2; the paper's biLSTM: 2e5


def check_declared_model(meta: dict, path) -> None:
    """``meta``'s model config, ``n_nodes`` and ``dt`` valid, else a CheckpointError."""
    try:
        m = ModelConfig(**meta["model"])
        m.validate()
        n_nodes, dt = meta["n_nodes"], meta["dt"]
    except KeyError as e:
        raise CheckpointError(f"{path}: lacks {e}") from None
    except (TypeError, ConfigError) as e:
        raise CheckpointError(f"{path}: no valid model config ({e})") from None
    if m.layers * m.hidden ** 2 > MAX_DECLARED_WEIGHTS:  # XLA would abort allocating them
        raise CheckpointError(f"{path}: model.hidden={m.hidden}, model.layers={m.layers}: "
                              f"~{m.layers * m.hidden ** 2:.2g} weights, more than any "
                              f"checkpoint of ours ({MAX_DECLARED_WEIGHTS:.0g})")
    if (isinstance(n_nodes, bool) or not isinstance(n_nodes, int)
            or not 1 <= n_nodes <= MAX_NODES):
        raise CheckpointError(f"{path}: n_nodes={n_nodes!r}, expected an integer in "
                              f"[1, {MAX_NODES}]")
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0 < dt < 10:
        raise CheckpointError(f"{path}: dt={dt!r}, expected a sample interval in (0, 10) s")


def read_norm(root):
    path = Path(root) / "norm.json"
    d = check_seal(read_json(path, CheckpointError, "missing; is it a model checkpoint?"),
                   path, CheckpointError)
    return _norm_from_json(d, path)


def file_sums(path: Path) -> dict:
    """{relative name: sha256} of every file below ``path``."""
    return {str(p.relative_to(path)): sha256(p)
            for p in sorted(q for q in Path(path).rglob("*") if q.is_file())}


def tree_sha256(path: Path, sums: dict | None = None) -> str:
    """sha256 over every file below ``path``: over its ``file_sums`` (names and their
    sums, in name order; pass ``sums`` to hash the files only once)."""
    sums = file_sums(path) if sums is None else sums
    return hashlib.sha256(json.dumps(sorted(sums.items())).encode()).hexdigest()


class Checkpoints:
    def __init__(self, root):
        self.root = Path(root).expanduser()

    def _manager(self, name: str):
        import orbax.checkpoint as ocp

        opts = ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
        return ocp.CheckpointManager((self.root / name).absolute(), options=opts)

    def claim(self, meta: dict) -> None:
        """Writes config.json, or checks that an existing one matches ``meta``."""
        path = self.root / "config.json"
        clean_stray_json(self.root)  # under the train lock: left by a killed writer
        if path.exists():
            old = read_meta(self.root)
            if old.get("hash") != meta.get("hash"):
                raise CheckpointError(
                    f"{path}: checkpoint of another config (hash {old.get('hash')}, expected "
                    f"{meta.get('hash')}); not overwriting it")
            return
        self.root.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, seal(meta))

    def latest_epoch(self):
        if not (self.root / "state.json").exists():
            return None
        return self.info()["epoch"]

    def info(self) -> dict:
        path = self.root / "state.json"
        return check_seal(read_json(path, CheckpointError, "no finished epoch in this checkpoint"),
                          path, CheckpointError)

    def verify_files(self, info: dict) -> None:
        """``config.json`` and ``norm.json`` byte for byte against ``state.json`` (``info``)."""
        state = self.root / "state.json"
        files = info.get("files_sha256")
        if not isinstance(files, dict) or set(files) != set(BOUND_FILES):
            raise CheckpointError(f"{state}: commits no checksum of {' and '.join(BOUND_FILES)} "
                                  "(written before checkpoints bound their files, or edited); "
                                  f"delete {self.root} and train again")
        for name in BOUND_FILES:
            p = self.root / name
            if p.is_symlink() or not p.is_file():
                raise CheckpointError(f"{p}: {'missing' if not p.exists() else 'not a regular file'}"
                                      f" (state.json commits it)")
            if sha256(p) != files[name]:
                raise CheckpointError(f"{p}: not the file these weights were saved with (its "
                                      "sha256 differs from state.json's: swapped in from "
                                      "another run, or edited)")

    def verify(self, info: dict, needed: tuple[str, ...]) -> None:
        """Every file of the checkpoint against what ``state.json`` (``info``) committed:
        ``config.json`` and ``norm.json`` byte for byte, each weight step ``needed``
        (``"best/3"``, ...: the steps the caller loads) by its tree sum, and every file of
        the other committed steps that is there by its own sum. Those may be absent or
        lack files: Orbax prunes the step two epochs back while it saves the next one,
        before state.json moves on, so a kill can leave it partly deleted; a file that is
        there and differs is refused. Raises CheckpointError naming the first file that
        differs."""
        self.verify_files(info)
        state = self.root / "state.json"
        sums = info.get("weights_sha256") or {}
        per_file = info.get("weights_files") or {}
        for key in needed:
            if key not in sums:  # never loaded unchecked
                raise CheckpointError(f"{self.root / key}: no checksum in {state} for these "
                                      "weights (not a finished checkpoint of this version)")
        for key, want in sorted(sums.items()):
            d = self.root / key
            if key in needed:
                if not d.is_dir() or d.is_symlink():
                    raise CheckpointError(f"{d}: missing (state.json commits it)")
                if tree_sha256(d) != want:
                    raise CheckpointError(f"{d}: checksum mismatch (weights altered or "
                                          "corrupted since they were saved)")
            elif d.is_dir():
                recorded = per_file.get(key)
                if not isinstance(recorded, dict):
                    if tree_sha256(d) != want:
                        raise CheckpointError(f"{d}: checksum mismatch (weights altered or "
                                              "corrupted since they were saved)")
                    continue
                for rel, h in file_sums(d).items():
                    if recorded.get(rel) != h:
                        raise CheckpointError(f"{d / rel}: checksum mismatch (altered or "
                                              "corrupted since it was saved, or not saved "
                                              "with this step)")

    def _kept(self) -> str:
        if not (self.root / "state.json").exists():
            return f"{self.root} holds no finished epoch yet"
        return f"{self.root} keeps epoch {self.info()['epoch']} (state.json)"

    def _save_step(self, name: str, epoch: int, tree) -> dict:
        """One Orbax step; -> its ``file_sums``. A disk that fills during the save (Orbax
        wraps the OSError in a ValueError) is one CheckpointError line."""
        import orbax.checkpoint as ocp

        try:
            m = self._manager(name)
            saved = m.save(epoch, args=ocp.args.StandardSave(tree))
            m.wait_until_finished()
        except Exception as e:  # noqa: BLE001 - Orbax's and TensorStore's types vary
            if not disk_full(e):
                raise
            for tmp in (self.root / name).glob(f"{epoch}.orbax-checkpoint-tmp*"):
                shutil.rmtree(tmp, ignore_errors=True)  # the partial step's space back
            raise CheckpointError(f"{self.root / name / str(epoch)}: the disk filled while "
                                  f"saving; {self._kept()}: free space and run the command "
                                  "again to resume") from None
        if not saved:  # Orbax skips a step it already has: never commit stale weights
            raise CheckpointError(f"{self.root / name / str(epoch)}: Orbax did not write this "
                                  "step (one of that number is already there, uncommitted)")
        return file_sums(self.root / name / str(epoch))

    def save(self, epoch: int, net, opt, info: dict, best: bool) -> None:
        sums, per_file = {}, {}
        if (self.root / "state.json").exists():
            old = self.info()
            sums = dict(old.get("weights_sha256") or {})
            per_file = dict(old.get("weights_files") or {})
        # both steps and state.json, before any of them is written (Orbax writes each
        # array once, with its metadata: twice the arrays' bytes is ample)
        need = 2 * sum(getattr(x, "nbytes", 8) for x in jax.tree_util.tree_leaves((net, opt)))
        if best:
            need += 2 * sum(getattr(x, "nbytes", 8) for x in jax.tree_util.tree_leaves(net))
        ensure_free(self.root, need, CheckpointError, f"epoch {epoch}'s checkpoint",
                    self._kept())
        per_file[f"latest/{epoch}"] = self._save_step("latest", epoch, {"net": net, "opt": opt})
        faults.point()
        if best:
            per_file[f"best/{epoch}"] = self._save_step("best", epoch, {"net": net})
        faults.point()
        for key in (f"latest/{epoch}", f"best/{epoch}")[:1 + best]:
            sums[key] = tree_sha256(self.root / key, per_file[key])
        # only the steps Orbax keeps (two per manager)
        sums = {k: v for k, v in sums.items() if (self.root / k).is_dir()}
        per_file = {k: v for k, v in per_file.items() if k in sums}
        files = {n: sha256(self.root / n) for n in BOUND_FILES}
        # the epoch counts once this lands
        write_json_atomic(self.root / "state.json",
                          seal({**info, "weights_sha256": sums, "weights_files": per_file,
                                "files_sha256": files}))

    def discard_uncommitted(self) -> None:
        """Without state.json nothing here is committed: Orbax steps left by a run killed
        in its first epoch are removed, so that a new run writes its own (Orbax would keep
        an existing step of the same number, and state.json then vouch for it)."""
        if not (self.root / "state.json").exists():
            for name in ("latest", "best"):
                shutil.rmtree(self.root / name, ignore_errors=True)

    def write_norm(self, norm) -> None:
        """Once, before the first epoch: after it, state.json has committed the file and
        a resumed run trains with the committed statistics (``read_norm``), not with ones
        recomputed (on another device they may differ in the last bits)."""
        if not (self.root / "state.json").exists():
            write_json_atomic(self.root / "norm.json", seal(_norm_to_json(norm)))

    def restore_latest(self, net, opt):
        """The last committed epoch (the one state.json names; its write is the commit).

        A run killed between the Orbax save and state.json leaves a newer, uncommitted step:
        it is dropped here (the epoch is recomputed identically), which is why both
        managers keep two steps: the committed one survives the uncommitted save."""
        import orbax.checkpoint as ocp

        info = self.info()
        committed = info["epoch"]
        self.verify_files(info)  # a state.json of another run deletes nothing below
        for name in ("latest", "best"):
            m = self._manager(name)
            for step in m.all_steps():
                if step > committed:
                    m.delete(step)
            m.wait_until_finished()
        m = self._manager("latest")
        if committed not in m.all_steps():
            raise CheckpointError(f"{self.root / 'latest'}: has no step {committed}, which "
                                  f"state.json names (steps: {list(m.all_steps())})")
        self.verify(info, (f"latest/{committed}",))
        target = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, {"net": net, "opt": opt})
        try:
            r = m.restore(committed, args=ocp.args.StandardRestore(target))
        except Exception as e:
            raise CheckpointError(f"{self.root / 'latest' / str(committed)}: cannot restore ({e})") from None
        return r["net"], r["opt"], info

    def restore_best_net(self, net_like):
        import orbax.checkpoint as ocp

        m = self._manager("best")
        # no state.json, no committed epoch: weights nothing vouches for are not loaded
        info = self.info()
        # a step newer than state.json's epoch is an uncommitted one
        steps = [s for s in m.all_steps() if s <= info["epoch"]]
        step = max(steps, default=None)
        if step is None:
            raise CheckpointError(f"{self.root / 'best'}: no checkpoint")
        self.verify(info, (f"best/{step}",))
        target = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, {"net": net_like})
        try:
            return m.restore(step, args=ocp.args.StandardRestore(target))["net"]
        except Exception as e:
            raise CheckpointError(f"{self.root / 'best' / str(step)}: cannot restore ({e})") from None
