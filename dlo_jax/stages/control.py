"""The ``control`` stage (``+experiment=u_shape|random_goals``): model, plant, trials, files.

Composition only: the scene, task and plant come from ``dlo_jax.env``, the trials from
``eval.driver.evaluate``. Model: ``checkpoint=PATH`` if given; else ``eval.model``:
``train`` (generate + train the configured dataset and model, both cached by config
hash), ``pretrained`` (the model shipped in the package), or ``auto`` = train when JAX
sees a GPU, the shipped model otherwise (it says which). Plant: the ``jax`` backend runs plant and controller as one
compiled scan per batch (planar or spatial step); otherwise C MuJoCo steps the trials in
threads. ``sim.model=spatial``: the model's nodes, targets and errors are xyz, MPPI
commands z too (``controller.z_bounds``), and the U target is the settled 3D
equilibrium under gravity (``targets.spatial_equilibrium``).
"""
from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import jax
import numpy as np

from dlo_jax import sharding
from dlo_jax.config import ConfigError, SimConfig, cable_values, n_physics_steps, to_dict
from dlo_jax.control.mppi import make_mppi
from dlo_jax.data.generate import content_configs
from dlo_jax.data.store import now, versions
from dlo_jax.env import make_plant, make_task
from dlo_jax.env.scene import Scene
from dlo_jax.eval import closed_loop, observe, report
from dlo_jax.eval.driver import evaluate
from dlo_jax.eval.render import render_trials
from dlo_jax.model import conditioning
from dlo_jax.model.dynamics import inference_step
from dlo_jax.model.pretrained import DEFAULT_NAME, load_pretrained, shipped_for
from dlo_jax.model.train import load_model
from dlo_jax.sim.model import build_model
from dlo_jax.stages.model import train_stage

log = logging.getLogger(__name__)
# the CPU's model where no MLP of the run's dataset and cable ships
CPU_STAND_IN = "mlp_tracking"


def control_model_choice(cfg: dict) -> tuple[str, str | None, str, str | None]:
    """Which model the control stage will use, without loading it -> (how, name, why,
    warning): how ``checkpoint`` (name: its path), ``shipped`` (name: the shipped model)
    or ``train`` (this config's dataset and model, trained here and cached); why: the
    description for control.json; warning: what the run logs first, or None."""
    if cfg["checkpoint"] is not None:
        return "checkpoint", cfg["checkpoint"], f"checkpoint {cfg['checkpoint']}", None
    src = cfg["eval"].model
    if src == "auto":
        src = "train" if cfg["gpu"] else "pretrained"
    if src == "train":
        warning = None
        if not cfg["gpu"]:  # say what the next hours are before they start
            ds, t = cfg["dataset"], cfg["train"]
            warning = (f"control: eval.model={cfg['eval'].model} without a GPU: this run first "
                       f"generates dataset={ds.name} ({ds.n_trajectories} trajectories, "
                       f"{ds.n_trajectories * n_physics_steps(ds, cfg['sim']):.2g} physics "
                       f"steps; once, then cached) and trains a {cfg['model'].kind} {t.epochs} "
                       "epochs on it, which takes hours on a CPU; checkpoint=DIR skips both")
        return "train", None, "trained here", warning
    # the shipped model of this dataset and architecture, else the paper's; without a
    # GPU (auto) the shipped MLP of this dataset first, if eval.cpu_model=mlp
    sim, arm = cfg["sim"], cfg["sim"].robot != "none"
    if arm:  # a model learns the cable's answer to the TCP's motion, whatever moves
        # the TCP: the arm's runs match the shipped models of the cable without it
        sim = dataclasses.replace(sim, robot="none", integrator=SimConfig().integrator)
    content = content_configs(sim, cfg["dataset"])
    without = " (trained without the arm)" if arm else ""
    if cfg["eval"].model == "auto" and cfg["eval"].cpu_model == "mlp":
        name, warning = shipped_for(content["dataset"], None, sim_content=content["sim"],
                                    kind="mlp"), None
        if (name is None and cfg["sim"].model == "planar" and shipped_for(
                content["dataset"], cfg["model"], sim_content=content["sim"]) is None):
            # nothing ships for this cable: rather than the paper's biLSTM (seconds a
            # control step on a CPU), the planar paper cable's MLP
            name, without = CPU_STAND_IN, (
                f" standing in: no shipped MLP of dataset={cfg['dataset'].name} and this "
                "cable, so the paper cable's; a GPU run (eval.model=auto) trains this "
                "cable's own model")
            warning = (f"control: no shipped MLP of dataset={cfg['dataset'].name} and "
                       f"this cable: {CPU_STAND_IN} (the paper's cable) stands in")
        if name is not None:
            return "shipped", name, (
                f"the shipped pretrained MLP {{source}}{without} (no GPU and "
                "eval.cpu_model=mlp: the biLSTM takes seconds a control step on a CPU; "
                "eval.cpu_model=same runs the configured model's)"), warning
    name = shipped_for(content["dataset"], cfg["model"], sim_content=content["sim"])
    if name:
        return "shipped", name, (f"the shipped pretrained model {{source}}{without} "
                                 "(eval.model=pretrained or no GPU)"), None
    return "shipped", DEFAULT_NAME, (
        f"the shipped pretrained model {{source}} (none ships for dataset="
        f"{cfg['dataset'].name}, this cable and scene, and model.kind={cfg['model'].kind}: "
        "the paper's biLSTM stands in; eval.model=train trains one) (eval.model=pretrained "
        "or no GPU)"), (f"control: no shipped model of model.kind={cfg['model'].kind} for "
                        f"dataset={cfg['dataset'].name} and this cable: {DEFAULT_NAME} "
                        "stands in")


