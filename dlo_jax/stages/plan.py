"""``dry_run=true``: what a validated command would do, said before (instead of) doing it.

``describe(cfg)`` reads the config ``pipeline.parse`` returned and the cache, and nothing
else: the dataset (cached, or how many trajectories and physics steps it would simulate
on which backend), the model (cached, to be trained for how many epochs on how many
samples, or which shipped model or checkpoint the trials run), and the trials (how many,
of how many control steps, each rolling out how many model steps). Counts, not times:
how long they take depends on the machine (benchmarks/RESULTS.md has the rates).
"""
from __future__ import annotations

from pathlib import Path

from dlo_jax.config import n_physics_steps, n_samples
from dlo_jax.data import store
from dlo_jax.data.generate import dataset_dir
from dlo_jax.sim.backends import resolve_backend
from dlo_jax.stages.control import control_model_choice
from dlo_jax.stages.model import config_model_dir
from dlo_jax.stages.preflight import train_split


def _dataset(cfg: dict) -> str:
    sim, ds = cfg["sim"], cfg["dataset"]
    root = dataset_dir(sim, ds)
    man = root / store.MANIFEST
    if man.is_file():
        try:
            done = store.read_manifest(root).get("complete", False)
        except (OSError, ValueError, store.DatasetError):
            done = False
        if done:
            return f"dataset {ds.name}: cached at {root}"
    per = n_physics_steps(ds, sim)
    return (f"dataset {ds.name}: to simulate{' (resumed)' if man.is_file() else ''} at {root}: "
            f"{ds.n_trajectories} trajectories x {per} physics steps "
            f"= {ds.n_trajectories * per:.3g} {sim.model} steps on the {resolve_backend(sim)} backend")


def _training(cfg: dict) -> str:
    sim, ds, t, m = cfg["sim"], cfg["dataset"], cfg["train"], cfg["model"]
    path = config_model_dir(cfg)
    state = "a checkpoint exists there (reused, or resumed to its epochs)" if (
        path / "config.json").is_file() else "new"
    _, samples = train_split(ds.n_trajectories, n_samples(ds, sim), t)
    return (f"model: a {m.kind} ({m.hidden} x {m.layers}) trained {t.epochs} epochs on "
            f"~{samples:.3g} samples an epoch (batch {t.batch_size}, init_from {t.init_from}) "
            f"at {path}: {state}")


def _trials(cfg: dict) -> str:
    c, ev, ds, sim = cfg["controller"], cfg["eval"], cfg["dataset"], cfg["sim"]
    steps = int(round(ev.max_time / c.dt))
    sub = int(round(c.dt / (ds.record_every * sim.timestep)))
    # each sample's rollout, and its last state rolled on settle_steps more
    rollout = c.n_samples * (c.horizon * sub + c.settle_steps)
    settle = f" + {c.settle_steps} settling" if c.settle_steps else ""
    iters = f" x {c.n_iterations} iterations" if c.n_iterations > 1 else ""
    scenario = f" (scenario {ev.scenario})" if ev.scenario != "none" else ""
    arm = f" with the {sim.robot} arm" if sim.robot != "none" else ""
    plant = "jax" if resolve_backend(sim) == "jax" else "mujoco"  # mjx: C MuJoCo steps trials
    stop = ("no early stop" if ev.early_stop_hold_s >= ev.max_time else
            "early stop at the first crossing" if ev.early_stop_hold_s == 0 else
            f"early stop {ev.early_stop_hold_s:g} s after holding")
    capped = (f" of eval.n_trials={ev.n_trials} (no GPU: eval.n_trials_cpu)"
              if cfg["n_trials"] < ev.n_trials else "")
    return (f"trials: {cfg['n_trials']}{capped} of task {ev.task}{scenario}, up to "
            f"{ev.max_time:g} s = {steps} control steps of {c.dt:g} s each, controller "
            f"{c.name} (K {c.n_samples} x (H {c.horizon} x {sub}{settle}){iters} = "
            f"{rollout * c.n_iterations} model steps a control step), the {plant} "
            f"plant{arm}, observation {ev.observation.kind}, {stop}")


def describe(cfg: dict) -> list[str]:
    """The plan of a parsed config, one line per step it would take."""
    stage = cfg["stage"]
    lines = [f"dry run (dry_run=true): stage={stage}, nothing is run or written"]
    if stage == "generate":
        lines.append(_dataset(cfg))
    elif stage == "train":
        lines += [_dataset(cfg), _training(cfg)]
    elif stage == "eval_model":
        src = cfg["checkpoint"] or "this config's trained model"
        lines += [_dataset(cfg), f"model: {src}, open-loop rollouts on the dataset's "
                  f"validation split ({cfg['train'].eval_rollouts} of "
                  f"{cfg['train'].eval_horizon} steps)"]
    else:
        how, name, why, warning = control_model_choice(cfg)
        if how == "train":
            lines += [_dataset(cfg), _training(cfg)]
        elif how == "checkpoint":
            lines.append(f"model: the checkpoint {Path(name).expanduser()}")
        else:
            lines.append("model: " + why.replace("{source}", name))
        if warning:
            lines.append("warning: " + warning.removeprefix("control: "))
        lines.append(_trials(cfg))
    return lines
