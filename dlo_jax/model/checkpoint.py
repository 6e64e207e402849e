"""Checkpoints of a model directory (Orbax), with the model config as JSON beside them.

    <dir>/config.json   model, train and data config, dataset hash, sample dt, n_nodes
    <dir>/norm.json     the training split's normalisation statistics
    <dir>/latest/<epoch>/  weights + optimizer state after the last finished epoch
    <dir>/best/<epoch>/    weights of the best validation loss so far
    <dir>/state.json    epoch, best validation loss, history (written after each save)

``load_model(dir)`` rebuilds the dynamics from these files alone.
"""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax import faults
from dlo_jax.data.store import read_json, write_json_atomic


class CheckpointError(RuntimeError):
    """A checkpoint directory is missing, corrupt or belongs to another config."""


def _norm_to_json(norm) -> dict:
    return {k: np.asarray(getattr(norm, k)).tolist() for k in norm.__dataclass_fields__}


def _norm_from_json(d: dict):
    from dlo_jax.model.networks import Normalizer

    return Normalizer(**{k: jnp.asarray(v, jnp.float32) for k, v in d.items()})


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
        if path.exists():
            old = read_json(path, CheckpointError, "missing")
            if old.get("hash") != meta.get("hash"):
                raise CheckpointError(
                    f"{path}: checkpoint of another config (hash {old.get('hash')}, expected "
                    f"{meta.get('hash')}); not overwriting it")
            return
        self.root.mkdir(parents=True, exist_ok=True)
        write_json_atomic(path, meta)

    def latest_epoch(self):
        if not (self.root / "state.json").exists():
            return None
        return self.info()["epoch"]

    def info(self) -> dict:
        return read_json(self.root / "state.json", CheckpointError,
                         "no finished epoch in this checkpoint")

    def save(self, epoch: int, net, opt, info: dict, best: bool) -> None:
        import orbax.checkpoint as ocp

        m = self._manager("latest")
        m.save(epoch, args=ocp.args.StandardSave({"net": net, "opt": opt}))
        m.wait_until_finished()
        faults.point()
        if best:
            b = self._manager("best")
            b.save(epoch, args=ocp.args.StandardSave({"net": net}))
            b.wait_until_finished()
        faults.point()
        write_json_atomic(self.root / "state.json", info)  # the epoch counts once this lands

    def write_norm(self, norm) -> None:
        write_json_atomic(self.root / "norm.json", _norm_to_json(norm))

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
        target = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, {"net": net, "opt": opt})
        try:
            r = m.restore(committed, args=ocp.args.StandardRestore(target))
        except Exception as e:
            raise CheckpointError(f"{self.root / 'latest' / str(committed)}: cannot restore ({e})") from None
        return r["net"], r["opt"], info

    def restore_best_net(self, net_like):
        import orbax.checkpoint as ocp

        m = self._manager("best")
        step = m.latest_step()
        if step is None:
            raise CheckpointError(f"{self.root / 'best'}: no checkpoint")
        target = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, {"net": net_like})
        try:
            return m.restore(step, args=ocp.args.StandardRestore(target))["net"]
        except Exception as e:
            raise CheckpointError(f"{self.root / 'best' / str(step)}: cannot restore ({e})") from None