def load_control_model(cfg: dict, run_dir: Path):
    """-> (LoadedModel, description of where it came from)."""
    how, name, why, warning = control_model_choice(cfg)
    if warning:
        log.warning(warning)
    if how == "checkpoint":
        return load_model(name), why
    if how == "shipped":
        m = load_pretrained(name)
        return m, why.replace("{source}", m.meta["source"])
    figures = train_stage(cfg, run_dir)
    (run_dir / "train.json").write_text(json.dumps(figures, indent=1))
    return load_model(figures["checkpoint_dir"]), f"trained here: {figures['checkpoint_dir']}"


def eval_cond(model, sim) -> tuple:
    """(cond [P] or None, info for control.json): a conditioned model is told the eval's
    cable (``sim``); a value outside the model's training range is logged as a warning
    and listed (the trials still run: that is how a generalist is tested)."""
    names = model.cfg.condition
    if not names:
        return None, None
    cond = conditioning.cable_cond(names, sim)  # float32, as the model computes
    vals = cable_values(sim, names)
    values = [vals[k] for k in names]  # float64, as control.json reports them
    norm = model.params["norm"]
    warnings = conditioning.out_of_range(norm, names, values)
    for w in warnings:
        log.warning(f"control: {w}")
    return cond, {"names": list(names), "values": values,
                  "train_min": np.asarray(norm.cond_min, np.float64).tolist(),
                  "train_max": np.asarray(norm.cond_max, np.float64).tolist(),
                  "warnings": warnings}


def controller_step(model, ctrl):
    """The model step MPPI rolls out, in ``controller.model_dtype`` (see
    ``model.dynamics.inference_step``)."""
    return inference_step(model, ctrl.model_dtype)


def trial_keys(ctrl, n_trials: int):
    """The MPPI noise keys of the trials, from ``controller.seed`` (the same seed, the same
    trials)."""
    return jax.random.split(jax.random.PRNGKey(ctrl.seed), n_trials)


def check_model(model, scene: Scene, sim: SimConfig, source: str) -> None:
    """A clear error for a model of another representation or dimension than the run's."""
    if model.n_nodes != scene.n_nodes or abs(model.dt - scene.sample_dt) > 1e-9:
        raise ConfigError(f"model ({source}): {model.n_nodes} nodes at {model.dt:g} s does not "
                          f"match dataset.representation.n_nodes={scene.n_nodes} at "
                          f"{scene.sample_dt:g} s")
    if model.dim != scene.dim:
        raise ConfigError(f"model ({source}): {model.dim} coordinates per node; sim.model="
                          f"{sim.model} needs {scene.dim} (a model trained on a {sim.model} "
                          "dataset)")


def observation_info(ev, observer, traces) -> dict:
    """control.json's ``observation``: the camera's settings and its estimate's error."""
    if observer is None:
        return {"kind": "exact"}
    o = ev.observation
    info = observer.info | {
        "n_markers": o.n_markers, "fps": o.fps, "noise_std_m": o.noise_std,
        "latency_frames": o.latency_frames, "dropout": o.dropout, "seed": o.seed,
        # the estimate's node error [cm] over every control step of every trial
        "estimate_err_cm": {"mean": float(100 * traces["obs_err"].mean()),
                            "max": float(100 * traces["obs_err"].max())}}
    if o.kind == "markerless":
        info |= {"n_dense": o.n_dense, "end_offset_m": o.end_offset}
    return info


