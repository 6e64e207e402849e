"""Stages behind ``python -m dlo_jax.main``: plain dicts in, ``<stage>.json`` out.

Hydra stays in ``main.py``; everything here takes the resolved config as a plain dict,
turns it into frozen dataclasses (validating every value first) and runs one stage.
"""
from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import jax

from dlo_jax import plots, sharding
from dlo_jax.config import (ConfigError, ControllerConfig, DatasetConfig, EvalConfig, ModelConfig,
                            SimConfig, TrainConfig)
from dlo_jax.data.generate import generate
from dlo_jax.data.store import load_dataset
from dlo_jax.env import targets
from dlo_jax.eval.report import format_table
from dlo_jax.model.checkpoint import CheckpointError, read_meta
from dlo_jax.model.train import init_meta
from dlo_jax.stages import plan, preflight
from dlo_jax.stages.control import control_stage
from dlo_jax.stages.model import config_model_dir, eval_stage, train_stage

log = logging.getLogger(__name__)

STAGES = ("generate", "train", "eval_model", "control")


def _check_robot(stage: str, sim: SimConfig, controller: ControllerConfig,
                 ev: EvalConfig) -> None:
    """What the arm (``sim.robot``) and its fitted law allow, per stage."""
    if stage != "control" and sim.robot != "none" and sim.backend == "jax":
        raise ConfigError(f"sim.backend={sim.backend!r}: with sim.robot={sim.robot} the jax "
                          "backend is the closed loop's one-way plant; datasets through the "
                          "arm are simulated on C MuJoCo (sim.backend=mujoco)")
    if stage == "control" and sim.robot != "none" and ev.observation.kind != "exact":
        # the camera models see the commanded TCP, not the arm's measured one
        raise ConfigError(f"eval.observation.kind={ev.observation.kind!r}: with "
                          f"sim.robot={sim.robot} closed-loop trials observe exactly "
                          "(eval.observation.kind=exact)")
    if stage == "control" and sim.robot != "none" and ev.task not in ("u_shape", "random_goals"):
        raise ConfigError(f"eval.task={ev.task!r}: with sim.robot={sim.robot} the tasks are "
                          "u_shape and random_goals (the failure modes start the bare cable "
                          "in a settled shape the arm's scene has no state for)")
    if stage == "control" and sim.robot != "none" and sim.model == "spatial":
        raise ConfigError(f"sim.model={sim.model!r}: closed-loop trials with sim.robot="
                          f"{sim.robot} are planar (both arm plants); the spatial cable is "
                          "controlled with the ideal TCP (sim.robot=none)")
    if stage == "control" and controller.tcp_law != "ideal" and (
            sim.robot == "none" or sim.model == "spatial"):
        raise ConfigError(f"controller.tcp_law={controller.tcp_law!r}: fitted to the Panda "
                          "holding the planar cable; needs sim.robot=panda and sim.model=planar")


def _check_checkpoint_path(ckpt) -> None:
    """``checkpoint``: null, or a path to a model directory (its config.json)."""
    if ckpt is not None and not isinstance(ckpt, str):
        raise ConfigError(f"checkpoint={ckpt!r}: expected a path or null")
    if ckpt is not None and not (Path(ckpt).expanduser() / "config.json").is_file():
        raise ConfigError(f"checkpoint={ckpt!r}: no model checkpoint there (no config.json)")


