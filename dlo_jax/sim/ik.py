"""Differential IK of the Panda's grip frame to a TCP target (x, y, z, psi), tool down.

Two solvers of one problem, per control step of length dt from joint positions q:

    min_dq  |J dq - e|^2 + w^2 |dq - (q_home - q)|^2 + damping |dq|^2
    s.t.    limit_gain (q_min - q) <= dq <= limit_gain (q_max - q),  |dq| <= qd_max dt

with e the grip frame's 6D error to the target (position [m], rotation [rad]) and w the
posture task's cost (it fixes the arm's redundant dof):

* ``jax_ik_step``: damped least squares in JAX (``panda_kinematics.dls_step`` on
  jax.numpy), a pure function of (q [..., 7], target [..., 4]) to be jitted and vmapped
  (the batched plant of later work); the box constraints by clamp-and-resolve passes;
* ``MinkIK``: mink's QP (FrameTask + PostureTask, ConfigurationLimit + VelocityLimit,
  solved by daqp) on the arm's MuJoCo model: the C MuJoCo path. mink's frame error is
  the SE(3) log in the grip frame where ours is the world position and rotation vector
  difference; the two agree to second order in the per-step error (1 ms steps: < 1 um).

Both integrate a *commanded* configuration open loop (as mink's examples do): the servos
then track it; feeding back the measured q would make the IK fight the servos' lag.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mink
import mujoco
import numpy as np

from dlo_jax.config import SimConfig
from dlo_jax import panda_kinematics as pk
from dlo_jax.sim import panda


def ik_params(sim: SimConfig) -> dict:
    """The IK's constants of a config (static: they shape the compiled function)."""
    return dict(base=tuple(sim.robot_base), yaw=float(sim.robot_base_yaw), dt=sim.timestep,
                damping=sim.robot_ik_damping, posture_cost=sim.robot_ik_posture)


def jax_ik_step(q, target, base=pk.DEFAULT_BASE, yaw=pk.DEFAULT_BASE_YAW, dt=0.001,
                damping=1e-4, posture_cost=1e-3):
    """q [..., 7], target (x, y, z, psi) [..., 4] -> commanded q one step later [..., 7]."""
    return pk.dls_step(q, target, base, yaw, dt=dt, damping=damping,
                       posture_cost=posture_cost, xp=jnp)


def make_jax_ik(sim: SimConfig):
    """jitted ``(q [..., 7], target [..., 4]) -> q_next [..., 7]`` with the config's
    constants: leading batch axes broadcast, and ``jax.vmap`` of it works the same (tested)."""
    return jax.jit(functools.partial(jax_ik_step, **ik_params(sim)))


def make_jax_ik_scan(sim: SimConfig):
    """jitted ``(q0 [..., 7], targets [T, ..., 4]) -> q [T, ..., 7]``: one IK step per target."""
    step = functools.partial(jax_ik_step, **ik_params(sim))

    def run(q0, targets):
        def body(q, t):
            q = step(q, t)
            return q, q
        return jax.lax.scan(body, q0, targets)[1]

    return jax.jit(run)


class MinkIK:
    """mink's differential IK on the arm's own MjModel (7 dofs; the cable is not in it).

    ``step(target) -> q`` advances the commanded configuration by one dt towards the target
    (x, y, z, psi) and returns it [7]; ``reset(q)`` sets it.
    """

    def __init__(self, sim: SimConfig, q0=None):
        self.sim = sim
        self.model = mujoco.MjModel.from_xml_string(
            panda.standalone_xml(sim.robot_base, sim.robot_base_yaw, sim.timestep))
        self.configuration = mink.Configuration(self.model)
        self.frame = mink.FrameTask(panda.GRIP_BODY, "site", position_cost=1.0,
                                    orientation_cost=1.0)
        self.posture = mink.PostureTask(self.model, cost=sim.robot_ik_posture)
        self.posture.set_target(pk.Q_HOME)
        self.tasks = [self.frame, self.posture]
        self.limits = [
            mink.ConfigurationLimit(self.model, gain=0.95),
            mink.VelocityLimit(self.model, {panda.JOINTS[i]: float(pk.QD_MAX[i])
                                            for i in range(7)}),
        ]
        self.reset(pk.Q_HOME if q0 is None else q0)

    def reset(self, q) -> None:
        self.configuration.update(np.asarray(q, float))

    @property
    def q(self) -> np.ndarray:
        return self.configuration.q.copy()

    def step(self, target) -> np.ndarray:
        x, y, z, psi = (float(v) for v in target)
        self.frame.set_target(mink.SE3.from_rotation_and_translation(
            mink.SO3.from_z_radians(psi), np.array([x, y, z])))
        v = mink.solve_ik(self.configuration, self.tasks, self.sim.timestep, solver="daqp",
                          damping=self.sim.robot_ik_damping, limits=self.limits)
        self.configuration.integrate_inplace(v, self.sim.timestep)
        return self.q
