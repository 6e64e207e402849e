"""The ``control`` stage (``+experiment=u_shape|random_goals``): model, plant, trials, files.

Model: ``checkpoint=PATH`` if given; else ``eval.model``: ``train`` (generate + train the
configured dataset and model, both cached by config hash), ``pretrained`` (the model
shipped in the package), or ``auto`` = train when JAX sees a GPU, the shipped model
otherwise (it says which). Plant: the ``jax`` backend runs plant and controller as one
compiled scan per batch; otherwise C MuJoCo steps the trials in threads.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax.config import ConfigError, to_dict
from dlo_jax.control import closed_loop, report, targets
from dlo_jax.control.mppi import make_mppi
from dlo_jax.model.dynamics import inference_step
from dlo_jax.sim.backends import resolve_backend
from dlo_jax.train_stage import train_stage


def _on_gpu() -> bool:
    return jax.default_backend() == "gpu"


def load_control_model(cfg: dict, run_dir: Path):
    """-> (LoadedModel, description of where it came from)."""
    from dlo_jax.data.generate import content_configs
    from dlo_jax.model.pretrained import DEFAULT_NAME, load_pretrained, shipped_for
    from dlo_jax.model.train import load_model

    if cfg["checkpoint"] is not None:
        return load_model(cfg["checkpoint"]), f"checkpoint {cfg['checkpoint']}"
    src = cfg["eval"].model
    if src == "auto":
        src = "train" if _on_gpu() else "pretrained"
    if src == "pretrained":
        # the shipped model of this dataset and architecture, else the paper's
        name = shipped_for(content_configs(cfg["sim"], cfg["dataset"])["dataset"], cfg["model"])
        m = load_pretrained(name or DEFAULT_NAME)
        why = "" if name else f" (none ships for dataset={cfg['dataset'].name} and this model)"
        return m, (f"the shipped pretrained model {m.meta['source']}{why} "
                   "(eval.model=pretrained or no GPU)")
    figures = train_stage(cfg, run_dir)
    (run_dir / "train.json").write_text(json.dumps(figures, indent=1))
    return load_model(figures["checkpoint_dir"]), f"trained here: {figures['checkpoint_dir']}"


def controller_step(model, ctrl):
    """The model step MPPI rolls out, in ``controller.model_dtype`` (see
    ``model.dynamics.inference_step``)."""
    return inference_step(model, ctrl.model_dtype)


def control_stage(cfg: dict, run_dir: Path) -> dict:
    from tqdm.auto import tqdm

    sim, ds, ctrl, ev = cfg["sim"], cfg["dataset"], cfg["controller"], cfg["eval"]
    n_nodes = ds.representation.n_nodes
    sample_dt = ds.record_every * sim.timestep
    # every cheap check before the model, the targets or any trial
    n_trials = ev.n_trials
    if not _on_gpu() and ev.n_trials_cpu:
        n_trials = min(ev.n_trials, ev.n_trials_cpu)
    backend = resolve_backend(sim)
    # the jax plant is the planar step's; the spatial model's trials step in C MuJoCo
    plant_kind = "jax" if backend == "jax" and sim.model == "planar" else "mujoco"
    u_target = None
    if ev.task == "u_shape":
        targets.check_u_pose(ev, ctrl)
        t0 = time.perf_counter()
        u_target = targets.u_shape_equilibrium(sim, ev, ds.representation)
        t_u = time.perf_counter() - t0
    model, source = load_control_model(cfg, run_dir)
    if model.n_nodes != n_nodes or abs(model.dt - sample_dt) > 1e-9:
        raise ConfigError(f"model ({source}): {model.n_nodes} nodes at {model.dt:g} s does not "
                          f"match dataset.representation.n_nodes={n_nodes} at {sample_dt:g} s")
    print(f"control: model = {source}")
    if n_trials < ev.n_trials:
        print(f"control: no GPU, so {n_trials} of eval.n_trials={ev.n_trials} trials "
              "(eval.n_trials_cpu=0 runs all)")
    t0 = time.perf_counter()
    if u_target is not None:
        tgt = np.repeat(u_target.nodes, n_trials, 0)
        poses = np.repeat(u_target.pose, n_trials, 0)
    else:
        tgt, poses = targets.random_goals(sim, ds, ev, n_trials)
    targets.check_target(tgt, n_nodes, sim)
    t_targets = time.perf_counter() - t0 + (t_u if u_target is not None else 0.0)

    mppi = make_mppi(ctrl, controller_step(model, ctrl), model.params, n_nodes, model.dt, sim.tcp_height,
                     (sim.clamp_vertex_x, 0.0), ds.reach_margin * sim.reach_xy)
    n_steps = int(round(ev.max_time / ctrl.dt))
    keys = jax.random.split(jax.random.PRNGKey(ev.seed), n_trials)
    from dlo_jax import sharding

    B = sharding.round_up(min(ev.batch, n_trials))  # trials split over all local devices
    if plant_kind == "jax":
        from dlo_jax.control.plant import JaxPlant

        params = sharding.put_replicated(model.params)
        run = closed_loop.make_jax_batch(JaxPlant(sim, ds.representation, model.dt), mppi,
                                         ctrl, model.dt, n_steps)
    else:
        from dlo_jax.control.plant import MujocoPlant

        plant = MujocoPlant(sim, ds.representation, model.dt)
    hold_steps = int(round(ev.early_stop_hold_s / ctrl.dt))
    stop_tol = ev.success_tol if ev.early_stop_hold_s < ev.max_time else None
    parts = []
    t1 = time.perf_counter()
    bar = tqdm(total=n_trials, unit="trial", desc=f"{ev.task} ({plant_kind} plant)", disable=None)
    for a in range(0, n_trials, B):
        sl = slice(a, min(a + B, n_trials))
        k, g = keys[sl], tgt[sl]
        if plant_kind == "jax":
            pad = B - len(g)  # one compiled shape for every batch
            kp = jnp.concatenate([k, jnp.repeat(k[-1:], pad, 0)]) if pad else k
            gp = np.concatenate([g, np.repeat(g[-1:], pad, 0)]) if pad else g
            tr = jax.tree_util.tree_map(
                lambda x: np.asarray(x)[:len(g)],
                run(params, *sharding.put_batch((kp, jnp.asarray(gp)))))
        else:
            base = bar.n

            def tick(frac, _base=base, _k=len(g)):
                bar.n = _base + frac * _k
                bar.refresh()

            tr = closed_loop.run_mujoco_batch(plant, mppi, ctrl, model.dt, n_steps, model.params,
                                              k, g, tick, stop_tol=stop_tol,
                                              hold_steps=hold_steps)
        parts.append(tr)
        bar.n = sl.stop
        bar.refresh()
    bar.close()
    wall = time.perf_counter() - t1
    traces = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    summary = closed_loop.summarize(traces, ctrl.dt, ev.success_tol)
    extra = {"task": ev.task, "model_source": source, "plant": plant_kind,
             "device": getattr(jax.devices()[0], "device_kind", str(jax.devices()[0])),
             "trials_wall_s": wall, "n_devices": sharding.n_devices() if plant_kind == "jax" else 1, "targets_wall_s": t_targets,
             "control_steps_per_trial": n_steps, "n_trials_requested": ev.n_trials,
             "controller": to_dict(ctrl), "eval": to_dict(ev), "target_tcp_poses": poses[:1].tolist(),
             "paper": report.PAPER.get(ev.task)}
    if u_target is not None:
        extra["u_target"] = u_target.info()
    figures = report.write(summary, traces, tgt, run_dir, ctrl.dt, ev.success_tol, extra)
    if ev.render and ev.render_trials:
        from dlo_jax.control.render import render_trials
        from dlo_jax.sim.model import build_model

        k = min(ev.render_trials, n_trials)
        q0 = np.broadcast_to(build_model(sim).qpos0, (k, 1, traces["qpos"].shape[-1]))
        p0 = np.broadcast_to(np.array([0.0, 0.0, sim.tcp_height, 0.0]), (k, 1, 4))
        figures["videos"] = render_trials(
            sim, np.concatenate([q0, traces["qpos"][:k]], 1),
            np.concatenate([p0, traces["tcp"][:k]], 1), tgt[:k], ctrl.dt, run_dir, k)
    return figures
