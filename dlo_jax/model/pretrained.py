"""The pretrained model shipped inside the package, and the export that makes it.

A shipped model is two files in ``dlo_jax/pretrained/``:

    <name>.npz         network weights, flattened ``a/b/c`` keys, stored as bfloat16 bit
                       patterns (uint16) or float32 (``_dtype`` entry says which)
    <name>.card.json   model card: model / train / data config, dataset hash, n_nodes, dt,
                       normalisation statistics, rollout metrics (1/50/150 steps) of the
                       stored weights and of the float32 ones, training time and device;
                       the sha256 of the .npz (``npz_sha256``) and a seal over itself

The card binds the weights: ``load_pretrained`` checks the card's seal, the .npz's sha256,
its ``_dtype`` against the card's ``dtype``, and every weight's name and shape against the
architecture the card declares, before any weight is used.

``load_pretrained()`` rebuilds the dynamics from them without Hydra or Orbax;
``shipped_for(dataset, model)`` names the shipped model trained on that dataset config
with that architecture (``bilstm_paper``: the paper's data; ``bilstm_tracking``: the
tracking protocol, fine-tuned from ``bilstm_paper``).
"""
from __future__ import annotations

import logging
from pathlib import Path

import jax
import jax.numpy as jnp
import ml_dtypes
import numpy as np

from dlo_jax.config import ConfigError, ModelConfig
from dlo_jax.data.store import check_seal, read_json, seal, sha256, write_json_atomic
from dlo_jax.model.checkpoint import (CheckpointError, _norm_from_json, _norm_to_json,
                                      check_declared_model)
from dlo_jax.model.dynamics import LoadedModel, init_params, make_dynamics

log = logging.getLogger(__name__)
PRETRAINED_DIR = Path(__file__).resolve().parents[1] / "pretrained"
DEFAULT_NAME = "bilstm_paper"


# how a dataset was simulated, not what: the same physics whatever the backend
_HOW = ("backend", "mjx_batch", "n_threads")


def shipped_for(dataset_content: dict, model_cfg: ModelConfig | None, directory=None,
                sim_content: dict | None = None, kind: str | None = None) -> str | None:
    """The shipped model whose card's dataset config equals ``dataset_content`` (the
    dataset as ``data.generate.content_configs`` gives it: no cache_dir), whose
    architecture is ``model_cfg`` (or, with ``model_cfg`` None, whose kind is ``kind``:
    ``mlp``, ``bilstm``) and, given ``sim_content`` (``content_configs``' sim), whose cable
    and scene are those (the backend aside); None if there is none. Of several matches by
    kind the cheapest (fewest layers x hidden^2: what a CPU should run), then by name."""
    root = Path(directory) if directory is not None else PRETRAINED_DIR

    def physics(s):
        return {k: v for k, v in s.items() if k not in _HOW}

    found = []
    for c in sorted(root.glob("*.card.json")):
        try:
            card = check_seal(read_json(c, CheckpointError, "missing"), c, CheckpointError)
            m = ModelConfig(**card["model_meta"]["model"])
            same = (card["data"]["dataset"] == dataset_content
                    and (m == model_cfg if model_cfg is not None else m.kind == kind)
                    and (sim_content is None
                         or physics(card["data"]["sim"]) == physics(sim_content)))
        except (KeyError, TypeError, AttributeError, CheckpointError, ConfigError) as e:
            # a malformed card is not a match; a user should hear that one is there
            log.warning(f"{c}: not a usable model card, skipped ({e})")
            continue
        if same:
            found.append((m.layers * m.hidden ** 2, c.name[:-len(".card.json")]))
    return min(found)[1] if found else None


def _flatten(tree, prefix="", leaf=lambda v: np.asarray(v, np.float32)):
    """A nested dict -> {"a/b/c": leaf(value)}."""
    out = {}
    for k, v in tree.items():
        key = f"{prefix}/{k}" if prefix else k
        out.update(_flatten(v, key, leaf) if isinstance(v, dict) else {key: leaf(v)})
    return out


def _unflatten(flat: dict) -> dict:
    tree: dict = {}
    for key, v in flat.items():
        node = tree
        *parents, leaf = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = v
    return tree


def round_weights(net, dtype: str):
    """The weights as they come back from storage in ``dtype`` (float32 or bfloat16)."""
    if dtype == "float32":
        return net
    return jax.tree_util.tree_map(lambda a: jnp.asarray(a).astype(jnp.bfloat16).astype(jnp.float32), net)


