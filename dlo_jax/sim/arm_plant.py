"""The Panda holding the cable as the plant, C MuJoCo (``sim.robot=panda``).

Each physics step: the TCP target (x, y, z, psi) goes to the mocap body ``tcp`` (drawn,
never constrained), mink's differential IK (``dlo_jax.sim.ik.MinkIK``) advances the
commanded joint positions one step towards it, the position servos get them as ``ctrl``
and ``mj_step`` moves arm and cable together (the weld between the grip frame and the
gripped capsule is a constraint of the coupled system). The measured TCP is the grip
frame's pose, which lags the target by the IK's speed limits and the servos.

``ArmSimulator`` is the dataset backend behind the usual ``simulate(waypoints)``: the
protocol's TCP path is the sequence of mocap targets. It returns the scene's qpos, the
cable's joints then the arm's 7 (``dlo_jax.data.generate.record`` splits them: capsule
centres from the first, the measured TCP pose from the second).
"""
from __future__ import annotations

import math
from typing import Callable

import mujoco
import numpy as np

from dlo_jax import panda_kinematics as pk
from dlo_jax.config import DatasetConfig, SimConfig, n_samples
from dlo_jax.sim import cable_xml, tcp_path
from dlo_jax.sim.ik import MinkIK
from dlo_jax.sim.model import arm_qpos_slice, build_model, chain


def measured_tcp(arm_q, sim: SimConfig) -> np.ndarray:
    """The grip frame's pose (x, y, z, psi) [..., 4] at arm joint positions [..., 7]."""
    return pk.tcp_pose(np.asarray(arm_q, np.float64), tuple(sim.robot_base),
                       float(sim.robot_base_yaw))


class ArmPlant:
    """One scene: arm + cable, stepped with IK at every physics step."""

    def __init__(self, sim: SimConfig):
        if sim.robot != "panda":
            raise ValueError(f"ArmPlant needs sim.robot=panda, not {sim.robot!r}")
        self.sim = sim
        self.model = build_model(sim)
        self.data = mujoco.MjData(self.model)
        self.arm = arm_qpos_slice(self.model)
        self.nq_cable = chain(sim).nq
        self.home = np.asarray(cable_xml.arm_home(sim))
        self.ik = MinkIK(sim, self.home)
        self._mocap = self.model.body(cable_xml.TCP_BODY).mocapid[0]
        self.reset()

    def reset(self) -> None:
        """The straight cable at rest, the arm holding it at the TCP's start pose."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, 0)
        self.ik.reset(self.home)
        mujoco.mj_forward(self.model, self.data)

    def step(self, target) -> None:
        """One physics step towards the TCP target (x, y, z, psi)."""
        x, y, z, psi = (float(v) for v in target)
        self.data.mocap_pos[self._mocap] = (x, y, z)
        self.data.mocap_quat[self._mocap] = (math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2))
        q_prev = self.ik.q
        q_cmd = self.ik.step((x, y, z, psi))
        # velocity feedforward: the servo's tau = kp (ctrl - q) - kv qdot becomes
        # kp (q_cmd - q) + kv (qdot_cmd - qdot), the joint impedance law with a velocity
        # reference; without it the servos trail a joint moving at qdot by kv/kp qdot
        # (0.1 s: 40 mm at the tracking law's 0.4 m/s)
        qd_cmd = (q_cmd - q_prev) / self.sim.timestep
        self.data.ctrl[:] = np.clip(q_cmd + pk.KV / pk.KP * qd_cmd, pk.Q_MIN, pk.Q_MAX)
        mujoco.mj_step(self.model, self.data)

    @property
    def qpos(self) -> np.ndarray:
        return self.data.qpos.copy()

    def tcp_pose(self) -> np.ndarray:
        """The measured TCP (x, y, z, psi) [4]."""
        return measured_tcp(self.data.qpos[self.arm], self.sim)


class ArmSimulator:
    """Dataset backend for ``sim.robot=panda`` on C MuJoCo: the trajectories one after the
    other (mink's IK is Python: threads would share one core)."""

    backend = "mujoco"

    def __init__(self, sim: SimConfig, ds: DatasetConfig):
        self.sim, self.ds = sim, ds
        self.plant = ArmPlant(sim)
        self.nq = self.plant.model.nq

    def simulate(self, waypoints, progress: Callable[[float], None] | None = None):
        B, R = len(waypoints), self.ds.record_every
        S = n_samples(self.ds, self.sim)
        targets = tcp_path.step_targets(self.ds, self.sim, waypoints, (S - 1) * R)  # [B, (S-1) R, 4]
        out = np.empty((B, S, self.nq))
        for b in range(B):
            self.plant.reset()
            out[b, 0] = self.plant.qpos
            for k in range((S - 1) * R):
                self.plant.step(targets[b, k])
                if (k + 1) % R == 0:
                    out[b, (k + 1) // R] = self.plant.qpos
            if progress is not None:
                progress((b + 1) / B)
        return out
