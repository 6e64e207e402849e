"""The ``control`` stage (``+experiment=u_shape|random_goals``): model, plant, trials, files.

Model: ``checkpoint=PATH`` if given; else ``eval.model``: ``train`` (generate + train the
configured dataset and model, both cached by config hash), ``pretrained`` (the model
shipped in the package), or ``auto`` = train when JAX sees a GPU, the shipped model
otherwise (it says which). Plant: the ``jax`` backend runs plant and controller as one
compiled scan per batch (planar or spatial step); otherwise C MuJoCo steps the trials in
threads. ``sim.model=spatial``: the model's nodes, targets and errors are xyz, MPPI
commands z too (``controller.z_bounds``), and the U target is the settled 3D
equilibrium under gravity (``targets.spatial_equilibrium``).
"""
from __future__ import annotations

import dataclasses
import json
import logging
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax import sharding
from dlo_jax.config import ConfigError, SimConfig, cable_values, n_physics_steps, to_dict
from dlo_jax.control.mppi import make_mppi
from dlo_jax.data.generate import content_configs
from dlo_jax.data.representation import node_dim
from dlo_jax.eval import closed_loop, observe, report, targets
from dlo_jax.eval.plant import (ArmMujocoPlant, JaxArmPlant, JaxPlant, MujocoPlant,
                                 SpatialJaxPlant)
from dlo_jax.eval.render import render_trials
from dlo_jax.model import conditioning
from dlo_jax.model.dynamics import inference_step
from dlo_jax.model.pretrained import DEFAULT_NAME, load_pretrained, shipped_for
from dlo_jax.model.train import load_model
from dlo_jax.sim.backends import resolve_backend
from dlo_jax.sim.model import build_model, cable_only, capsule_centers, chain
from dlo_jax.stages.model import train_stage

log = logging.getLogger(__name__)
# the CPU's model where no MLP of the run's dataset and cable ships
CPU_STAND_IN = "mlp_tracking"


def load_control_model(cfg: dict, run_dir: Path):
    """-> (LoadedModel, description of where it came from)."""

    if cfg["checkpoint"] is not None:
        return load_model(cfg["checkpoint"]), f"checkpoint {cfg['checkpoint']}"
    src = cfg["eval"].model
    if src == "auto":
        src = "train" if cfg["gpu"] else "pretrained"
    if src == "pretrained":
        # the shipped model of this dataset and architecture, else the paper's; without a
        # GPU (auto) the shipped MLP of this dataset first, if eval.cpu_model=mlp
        sim, arm = cfg["sim"], cfg["sim"].robot != "none"
        if arm:  # a model learns the cable's answer to the TCP's motion, whatever moves
            # the TCP: the arm's runs match the shipped models of the cable without it
            sim = dataclasses.replace(sim, robot="none", integrator=SimConfig().integrator)
        content = content_configs(sim, cfg["dataset"])
        name = None
        without = " (trained without the arm)" if arm else ""
        if cfg["eval"].model == "auto" and cfg["eval"].cpu_model == "mlp":
            name = shipped_for(content["dataset"], None, sim_content=content["sim"], kind="mlp")
            if (name is None and cfg["sim"].model == "planar" and shipped_for(
                    content["dataset"], cfg["model"], sim_content=content["sim"]) is None):
                # nothing ships for this cable: rather than the paper's biLSTM (seconds a
                # control step on a CPU), the planar paper cable's MLP
                name, without = CPU_STAND_IN, (
                    f" standing in: no shipped MLP of dataset={cfg['dataset'].name} and this "
                    "cable, so the paper cable's; a GPU run (eval.model=auto) trains this "
                    "cable's own model")
                log.warning(f"control: no shipped MLP of dataset={cfg['dataset'].name} and "
                            f"this cable: {CPU_STAND_IN} (the paper's cable) stands in")
        if name is not None:
            m = load_pretrained(name)
            return m, (f"the shipped pretrained MLP {m.meta['source']}{without} (no GPU and "
                       "eval.cpu_model=mlp: the biLSTM takes seconds a control step on a CPU; "
                       "eval.cpu_model=same runs the configured model's)")
        name = shipped_for(content["dataset"], cfg["model"], sim_content=content["sim"])
        m = load_pretrained(name or DEFAULT_NAME)
        why = without if name else (
            f" (none ships for dataset={cfg['dataset'].name}, this cable and scene, and "
            f"model.kind={cfg['model'].kind}: the paper's biLSTM stands in; "
            "eval.model=train trains one)")
        if not name:
            log.warning(f"control: no shipped model of model.kind={cfg['model'].kind} for "
                        f"dataset={cfg['dataset'].name} and this cable: {DEFAULT_NAME} "
                        "stands in")
        return m, (f"the shipped pretrained model {m.meta['source']}{why} "
                   "(eval.model=pretrained or no GPU)")
    if not cfg["gpu"]:  # say what the next hours are before they start
        ds, t = cfg["dataset"], cfg["train"]
        log.warning(f"control: eval.model={cfg['eval'].model} without a GPU: this run first "
                    f"generates dataset={ds.name} ({ds.n_trajectories} trajectories, "
                    f"{ds.n_trajectories * n_physics_steps(ds, cfg['sim']):.2g} physics steps; "
                    f"once, then cached) and trains a {cfg['model'].kind} {t.epochs} epochs on "
                    "it, which takes hours on a CPU; checkpoint=DIR skips both")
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