def export(model, card: dict, out_dir, name: str = DEFAULT_NAME, dtype: str = "bfloat16"):
    """Writes ``<name>.npz`` + ``<name>.card.json`` of a LoadedModel into ``out_dir``."""
    if dtype not in ("float32", "bfloat16"):
        raise ValueError(f"dtype={dtype!r}: allowed: float32, bfloat16")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    flat = _flatten(jax.device_get(model.params["net"]))
    if dtype == "bfloat16":
        flat = {k: v.astype(ml_dtypes.bfloat16).view(np.uint16) for k, v in flat.items()}
    np.savez(out / f"{name}.npz", _dtype=np.array(dtype), **flat)
    full = {"format": 1, "dtype": dtype, "model_meta": model.meta,
            "norm": _norm_to_json(model.params["norm"]), **card,
            "npz_sha256": sha256(out / f"{name}.npz")}
    write_json_atomic(out / f"{name}.card.json", seal(full))  # written last: the commit
    return out / f"{name}.npz"


def _check_weights(flat: dict, cfg: ModelConfig, n_nodes: int, norm, where) -> None:
    """The stored weights' names and shapes against the card's architecture (shapes only:
    ``eval_shape`` allocates nothing)."""
    like = _flatten(jax.eval_shape(
        lambda: init_params(cfg, n_nodes, norm, jax.random.PRNGKey(0))["net"]),
        leaf=lambda v: tuple(v.shape))
    if set(flat) != set(like):
        odd = sorted(set(flat) ^ set(like))[:4]
        raise CheckpointError(f"{where}: its weights are not those of the card's model "
                              f"(names differ: {odd})")
    for k, a in flat.items():
        if tuple(a.shape) != like[k]:
            raise CheckpointError(f"{where}: weight {k} has shape {list(a.shape)}, the card's "
                                  f"model has {list(like[k])}")


def load_pretrained(name: str = DEFAULT_NAME, directory=None):
    """Loads a shipped model -> ``LoadedModel`` (the same tuple as ``load_model``)."""
    root = Path(directory) if directory is not None else PRETRAINED_DIR
    w, c = root / f"{name}.npz", root / f"{name}.card.json"
    for p in (w, c):
        if not p.exists():
            have = sorted(q.name[:-len(".card.json")] for q in root.glob("*.card.json"))
            raise CheckpointError(f"{p}: missing (shipped models: {have or 'none'})")
    card = check_seal(read_json(c, CheckpointError, "missing", "model card"), c, CheckpointError)
    if w.is_symlink() or not w.is_file():
        raise CheckpointError(f"{w}: not a regular file")
    if card.get("npz_sha256") != sha256(w):  # the card vouches for these bytes only
        raise CheckpointError(f"{w}: not the weights its card {c.name} was written with "
                              "(sha256 differs: replaced or corrupted)")
    try:
        meta = card["model_meta"]
        check_declared_model(meta, c)
        cfg = ModelConfig(**meta["model"])
        norm = _norm_from_json(card["norm"], c)
        with np.load(w, allow_pickle=False) as z:
            dtype = str(z["_dtype"])
            flat = {k: z[k] for k in z.files if k != "_dtype"}
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"{c}: corrupt model card (lacks {e})") from None
    except (OSError, ValueError) as e:  # a truncated zip (its sum matched: a bad export)
        raise CheckpointError(f"{w}: corrupt pretrained model ({e})") from None
    if dtype != card.get("dtype") or dtype not in ("float32", "bfloat16"):
        raise CheckpointError(f"{w}: stored as {dtype!r}, its card declares "
                              f"{card.get('dtype')!r} (float32 or bfloat16)")
    want = np.uint16 if dtype == "bfloat16" else np.float32
    for k, v in flat.items():
        if v.dtype != want:
            raise CheckpointError(f"{w}: weight {k} is {v.dtype}, {dtype} weights are stored "
                                  f"as {np.dtype(want)}")
    if dtype == "bfloat16":
        flat = {k: v.view(ml_dtypes.bfloat16).astype(np.float32) for k, v in flat.items()}
    if norm.n_cond != len(cfg.condition):
        raise CheckpointError(f"{c}: statistics of {norm.n_cond} cable parameters, its "
                              f"model.condition={list(cfg.condition)}")
    _check_weights(flat, cfg, meta["n_nodes"], norm, w)
    if not all(np.isfinite(v).all() for v in flat.values()):
        raise CheckpointError(f"{w}: holds non-finite weights")
    net = jax.tree_util.tree_map(jnp.asarray, _unflatten(flat))
    velocity, step, rollout = make_dynamics(cfg, meta["n_nodes"], meta["dt"], dim=norm.dim)
    params = {"net": net, "norm": norm}
    return LoadedModel(params, cfg, meta["n_nodes"], meta["dt"], step, rollout, velocity,
                       {**meta, "card": card, "source": str(w)})
