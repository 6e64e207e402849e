"""The single dispatch point for plants, backends and tasks.

    env = dlo_jax.env.make("u_shape", n_trials=4)        # scene + task + plant
    env.task.targets                                      # [B, n, D] absolute node positions
    env.plant                                             # JaxPlant, MujocoPlant, ...

* ``make_plant(sim, rep, sample_dt, start)``: the plant ``sim`` asks for: its backend
  (``sim.backend``, ``auto`` resolved once here), model (planar, spatial) and robot (none,
  the Panda). ``plant.kind`` says how it is driven: ``"jax"`` (pure functions of one
  trial, vmapped and scanned from outside: ``eval.closed_loop.make_jax_batch``) or
  ``"mujoco"`` (C MuJoCo stepping a batch host-side: ``closed_loop.run_mujoco_batch``).
* ``make_task(sim, ds, ev, ctrl, n_trials)``: ``eval.task``'s targets, the plants' start
  and the success criteria, from the cable's own equilibria (``env.targets``).
* ``make(name, n_trials, sim=, dataset=, eval=, controller=)``: both, and the scene, from
  config objects (defaults: the dataclasses'; ``name`` sets ``eval.task``).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from dlo_jax.config import (TASKS, ConfigError, ControllerConfig, DatasetConfig, EvalConfig,
                            RepresentationConfig, SimConfig)
from dlo_jax.env.targets import (check_target, check_task_poses, random_goals,
                                 spatial_equilibrium, task_setup)
from dlo_jax.env.plant import (ArmMujocoPlant, JaxArmPlant, JaxPlant, MujocoPlant,
                               SpatialJaxPlant)
from dlo_jax.env.scene import Scene
from dlo_jax.sim.backends import resolve_backend
from dlo_jax.sim.model import build_model, cable_only, capsule_centers, chain


def make_plant(sim: SimConfig, rep: RepresentationConfig, sample_dt: float, start=None):
    """-> the closed-loop plant of ``sim`` (see the module docstring). ``start``: (qpos,
    TCP pose [4]) of a rest state the trials start from (planar, without the arm); None:
    the straight cable (with the arm: its home posture)."""
    arm = sim.robot == "panda"
    if start is not None and (arm or sim.model != "planar"):
        raise ConfigError(f"a task's start state is planar and without the arm (sim.model="
                          f"{sim.model}, sim.robot={sim.robot})")
    if resolve_backend(sim) == "jax":
        if arm:  # the one-way JAX arm (IK + servo model) drives the cable step
            return JaxArmPlant(sim, rep, sample_dt)
        if sim.model == "spatial":
            return SpatialJaxPlant(sim, rep, sample_dt)
        return JaxPlant(sim, rep, sample_dt, start)
    # mujoco and mjx: C MuJoCo steps the trials (with the arm: mink -> servos -> mj_step)
    return ArmMujocoPlant(sim, rep, sample_dt) if arm else MujocoPlant(sim, rep, sample_dt, start)


@dataclass(frozen=True)
class Task:
    """What the trials aim at and how they are judged."""

    name: str  # eval.task
    targets: np.ndarray  # [B, n, D] absolute node positions, one per trial
    target_poses: np.ndarray  # [B, 4] the TCP poses whose equilibria they are
    start: tuple | None  # (qpos, TCP pose [4]) the plants start from; None: straight
    success_tol: float  # [m] every node within it: success
    max_time: float  # [s] a trial's length
    hold_s: float  # [s] held this long, a trial stops early (>= max_time: never)
    wall_s: float  # [s] building the targets took
    info: dict[str, Any] = field(default_factory=dict)  # for control.json
    # the fixed target's settled equilibrium (``env.targets.UTarget``: qpos, TCP pose);
    # None for random goals
    equilibrium: Any = None


def _fixed_target(sim, ds, ev, ctrl):
    """The U (or a failure mode's target and start; planar) -> (UTarget, TaskSetup | None,
    info). The target shapes are the cable's own (with an arm: those of the ideal TCP)."""
    check_task_poses(ev, ctrl, sim)
    if sim.model == "spatial":  # the settled 3D shape; the start (straight, taut) its own rest
        rest = capsule_centers(build_model(cable_only(sim)).qpos0.copy(), chain(sim))
        u = spatial_equilibrium(
            cable_only(sim), ev.u_shape_pose, ds.representation, ctrl,
            rest[np.asarray(ds.representation.node_indices())], ev.success_tol)
        return u, None, {"u_target": u.info()}
    setup = task_setup(cable_only(sim), ev, ds.representation)
    info = {"u_target": setup.target.info()}
    if ev.task != "u_shape":
        info["task_setup"] = setup.info | (
            {} if setup.start is None else {"start": setup.start.info()})
    return setup.target, setup, info


def make_task(sim: SimConfig, ds: DatasetConfig, ev: EvalConfig, ctrl: ControllerConfig,
              n_trials: int) -> Task:
    """``eval.task``'s ``n_trials`` targets (the U and the failure modes: one shape for all;
    random_goals: held-out goals from ``eval.goal_seed``), checked against the cable."""
    t0 = time.perf_counter()
    start, info, u = None, {}, None
    if ev.task == "random_goals":
        tgt, poses = random_goals(cable_only(sim), ds, ev, n_trials)
    else:
        u, setup, info = _fixed_target(sim, ds, ev, ctrl)
        tgt, poses = np.repeat(u.nodes, n_trials, 0), np.repeat(u.pose, n_trials, 0)
        if setup is not None and setup.start is not None:
            start = (setup.start.qpos, setup.start.pose[0])
    check_target(tgt, ds.representation.n_nodes, sim)
    return Task(ev.task, tgt, poses, start, ev.success_tol, ev.max_time, ev.early_stop_hold_s,
                time.perf_counter() - t0, info, u)


class Env(NamedTuple):
    scene: Scene
    task: Task
    plant: Any  # see make_plant


def make(name: str = "u_shape", n_trials: int = 1, *, sim: SimConfig | None = None,
         dataset: DatasetConfig | None = None, eval: EvalConfig | None = None,  # noqa: A002
         controller: ControllerConfig | None = None) -> Env:
    """The scene, task and plant of ``name`` (one of ``config.TASKS``) for ``n_trials``
    trials. The config objects default to the dataclasses' defaults (the paper's cable,
    dataset and U pose); ``controller`` only bounds the task's TCP poses."""
    if name not in TASKS:
        raise ConfigError(f"dlo_jax.env.make: task {name!r}: allowed: {', '.join(TASKS)}")
    if not isinstance(n_trials, int) or isinstance(n_trials, bool) or n_trials < 1:
        raise ConfigError(f"dlo_jax.env.make: n_trials={n_trials!r}: an integer >= 1")
    sim = SimConfig() if sim is None else sim
    ds = DatasetConfig() if dataset is None else dataset
    ev = dataclasses.replace(EvalConfig() if eval is None else eval, task=name)
    ctrl = ControllerConfig() if controller is None else controller
    for c in (sim, ctrl):
        c.validate()
    ds.validate(sim)
    ev.validate(sim)
    task = make_task(sim, ds, ev, ctrl, n_trials)
    scene = Scene.from_config(sim, ds)
    return Env(scene, task, make_plant(sim, ds.representation, scene.sample_dt, task.start))