def parse(raw: dict, gpu: bool | None = None) -> dict:
    """Validates the whole config before any work; raises ConfigError naming the key.

    ``gpu``: whether the run will see a GPU (what the control stage's training and trial
    count depend on); None asks JAX, which starts its backend in this process."""
    known = {"stage", "sim", "dataset", "model", "train", "checkpoint", "allow_other_cable",
             "controller", "eval", "distributed", "dry_run"}
    for k in raw:
        if k not in known:
            raise ConfigError(f"{k}={raw[k]!r}: unknown top-level key (known: {sorted(known)})")
    stage = raw.get("stage", "generate")
    if stage not in STAGES:
        raise ConfigError(f"stage={stage!r}: allowed: {', '.join(STAGES)}")
    distributed = _distributed(raw.get("distributed"), stage)
    dry_run = raw.get("dry_run", False)
    if not isinstance(dry_run, bool):
        raise ConfigError(f"dry_run={dry_run!r}: expected true or false")
    sim = SimConfig.from_dict(raw.get("sim"))
    ds = DatasetConfig.from_dict(raw.get("dataset"), sim)
    model = ModelConfig.from_dict(raw.get("model"))
    model.check_against_sim(sim)
    train = TrainConfig.from_dict(raw.get("train"))
    controller = ControllerConfig.from_dict(raw.get("controller"))
    ev = EvalConfig.from_dict(raw.get("eval"), sim)
    _check_robot(stage, sim, controller, ev)
    sample_dt = ds.record_every * sim.timestep
    controller.check_against(sample_dt, ds.representation.n_nodes)
    controller.check_against_sim(sim)
    ev.observation.check_against(sample_dt)
    ckpt = raw.get("checkpoint")
    _check_checkpoint_path(ckpt)
    allow_other_cable = raw.get("allow_other_cable", False)
    if not isinstance(allow_other_cable, bool):
        raise ConfigError(f"allow_other_cable={allow_other_cable!r}: expected true or false")
    cfg = {"stage": stage, "sim": sim, "dataset": ds, "model": model, "train": train,
           "checkpoint": ckpt, "controller": controller, "eval": ev, "distributed": distributed,
           "dry_run": dry_run}
    # the control stage trains its own model unless it is given one; auto: on a GPU, as
    # its trials are eval.n_trials_cpu there are none (control never runs distributed, so
    # asking JAX for its backend here is safe)
    if stage != "control":
        gpu = False
    elif gpu is None:
        gpu = jax.default_backend() == "gpu"
    trains = stage == "train" or (stage == "control" and ckpt is None and (
        ev.model == "train" or (ev.model == "auto" and gpu)))
    if stage == "control" and ckpt is None and not trains and model.condition:
        # the shipped models are unconditioned: one would silently stand in for this one
        raise ConfigError(f"model.condition={list(model.condition)}: no shipped model is "
                          f"conditioned on the cable (eval.model={ev.model}"
                          f"{', no GPU' if ev.model == 'auto' else ''}): pass "
                          "checkpoint=DIR (a conditioned model's) or eval.model=train")
    n_trials = ev.n_trials if gpu or not ev.n_trials_cpu else min(ev.n_trials, ev.n_trials_cpu)
    # resolved once here; the control stage reads them instead of asking again
    cfg["gpu"], cfg["n_trials"] = gpu, n_trials
    preflight.check_paths(ds)
    preflight.check_cross_stage(cfg, trains)
    preflight.check_sizes(cfg, trains, n_trials)
    if ckpt is not None and stage in ("eval_model", "control"):
        # a foreign checkpoint is checked before the dataset is generated for it
        try:
            meta = read_meta(Path(ckpt).expanduser())
        except CheckpointError as e:
            raise ConfigError(f"checkpoint={ckpt!r}: {e}") from None
        preflight.check_checkpoint_meta("checkpoint", ckpt, meta, ds, sim, allow_other_cable)
    if stage == "eval_model" and ckpt is None:
        # this config's own model: named before its dataset is generated (eval_model never
        # runs distributed, so resolving sim.backend=auto through JAX here is safe)
        path = config_model_dir(cfg)
        if not (path / "config.json").is_file():
            raise ConfigError(f"checkpoint=None: no trained model for this config at {path}; "
                              "run +experiment=train first or pass checkpoint=PATH")
    if stage == "control":
        targets.check_task_poses(ev, controller, sim)  # the controller's box holds the poses
    if trains and train.init_from is not None:  # a control stage that does not train
        # (a shipped model, a checkpoint) never reads it
        init_meta(train, model, ds.representation.n_nodes, sample_dt)  # raises naming the key
    return cfg


def _distributed(d, stage: str) -> dict | None:
    """``distributed`` -> keyword arguments of ``jax.distributed.initialize`` or None."""
    d = dict(d or {})
    known = {"enabled", "coordinator_address", "num_processes", "process_id"}
    for k in d:
        if k not in known:
            raise ConfigError(f"distributed.{k}={d[k]!r}: unknown key (known: {sorted(known)})")
    enabled = d.pop("enabled", False)
    if not isinstance(enabled, bool):
        raise ConfigError(f"distributed.enabled={enabled!r}: expected true or false")
    if not enabled:
        return None
    if stage != "generate":
        raise ConfigError(f"distributed.enabled=true: only stage=generate runs over several "
                          f"processes (this is stage={stage})")
    addr, n, i = d.get("coordinator_address"), d.get("num_processes"), d.get("process_id")
    if addr is None:  # Slurm, Open MPI, Cloud TPU: JAX finds all three itself
        if n is not None or i is not None:
            raise ConfigError("distributed.coordinator_address=None: give it with "
                              "distributed.num_processes and distributed.process_id, or none")
        return {}
    if not isinstance(addr, str) or ":" not in addr:
        raise ConfigError(f"distributed.coordinator_address={addr!r}: expected host:port of process 0")
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
        raise ConfigError(f"distributed.num_processes={n!r}: expected an integer >= 1")
    if not (isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n):
        raise ConfigError(f"distributed.process_id={i!r}: expected an integer in [0, {n})")
    return {"coordinator_address": addr, "num_processes": n, "process_id": i}