def report_extra(cfg: dict, task, run, source: str, plant, cond_info, observer) -> dict:
    """What control.json says beside the summary: the run's settings and provenance."""
    sim, ctrl, ev = cfg["sim"], cfg["controller"], cfg["eval"]
    n_steps = int(round(ev.max_time / ctrl.dt))
    extra = {"task": ev.task, "model_source": source, "plant": plant.kind, "robot": sim.robot,
             "device": getattr(jax.devices()[0], "device_kind", str(jax.devices()[0])),
             "versions": versions(), "date": now(), "trials_wall_s": run.wall_s,
             "n_devices": sharding.n_devices() if plant.kind == "jax" else 1,
             "targets_wall_s": task.wall_s, "control_steps_per_trial": n_steps,
             "n_trials_requested": ev.n_trials, "controller": to_dict(ctrl),
             "eval": to_dict(ev), "target_tcp_poses": task.target_poses[:1].tolist(),
             "paper": report.paper_figures(ev.task, ev.scenario), "scenario": ev.scenario}
    # what the early stop (eval.early_stop_hold_s) saved: trial steps simulated, and with
    # the jax plant the batch size of each call (it halves as trials finish)
    extra["early_stop"] = {
        "hold_s": ev.early_stop_hold_s if run.stop_tol is not None else None,
        "simulated_fraction": float(run.traces["simulated_steps"].mean() / n_steps)}
    if run.rows_per_call:
        extra["early_stop"]["rows_per_call"] = run.rows_per_call
    if cond_info is not None:
        extra["conditioning"] = cond_info
    extra |= task.info  # u_target; task_setup (a failure mode)
    extra["observation"] = observation_info(ev, observer, run.traces)
    return extra


def render_videos(sim: SimConfig, ev, task, traces, dt: float, run_dir: Path) -> list:
    """The first ``eval.render_trials`` trials as videos, from the plants' start."""
    k = min(ev.render_trials, len(task.targets))
    m0 = build_model(sim)  # the start: the keyframe (with an arm: its home posture)
    q_start, p_start = task.start if task.start is not None else (
        m0.key_qpos[0] if m0.nkey else m0.qpos0, np.array([0.0, 0.0, sim.tcp_height, 0.0]))
    q0 = np.broadcast_to(q_start, (k, 1, traces["qpos"].shape[-1]))
    p0 = np.broadcast_to(p_start, (k, 1, 4))
    return render_trials(sim, np.concatenate([q0, traces["qpos"][:k]], 1),
                         np.concatenate([p0, traces["tcp"][:k]], 1), task.targets[:k], dt,
                         run_dir, k)


def control_stage(cfg: dict, run_dir: Path) -> dict:
    sim, ds, ctrl, ev = cfg["sim"], cfg["dataset"], cfg["controller"], cfg["eval"]
    n_trials = cfg["n_trials"]  # eval.n_trials, or eval.n_trials_cpu without a GPU (parse)
    scene = Scene.from_config(sim, ds)
    observer = None  # (pipeline.parse has checked the camera rate)
    if ev.observation.kind != "exact":
        observer = observe.make_observer(ev.observation, sim, ds.representation,
                                         scene.sample_dt, scene.dim)
    # the targets before the model: every cheap check before any training or trial
    task = make_task(sim, ds, ev, ctrl, n_trials)
    model, source = load_control_model(cfg, run_dir)
    check_model(model, scene, sim, source)
    log.info(f"control: model = {source}")
    cond, cond_info = eval_cond(model, sim)
    if n_trials < ev.n_trials:
        log.info(f"control: no GPU, so {n_trials} of eval.n_trials={ev.n_trials} trials "
                 "(eval.n_trials_cpu=0 runs all)")
    mppi = make_mppi(ctrl, controller_step(model, ctrl), model.params, scene)
    plant = make_plant(sim, ds.representation, model.dt, task.start)
    # the camera's own stream: the controller's keys stay those of an exact run
    obs_keys = jax.random.split(jax.random.PRNGKey(ev.observation.seed), n_trials)
    run = evaluate(plant, mppi, ctrl, task, model.params, trial_keys(ctrl, n_trials),
                   batch=ev.batch, observer=observer, obs_keys=obs_keys, cond=cond)
    summary = closed_loop.summarize(run.traces, ctrl.dt, ev.success_tol)
    extra = report_extra(cfg, task, run, source, plant, cond_info, observer)
    figures = report.write(summary, run.traces, task.targets, run_dir, ctrl.dt,
                           ev.success_tol, extra)
    if ev.scenario != "none":
        figures["lab_table"] = report.write_lab_table(ev.scenario, figures, ev.max_time,
                                                      run_dir)
    if ev.render and ev.render_trials:
        figures["videos"] = render_videos(sim, ev, task, run.traces, ctrl.dt, run_dir)
    return figures
