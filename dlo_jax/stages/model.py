"""The model stages behind ``python -m dlo_jax.main``: generate or reuse the data, train
(or resume, or reuse) the configured model, evaluate it open-loop. ``pipeline`` runs them
for ``stage=train|eval_model``; the control stage trains through ``train_stage`` when it
needs a model of its own."""
from __future__ import annotations

from pathlib import Path

from dlo_jax import plots
from dlo_jax.config import ConfigError, config_hash, to_dict
from dlo_jax.data.generate import content_configs, generate
from dlo_jax.data.store import load_dataset
from dlo_jax.eval import open_loop as evaluate
from dlo_jax.model.train import init_meta, load_model, split_by_trajectory, train


def model_meta(cfg: dict, dataset_hash: str, n_nodes: int, dt: float) -> dict:
    """What determines a checkpoint's weights; its hash names the checkpoint directory."""
    t = to_dict(cfg["train"])
    for k in ("eval_rollouts", "eval_horizon", "steps_per_call", "max_val_samples"):
        t.pop(k)
    if t["compute_dtype"] == "float32":  # the default: earlier hashes stay valid
        t.pop("compute_dtype")
    if t["init_from"] is None:  # fresh init: the hashes of earlier checkpoints stay valid
        t.pop("init_from")
    else:  # the starting weights by content, not by path
        t["init_from"] = init_meta(cfg["train"], cfg["model"], n_nodes, dt)["hash"]
    m = to_dict(cfg["model"])
    if not m["condition"]:  # unconditioned (the default): earlier hashes stay valid
        m.pop("condition")
    key = {"model": m, "train": t, "dataset_hash": dataset_hash,
           "n_nodes": n_nodes, "dt": dt}
    return {**key, "hash": config_hash(key)}


def model_dir(cfg: dict, meta: dict) -> Path:
    root = Path(cfg["dataset"].cache_dir).expanduser() / "models"
    return root / f"{meta['model']['kind']}-{meta['hash']}"


def config_model_dir(cfg: dict) -> Path:
    """Where this config's own model is (or will be) trained: named before its dataset
    exists, from the dataset's content hash."""
    sim, ds = cfg["sim"], cfg["dataset"]
    h = config_hash(content_configs(sim, ds))
    return model_dir(cfg, model_meta(cfg, h, ds.representation.n_nodes,
                                     ds.record_every * sim.timestep))


def load_data(cfg: dict):
    """Generates (or reuses) the configured dataset -> (figures, Dataset, model state)."""
    gen = generate(cfg["sim"], cfg["dataset"])
    ds = load_dataset(gen["dataset_dir"])
    return gen, ds, ds.model_state()


def with_cond(state: dict, ds, names) -> dict:
    """``state`` with ``cond [N, P]``, each trajectory's cable values for ``names`` (a
    conditioned model's ``model.condition``); unchanged for an unconditioned model."""
    if not names:
        return {k: v for k, v in state.items() if k != "cond"}
    return {**state, "cond": ds.cable_values(names)}


def train_stage(cfg: dict, run_dir: Path) -> dict:
    """``stage=train``: data, training (or resume / reuse), curves, open-loop metrics."""
    gen, ds, state = load_data(cfg)
    n_nodes = state["pos"].shape[2]
    meta = model_meta(cfg, gen["config_hash"], n_nodes, ds.sample_dt)
    meta["dataset_dir"] = gen["dataset_dir"]
    meta["data"] = ds.manifest["config"]  # what checkpoint= users are compared against
    figures = train(cfg["model"], cfg["train"], with_cond(state, ds, cfg["model"].condition),
                    ds.sample_dt, model_dir(cfg, meta), run_dir, meta)
    figures["dataset_dir"] = gen["dataset_dir"]
    figures["curves_plot"] = plots.training_curves(run_dir / "metrics.jsonl",
                                                   run_dir / "training_curves.png")
    ev = evaluate_model(cfg, load_model(figures["checkpoint_dir"]), state, run_dir, ds)
    figures["eval"] = ev
    return figures


def evaluate_model(cfg: dict, model, state: dict, run_dir: Path, ds) -> dict:
    """Open-loop metrics on the validation split; a conditioned model is told each
    validation trajectory's own cable (``ds``: the Dataset ``state`` is of)."""
    t = cfg["train"]
    if model.cfg.condition:
        state = with_cond(state, ds, model.cfg.condition)
    _, va = split_by_trajectory(state["pos"].shape[0], t.val_fraction, t.seed)
    val = {k: v[va] for k, v in state.items()}
    metrics, traces = evaluate.evaluate(model.params, model.rollout, val, t.eval_rollouts,
                                        t.eval_horizon, t.seed)
    evaluate.write(metrics, traces, run_dir)
    return metrics


def eval_stage(cfg: dict, run_dir: Path) -> dict:
    """``stage=eval_model``: open-loop metrics of ``checkpoint`` or of this config's model."""
    gen, ds, state = load_data(cfg)
    if cfg["checkpoint"] is not None:
        path = Path(cfg["checkpoint"]).expanduser()
    else:
        meta = model_meta(cfg, gen["config_hash"], state["pos"].shape[2], ds.sample_dt)
        path = model_dir(cfg, meta)
        if not (path / "config.json").exists():
            raise ConfigError(f"checkpoint=null: no trained model for this config at {path}; "
                              "run +experiment=train first or pass checkpoint=PATH")
    model = load_model(path)
    return evaluate_model(cfg, model, state, run_dir, ds) | {"checkpoint_dir": str(path)}