def enable_compilation_cache(cache_dir: str) -> None:
    path = Path(cache_dir).expanduser() / "jax"
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def run(raw: dict, run_dir: str | Path) -> dict:
    cfg = parse(raw)
    if cfg["dry_run"]:  # the CLI prints the plan before Hydra; here for the other paths
        for line in plan.describe(cfg):
            log.info(line)
        return {"dry_run": True}
    run_dir = Path(run_dir)
    preflight.check_dir("hydra.run.dir", str(run_dir), run_dir)
    try:
        return _run(cfg, run_dir)
    except OSError as e:
        # a full disk, a permission or a path that turned into a file while running: one
        # line naming the path and the key that chose it
        raise ConfigError(_os_error_line(e, cfg, run_dir)) from None


def _os_error_line(e: OSError, cfg: dict, run_dir: Path) -> str:
    path = Path(e.filename).absolute() if e.filename else None
    roots = [("dataset.cache_dir", cfg["dataset"].cache_dir), ("hydra.run.dir", str(run_dir))]
    if cfg["checkpoint"] is not None:
        roots.insert(0, ("checkpoint", cfg["checkpoint"]))
    if cfg["train"].init_from not in (None, "pretrained"):
        roots.insert(0, ("train.init_from", cfg["train"].init_from))
    key, value = roots[0] if path is None else next(
        ((k, v) for k, v in roots
         if Path(v).expanduser().absolute() in (path, *path.parents)), roots[0])
    return f"{key}={value!r}: {e.filename or ''}: {e.strerror or e}"


def _run(cfg: dict, run_dir: Path) -> dict:
    if cfg["distributed"] is not None:
        # one process per host; each simulates its share of the shards into the shared
        # dataset directory (before any JAX computation, as JAX requires)
        try:
            jax.distributed.initialize(**cfg["distributed"])
        except (RuntimeError, ValueError) as e:  # no cluster found, coordinator unreachable
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ConfigError(f"distributed.enabled=True: jax.distributed.initialize failed "
                              f"({first}); outside Slurm/Open MPI/Cloud TPU give "
                              "distributed.coordinator_address, num_processes and "
                              "process_id") from None
    enable_compilation_cache(cfg["dataset"].cache_dir)
    log.info(f"{cfg['stage']}: run directory {run_dir}, cache {cfg['dataset'].cache_dir}")
    t0 = time.perf_counter()
    run_dir.mkdir(parents=True, exist_ok=True)
    if cfg["stage"] == "generate":

        figures = generate(cfg["sim"], cfg["dataset"])
        if cfg["distributed"] is not None:
            if jax.process_index() != 0:  # process 0 writes the run's files
                return figures

        figures["n_devices"] = sharding.n_devices() if figures["backend"] != "mujoco" else 1

        figures["plot"] = plots.dataset_coverage(load_dataset(figures["dataset_dir"]),
                                                 run_dir / "dataset_coverage.png")
    elif cfg["stage"] == "train":
        figures = train_stage(cfg, run_dir)
    elif cfg["stage"] == "control":

        figures = control_stage(cfg, run_dir)
    else:
        figures = eval_stage(cfg, run_dir)
    figures["wall_s"] = time.perf_counter() - t0
    name = {"eval_model": "eval_model.json"}.get(cfg["stage"], f"{cfg['stage']}.json")
    (run_dir / name).write_text(json.dumps(figures, indent=1))
    _print_summary(cfg["stage"], figures)
    return figures


PAPER = {"e_shape_cm": {"150": 3.3}, "e_vel_pct": {"150": 61.59}}


def _print_summary(stage: str, figures: dict) -> None:
    ev = figures.get("eval") if stage == "train" else figures if stage == "eval_model" else None
    if stage == "train":
        log.info(f"model: {figures['checkpoint_dir']}{' (reused)' if figures['reused'] else ''}\n"
                 f"  best val loss {figures['val_loss']:.4g}, {figures['epochs']} epochs, "
                 f"{figures['samples_per_s'] or 0:.3g} samples/s")
    if ev is not None:
        log.info("  rollout      e_shape [cm]   e_vel [%]   (paper, 150 steps: 3.3 cm, 61.59 %)")
        for k in ev["e_shape_cm"]:
            log.info(f"  {k:>4} steps   {ev['e_shape_cm'][k]:12.3f}   {ev['e_vel_pct'][k]:9.2f}")
    if stage == "generate":
        log.info(f"dataset: {figures['dataset_dir']}"
                 f"{' (reused from cache)' if figures['reused'] else ''}\n"
                 f"  trajectories {figures['n_trajectories']}, rejected {figures['n_rejected']} "
                 f"{figures['rejected']}\n"
                 f"  backend {figures['backend']}, model {figures['model']}, "
                 f"{figures['steps_per_second']:.3g} cable steps/s")
    if stage == "control":

        log.info(format_table(figures["task"], figures))