def control_stage(cfg: dict, run_dir: Path) -> dict:
    from tqdm.auto import tqdm

    sim, ds, ctrl, ev = cfg["sim"], cfg["dataset"], cfg["controller"], cfg["eval"]
    n_nodes = ds.representation.n_nodes
    sample_dt = ds.record_every * sim.timestep
    # every cheap check before the model, the targets or any trial
    n_trials = cfg["n_trials"]  # eval.n_trials, or eval.n_trials_cpu without a GPU (parse)
    backend = resolve_backend(sim)
    dim = node_dim(sim.model)  # xy, or xyz for the spatial model
    plant_kind = "jax" if backend == "jax" else "mujoco"
    observer = None
    if ev.observation.kind != "exact":  # (pipeline.parse has checked the camera rate)
        observer = observe.make_observer(ev.observation, sim, ds.representation, sample_dt, dim)
    setup, u_target, start = None, None, None
    if ev.task != "random_goals":
        targets.check_task_poses(ev, ctrl, sim)
        t0 = time.perf_counter()
        # the target shapes are the cable's own (with an arm: those of the ideal TCP)
        if dim == 3:  # the settled 3D shape; the start (straight, taut) is its own rest
            rest = capsule_centers(build_model(cable_only(sim)).qpos0.copy(), chain(sim))
            u_target = targets.spatial_equilibrium(
                cable_only(sim), ev.u_shape_pose, ds.representation, ctrl,
                rest[np.asarray(ds.representation.node_indices())], ev.success_tol)
        else:  # the U, or a failure mode's target and start (planar only: EvalConfig)
            setup = targets.task_setup(cable_only(sim), ev, ds.representation)
            u_target = setup.target
            if setup.start is not None:  # (qpos, TCP pose) the plants start from
                start = (setup.start.qpos, setup.start.pose[0])
        t_u = time.perf_counter() - t0
    model, source = load_control_model(cfg, run_dir)
    if model.n_nodes != n_nodes or abs(model.dt - sample_dt) > 1e-9:
        raise ConfigError(f"model ({source}): {model.n_nodes} nodes at {model.dt:g} s does not "
                          f"match dataset.representation.n_nodes={n_nodes} at {sample_dt:g} s")
    if model.dim != dim:
        raise ConfigError(f"model ({source}): {model.dim} coordinates per node; sim.model="
                          f"{sim.model} needs {dim} (a model trained on a {sim.model} dataset)")
    log.info(f"control: model = {source}")
    cond, cond_info = eval_cond(model, sim)
    if n_trials < ev.n_trials:
        log.info(f"control: no GPU, so {n_trials} of eval.n_trials={ev.n_trials} trials "
                 "(eval.n_trials_cpu=0 runs all)")
    t0 = time.perf_counter()
    if u_target is not None:
        tgt = np.repeat(u_target.nodes, n_trials, 0)
        poses = np.repeat(u_target.pose, n_trials, 0)
    else:
        tgt, poses = targets.random_goals(cable_only(sim), ds, ev, n_trials)
    targets.check_target(tgt, n_nodes, sim)
    t_targets = time.perf_counter() - t0 + (t_u if u_target is not None else 0.0)

    mppi = make_mppi(ctrl, controller_step(model, ctrl), model.params, n_nodes, model.dt, sim.tcp_height,
                     (sim.clamp_vertex_x, 0.0),
                     ds.reach_margin * (sim.reach if dim == 3 else sim.reach_xy),
                     dim=dim, clamp_z=sim.clamp_vertex[1] if dim == 3 else None,
                     grip_arc=sim.grip_arc(ds.representation))
    n_steps = int(round(ev.max_time / ctrl.dt))
    keys = trial_keys(ctrl, n_trials)
    # the camera's own stream: the controller's keys stay those of an exact run
    obs_keys = jax.random.split(jax.random.PRNGKey(ev.observation.seed), n_trials)

    B = sharding.round_up(min(ev.batch, n_trials))  # trials split over all local devices
    if plant_kind == "jax":

        params = sharding.put_replicated(model.params)
        if sim.robot == "panda":  # the one-way JAX arm (IK + servo model) drives the cable step
            plant = JaxArmPlant(sim, ds.representation, model.dt)
        elif dim == 3:
            plant = SpatialJaxPlant(sim, ds.representation, model.dt)
        else:
            plant = JaxPlant(sim, ds.representation, model.dt, start)
        run = closed_loop.make_jax_batch(plant, mppi, ctrl, model.dt, n_steps, observer=observer,
                                         cond=cond)
    else:

        # with the arm: trials one after the other, mink -> servos -> mj_step per step
        plant = (ArmMujocoPlant(sim, ds.representation, model.dt) if sim.robot == "panda"
                 else MujocoPlant(sim, ds.representation, model.dt, start))
    hold_steps = int(round(ev.early_stop_hold_s / ctrl.dt))
    stop_tol = ev.success_tol if ev.early_stop_hold_s < ev.max_time else None
    parts, rows_per_call = [], []
    t1 = time.perf_counter()
    bar = tqdm(total=n_trials, unit="trial", desc=f"{ev.task} ({plant_kind} plant)", disable=None)
    quarter = [1]  # without a terminal (no bar), the log says each quarter of the way

    def show():
        bar.refresh()
        if bar.disable and bar.n >= quarter[0] * n_trials / 4:
            log.info("control: %d %% of the trials simulated, %.0f s", 100 * bar.n / n_trials,
                     time.perf_counter() - t1)
            quarter[0] = int(4 * bar.n / n_trials) + 1
    for a in range(0, n_trials, B):
        sl = slice(a, min(a + B, n_trials))
        k, g, k_obs = keys[sl], tgt[sl], obs_keys[sl]
        base = bar.n

        def tick(frac, _base=base, _k=len(g)):
            bar.n = _base + frac * _k
            show()

        if plant_kind == "jax":
            pad = B - len(g)  # one compiled shape for every batch
            kp = jnp.concatenate([k, jnp.repeat(k[-1:], pad, 0)]) if pad else k
            gp = np.concatenate([g, np.repeat(g[-1:], pad, 0)]) if pad else g
            args = (kp, jnp.asarray(gp))
            if observer is not None:
                args += (jnp.concatenate([k_obs, jnp.repeat(k_obs[-1:], pad, 0)]) if pad
                         else k_obs,)
            tr = run(params, *sharding.put_batch(args), progress=tick, stop_tol=stop_tol,
                     hold_steps=hold_steps)
            rows_per_call.append(tr.pop("chunk_rows").tolist())
            tr = {key: v[:len(g)] for key, v in tr.items()}
        else:
            tr = closed_loop.run_mujoco_batch(plant, mppi, ctrl, model.dt, n_steps, model.params,
                                              k, g, tick, stop_tol=stop_tol,
                                              hold_steps=hold_steps, observer=observer,
                                              obs_keys=k_obs, cond=cond)
        parts.append(tr)
        bar.n = sl.stop
        show()
    bar.close()
    wall = time.perf_counter() - t1
    traces = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    summary = closed_loop.summarize(traces, ctrl.dt, ev.success_tol)
    extra = {"task": ev.task, "model_source": source, "plant": plant_kind, "robot": sim.robot,
             "device": getattr(jax.devices()[0], "device_kind", str(jax.devices()[0])),
             "trials_wall_s": wall, "n_devices": sharding.n_devices() if plant_kind == "jax" else 1, "targets_wall_s": t_targets,
             "control_steps_per_trial": n_steps, "n_trials_requested": ev.n_trials,
             "controller": to_dict(ctrl), "eval": to_dict(ev), "target_tcp_poses": poses[:1].tolist(),
             "paper": report.paper_figures(ev.task, ev.scenario), "scenario": ev.scenario}
    # what the early stop (eval.early_stop_hold_s) saved: trial steps simulated, and with
    # the jax plant the batch size of each call (it halves as trials finish)
    extra["early_stop"] = {
        "hold_s": ev.early_stop_hold_s if stop_tol is not None else None,
        "simulated_fraction": float(traces["simulated_steps"].mean() / n_steps)}
    if rows_per_call:
        extra["early_stop"]["rows_per_call"] = rows_per_call
    if cond_info is not None:
        extra["conditioning"] = cond_info
    if u_target is not None:
        extra["u_target"] = u_target.info()
    if setup is not None and ev.task != "u_shape":
        extra["task_setup"] = setup.info | (
            {} if setup.start is None else {"start": setup.start.info()})
    extra["observation"] = {"kind": "exact"} if observer is None else observer.info | {
        "n_markers": ev.observation.n_markers, "fps": ev.observation.fps,
        "noise_std_m": ev.observation.noise_std, "latency_frames": ev.observation.latency_frames,
        "dropout": ev.observation.dropout, "seed": ev.observation.seed,
        # the estimate's node error [cm] over every control step of every trial
        "estimate_err_cm": {"mean": float(100 * traces["obs_err"].mean()),
                            "max": float(100 * traces["obs_err"].max())}}
    if observer is not None and ev.observation.kind == "markerless":
        extra["observation"] |= {"n_dense": ev.observation.n_dense,
                                 "end_offset_m": ev.observation.end_offset}
    figures = report.write(summary, traces, tgt, run_dir, ctrl.dt, ev.success_tol, extra)
    if ev.scenario != "none":
        figures["lab_table"] = report.write_lab_table(ev.scenario, figures, ev.max_time,
                                                      run_dir)
    if ev.render and ev.render_trials:

        k = min(ev.render_trials, n_trials)
        m0 = build_model(sim)  # the start: the keyframe (with an arm: its home posture)
        q_start, p_start = start if start is not None else (
            m0.key_qpos[0] if m0.nkey else m0.qpos0, np.array([0.0, 0.0, sim.tcp_height, 0.0]))
        q0 = np.broadcast_to(q_start, (k, 1, traces["qpos"].shape[-1]))
        p0 = np.broadcast_to(p_start, (k, 1, 4))
        figures["videos"] = render_trials(
            sim, np.concatenate([q0, traces["qpos"][:k]], 1),
            np.concatenate([p0, traces["tcp"][:k]], 1), tgt[:k], ctrl.dt, run_dir, k)
    return figures
