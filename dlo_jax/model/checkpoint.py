"""Checkpoints of a model directory (Orbax), with the model config as JSON beside them.

    <dir>/config.json   model, train and data config, dataset hash, sample dt, n_nodes
    <dir>/norm.json     the training split's normalisation statistics
    <dir>/latest/<epoch>/  weights + optimizer state after the last finished epoch
    <dir>/best/<epoch>/    weights of the best validation loss so far
    <dir>/state.json    epoch, best validation loss, history (written after each save)

``load_model(dir)`` rebuilds the dynamics from these files alone. The JSON files carry a
sha256 over themselves (``store.seal``) and ``state.json`` the sha256 of every weight step
it commits (``weights_sha256``); all are checked on load. Checkpoints written before
these existed have none and load unchecked.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax import faults
from dlo_jax.config import MAX_NODES, ConfigError, ModelConfig, config_hash
from dlo_jax.data.store import (check_seal, clean_stray_json, read_json, seal,
                                write_json_atomic)
from dlo_jax.model.networks import COND_FIELDS, Normalizer


class CheckpointError(RuntimeError):
    """A checkpoint directory is missing, corrupt or belongs to another config."""


# the fields of config.json that its "hash" is computed over (train_stage.model_meta)
_META_KEY = ("model", "train", "dataset_hash", "n_nodes", "dt")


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


def tree_sha256(path: Path) -> str:
    """sha256 over every file below ``path`` (relative names and bytes, in name order)."""
    h = hashlib.sha256()
    for p in sorted(q for q in Path(path).rglob("*") if q.is_file()):
        h.update(str(p.relative_to(path)).encode() + b"\0")
        with open(p, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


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

    def _verify(self, name: str, step: int, info: dict) -> None:
        """The weights of ``name/step`` against the sum ``state.json`` committed for them."""
        want = (info.get("weights_sha256") or {}).get(f"{name}/{step}")
        if want is None:  # never loaded unchecked
            raise CheckpointError(f"{self.root / name / str(step)}: no checksum in "
                                  f"{self.root / 'state.json'} for these weights (not a "
                                  "finished checkpoint of this version)")
        if tree_sha256(self.root / name / str(step)) != want:
            raise CheckpointError(f"{self.root / name / str(step)}: checksum mismatch (weights "
                                  "altered or corrupted since they were saved)")

    def save(self, epoch: int, net, opt, info: dict, best: bool) -> None:
        import orbax.checkpoint as ocp

        sums = {}
        if (self.root / "state.json").exists():
            sums = dict(self.info().get("weights_sha256") or {})
        m = self._manager("latest")
        m.save(epoch, args=ocp.args.StandardSave({"net": net, "opt": opt}))
        m.wait_until_finished()
        sums[f"latest/{epoch}"] = tree_sha256(self.root / "latest" / str(epoch))
        faults.point()
        if best:
            b = self._manager("best")
            b.save(epoch, args=ocp.args.StandardSave({"net": net}))
            b.wait_until_finished()
            sums[f"best/{epoch}"] = tree_sha256(self.root / "best" / str(epoch))
        faults.point()
        # only the steps Orbax keeps (two per manager)
        sums = {k: v for k, v in sums.items() if (self.root / k).is_dir()}
        # the epoch counts once this lands
        write_json_atomic(self.root / "state.json", seal({**info, "weights_sha256": sums}))

    def write_norm(self, norm) -> None:
        write_json_atomic(self.root / "norm.json", seal(_norm_to_json(norm)))

    def restore_latest(self, net, opt):
        """The last committed epoch (the one state.json names; its write is the commit).

        A run killed between the Orbax save and state.json leaves a newer, uncommitted step:
        it is dropped here (the epoch is recomputed identically), which is why both
        managers keep two steps: the committed one survives the uncommitted save."""
        import orbax.checkpoint as ocp

        info = self.info()
        committed = info["epoch"]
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
        self._verify("latest", committed, info)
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
        self._verify("best", step, info)
        target = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, {"net": net_like})
        try:
            return m.restore(step, args=ocp.args.StandardRestore(target))["net"]
        except Exception as e:
            raise CheckpointError(f"{self.root / 'best' / str(step)}: cannot restore ({e})") from None
