"""The Panda as a one-way-coupled TCP source for the batched JAX plant (``sim.robot=panda``
with ``sim.backend=jax``): arm -> TCP, never cable -> arm.

Per physics step, as ``ArmPlant.step`` on C MuJoCo: the JAX damped-least-squares IK
(``sim.ik.jax_ik_step``) advances the commanded joints towards the mocap target, the
servos get ctrl = q_cmd + (kv / kp) qd_cmd, and a model of their response moves the
joints:

* ``servo="model"`` (default): tau = clip(kp (ctrl - q) - kv qd, +-torque limit) -
  damping qd, integrated as MuJoCo's implicitfast does (velocity terms implicit) with the
  arm's joint-space inertia M fixed at the start posture (computed by C MuJoCo from our
  MJCF, armature included; gravity compensated, Coriolis left out);
* ``servo="ideal"``: the joints are the commanded ones (q = q_cmd).

The grip frame's pose (forward kinematics of q) is then the mocap TCP of the planar
``jax`` cable step. The cable's load on the hand is absent (the one-way part): its error
against the coupled C MuJoCo ``ArmPlant`` is measured by ``experiments/bench_arm_jax.py``
(docs/robot.md, benchmarks/RESULTS.md). Arm state: (q, qd, q_cmd), each [7].
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from dlo_jax import panda_kinematics as pk
from dlo_jax.config import ROBOT_SERVOS, SimConfig
from dlo_jax.sim import cable_xml, panda
from dlo_jax.sim.ik import ik_params, jax_ik_step
from dlo_jax.sim.model import cable_only
from dlo_jax.sim.planar_jax import make_step, planar_params


def start_inertia(sim: SimConfig) -> np.ndarray:
    """The arm's joint-space inertia [7, 7] (armature included) at its start posture."""
    m = mujoco.MjModel.from_xml_string(
        panda.standalone_xml(sim.robot_base, sim.robot_base_yaw, sim.timestep))
    d = mujoco.MjData(m)
    d.qpos[:] = cable_xml.arm_home(sim)
    mujoco.mj_forward(m, d)
    M = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, M)
    return M


def make_arm_step(sim: SimConfig, servo: str = "model"):
    """-> ``step((q, qd, q_cmd), target [4]) -> ((q, qd, q_cmd), tcp [4])``: one physics
    step of the arm towards the mocap target (x, y, z, psi); tcp is the measured grip pose.
    Pure jnp (jit, vmap, scan)."""
    if servo not in ROBOT_SERVOS:
        raise ValueError(f"servo={servo!r}: allowed {ROBOT_SERVOS}")
    dt = sim.timestep
    ik = functools.partial(jax_ik_step, **ik_params(sim))
    base, yaw = tuple(sim.robot_base), float(sim.robot_base_yaw)
    kp, kv = jnp.asarray(pk.KP, jnp.float32), jnp.asarray(pk.KV, jnp.float32)
    tau_max = jnp.asarray(pk.TORQUE_MAX, jnp.float32)
    lo, hi = jnp.asarray(pk.Q_MIN, jnp.float32), jnp.asarray(pk.Q_MAX, jnp.float32)
    # implicitfast: (M + dt D) qacc = f, D = the velocity derivative kv + joint damping
    A_inv = jnp.asarray(np.linalg.inv(start_inertia(sim) + dt * np.diag(pk.KV + pk.DAMPING)),
                        jnp.float32)

    def step(arm, target):
        q, qd, qc = arm
        qc_new = ik(qc, target)
        if servo == "ideal":
            q_new = qc_new
            qd_new = (qc_new - qc) / dt
        else:
            ctrl = jnp.clip(qc_new + kv / kp * (qc_new - qc) / dt, lo, hi)
            tau = jnp.clip(kp * (ctrl - q) - kv * qd, -tau_max, tau_max) - pk.DAMPING * qd
            qd_new = qd + dt * (A_inv @ tau)
            q_new = q + dt * qd_new
        return (q_new, qd_new, qc_new), pk.tcp_pose(q_new, base, yaw, jnp)

    return step


def arm_start(sim: SimConfig):
    """(q, qd, q_cmd) [7] each at the start posture (the grip on the TCP's start pose)."""
    q0 = jnp.asarray(cable_xml.arm_home(sim), jnp.float32)
    return (q0, jnp.zeros_like(q0), q0)


def make_one_way_rollout(sim: SimConfig, servo: str = "model", record_every: int = 1):
    """jitted ``targets [T, ..., 4] -> (tcp [T', ..., 4], cable joints [T', ..., m])``: the
    arm (``make_arm_step``) driving the planar ``jax`` cable step from the start, recorded
    after every ``record_every``-th step (T' = T / record_every); leading batch axes of the
    targets broadcast."""
    arm_step = make_arm_step(sim, servo)
    params = planar_params(cable_only(sim))
    cable_step = make_step(params)

    def one(targets):  # [T, 4]
        def body(carry, t):
            arm, th, om = carry
            arm, tcp = arm_step(arm, t)
            th, om = cable_step(th, om, tcp[jnp.asarray([0, 1, 3])])
            return (arm, th, om), (tcp, th)

        z = jnp.zeros((params.m,), jnp.float32)
        T = targets.shape[0] // record_every * record_every
        tg = targets[:T].reshape(T // record_every, record_every, 4)

        def outer(carry, block):
            carry, (tcp, th) = jax.lax.scan(body, carry, block)
            return carry, (tcp[-1], th[-1])

        return jax.lax.scan(outer, (arm_start(sim), z, z), tg)[1]

    def run(targets):
        flat = targets.reshape(targets.shape[0], -1, 4)
        tcp, th = jax.vmap(one, in_axes=1, out_axes=1)(flat)
        lead = targets.shape[1:-1]
        return tcp.reshape(tcp.shape[:1] + lead + (4,)), th.reshape(th.shape[:1] + lead + (-1,))

    return jax.jit(run)
