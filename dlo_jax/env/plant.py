"""Plants for closed-loop trials: the simulator advanced one model interval at a time.

Both plants take, per model interval (``sample_dt``, 20 ms), the TCP state at its end
(from the tracking law) and move the mocap linearly from the old pose to the new one over
the interval's physics steps, so the TCP the model is told about is the one simulated.

* ``JaxPlant`` (``sim.backend=jax``, planar): pure functions of one trial, vmapped and
  scanned from outside; the whole batch of trials runs as one compiled program.
* ``SpatialJaxPlant`` (``sim.backend=jax``, spatial): the same for the spatial step
  (``sim.spatial_jax``: ball joints, cable plugin, gravity, the raised clamp), z moving.
* ``MujocoPlant`` (``sim.backend=mujoco``): C MuJoCo, all trials of a batch in parallel
  threads (``mujoco.rollout``) for one control interval per call; planar or spatial.

With the Panda (``sim.robot=panda``): ``ArmMujocoPlant`` (coupled, C MuJoCo, mink) and
``JaxArmPlant`` (one-way, batched); their ``ArmState`` keeps the law's commanded S_TCP
apart from the arm's measured one (``law_state``), see docs/robot.md.

Observations are the model's representation (``data.representation``): node positions
relative to the TCP (xy, or xyz for the spatial model: ``dim``), node velocities as the
difference of the last two samples over ``sample_dt``, and S_TCP. Every plant without an
arm can start from a given rest state, ``start=(qpos, TCP pose [4])`` (e.g. a settled
equilibrium of ``env.targets``), instead of the straight cable.
"""
from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mink.exceptions import NoSolutionFound, NotWithinConfigurationLimits
from mujoco import rollout

from dlo_jax import panda_kinematics as pk
from dlo_jax.config import RepresentationConfig, SimConfig
from dlo_jax.sim import arm_jax, spatial_jax, tcp_path
from dlo_jax.sim.arm_jax import make_arm_step
from dlo_jax.sim.arm_plant import ArmPlant
from dlo_jax.sim.model import build_model, cable_only, capsule_centers, chain, node_dim
from dlo_jax.sim.planar_jax import make_step, planar_params

GRIP_LOST = 0.005  # [m] the gripped capsule this far from the TCP: the plant diverged


@struct.dataclass
class PlantState:
    theta: object  # [m] joint angles (jax plant) or MuJoCo full state (C plant)
    omega: object
    tcp: object  # [8] S_TCP
    rel: object  # [n, D] node positions relative to the TCP
    vel: object  # [n, D]
    ok: object  # bool: finite and gripped so far


class JaxPlant:
    kind = "jax"  # one pure trial, vmapped and scanned from outside (env.registry)
    dim = 2

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float,
                 start=None):
        """``start``: None (the straight cable, the TCP at the origin) or (qpos [nq], TCP
        pose [4]) of a settled equilibrium (``env.targets``) the trials start from."""
        self.sim, self.sample_dt, self.start = sim, sample_dt, start
        self.params = planar_params(sim)
        self._step = make_step(self.params)
        self.ch = chain(sim)
        self.idx = np.asarray(rep.node_indices())
        self.R = round(sample_dt / sim.timestep)

    def centers(self, theta):
        return capsule_centers(theta, self.ch, jnp)

    def init(self) -> PlantState:
        z = jnp.zeros((self.params.m,), jnp.float32)
        tcp = jnp.zeros((8,), jnp.float32).at[2].set(self.sim.tcp_height)
        theta = z
        if self.start is not None:
            theta = jnp.asarray(self.start[0], jnp.float32)
            tcp = tcp.at[:4].set(jnp.asarray(self.start[1], jnp.float32))
        rel = self.centers(theta)[self.idx, :2] - tcp[:2]
        return PlantState(theta, z, tcp, rel, jnp.zeros_like(rel), jnp.asarray(True))

    def advance(self, ps: PlantState, tcp_new) -> PlantState:
        """One model interval towards the TCP state ``tcp_new [8]``."""

        a, b = ps.tcp[jnp.asarray([0, 1, 3])], tcp_new[jnp.asarray([0, 1, 3])]

        def sub(state, k):
            pose = a + (b - a) * (k + 1) / self.R
            return self._step(*state, pose), None

        (theta, omega), _ = jax.lax.scan(sub, (ps.theta, ps.omega), jnp.arange(self.R))
        c = self.centers(theta)
        rel = c[self.idx, :2] - tcp_new[:2]
        grip = jnp.linalg.norm(c[0, :2] - tcp_new[:2])
        ok = ps.ok & jnp.isfinite(theta).all() & jnp.isfinite(omega).all() & (grip < GRIP_LOST)
        new = PlantState(theta, omega, tcp_new, rel, (rel - ps.rel) / self.sample_dt, ok)
        # a diverged trial keeps its last good state (it has failed; NaNs stay out)
        return jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), new, ps).replace(ok=ok)

    def absolute_nodes(self, ps: PlantState):
        return ps.rel + ps.tcp[None, :2]


class MujocoPlant:
    """C MuJoCo plant for a batch of B trials; numpy in, numpy out."""

    kind = "mujoco"  # steps a batch host-side (env.registry)

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float,
                 start=None):
        """``start``: as ``JaxPlant``'s."""
        self._mj, self._rollout = mujoco, rollout
        self.sim, self.sample_dt = sim, sample_dt
        self.model = build_model(sim)
        self.ch = chain(sim)
        self.idx = np.asarray(rep.node_indices())
        self.R = round(sample_dt / sim.timestep)
        n_threads = sim.n_threads or os.cpu_count() or 1
        self._datas = [mujoco.MjData(self.model) for _ in range(n_threads)]
        d = mujoco.MjData(self.model)
        self._q0, self._tcp0 = self.model.qpos0.copy(), np.array([0.0, 0.0, sim.tcp_height, 0.0])
        if start is not None:  # at rest in the settled shape, the mocap on its pose
            self._q0, self._tcp0 = np.asarray(start[0], np.float64), np.asarray(start[1], np.float64)
            d.qpos[:] = self._q0
            d.mocap_pos[0], d.mocap_quat[0] = self._tcp0[:3], tcp_path.mocap_quat(self._tcp0[3])
            mujoco.mj_forward(self.model, d)
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._state0 = np.empty(mujoco.mj_stateSize(self.model, self._spec))
        mujoco.mj_getState(self.model, d, self._state0, self._spec)
        self._ctrl_spec = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
        self.nq = self.model.nq
        self.dim = node_dim(sim.model)

    def init(self, B: int) -> PlantState:
        tcp = np.zeros(8)
        tcp[:4] = self._tcp0
        rel = capsule_centers(self._q0, self.ch)[self.idx, :self.dim] - tcp[:self.dim]
        return PlantState(np.tile(self._state0, (B, 1)), None, np.tile(tcp, (B, 1)),
                          np.tile(rel, (B, 1, 1)), np.zeros((B,) + rel.shape),
                          np.ones(B, bool))

    def capsules(self, ps: PlantState):
        """Capsule centres [B, N, 3] of the plant's state."""
        return capsule_centers(ps.theta[:, 1:1 + self.nq], self.ch)

    def advance(self, ps: PlantState, tcp_seq, centres: bool = False):
        """``tcp_seq [B, S, 8]``: TCP states at the end of S consecutive model intervals.

        ``centres``: also return the capsule centres at the end of each interval
        [B, S, N, 3] (what a camera sees; a diverged trial repeats its kept state), as
        ``(state, centres)``."""
        B, S = tcp_seq.shape[:2]
        prev = np.concatenate([ps.tcp[:, None], tcp_seq[:, :-1]], 1)[..., [0, 1, 2, 3]]
        new = tcp_seq[..., :4]
        frac = (np.arange(self.R) + 1) / self.R  # [R]
        pose = prev[:, :, None] + (new - prev)[:, :, None] * frac[None, None, :, None]
        pose = pose.reshape(B, S * self.R, 4)
        ctrl = np.concatenate([pose[..., :3], tcp_path.mocap_quat(pose[..., 3])], -1)
        live = np.flatnonzero(ps.ok)
        state, theta_all = ps.theta.copy(), None
        if len(live):
            states, _ = self._rollout.rollout(
                self.model, self._datas, ps.theta[live], ctrl[live], control_spec=self._ctrl_spec,
                nstep=S * self.R, persistent_pool=True)
            theta_all = states[:, self.R - 1::self.R, 1:1 + self.nq]  # [b, S, nq]
            state[live] = states[:, -1]
        rel, vel, ok = ps.rel.copy(), ps.vel.copy(), ps.ok.copy()
        tcp = ps.tcp.copy()
        if theta_all is not None:
            D = self.dim
            c_last = capsule_centers(theta_all[:, -1], self.ch)  # [b, N, 3]
            r_last = c_last[:, self.idx, :D] - tcp_seq[live, -1, None, :D]
            if S > 1:
                c_prev = capsule_centers(theta_all[:, -2], self.ch)
                r_prev = c_prev[:, self.idx, :D] - tcp_seq[live, -2, None, :D]
            else:
                r_prev = ps.rel[live]
            grip = np.linalg.norm(c_last[:, 0, :D] - tcp_seq[live, -1, :D], axis=-1)
            good = np.isfinite(states[:, -1]).all(-1) & (grip < GRIP_LOST)
            g = live[good]
            rel[g] = r_last[good]
            vel[g] = (r_last[good] - r_prev[good]) / self.sample_dt
            tcp[g] = tcp_seq[g, -1]
            ok[live[~good]] = False
            state[live[~good]] = ps.theta[live[~good]]
        new = PlantState(state, None, tcp, rel, vel, ok)
        if not centres:
            return new
        caps = np.repeat(self.capsules(new)[:, None], S, 1)
        if theta_all is not None and good.any():
            caps[g] = capsule_centers(theta_all[good], self.ch)
        return new, caps

    def absolute_nodes(self, ps: PlantState):
        return ps.rel + ps.tcp[:, None, :self.dim]


class SpatialJaxPlant:
    """``sim.model=spatial sim.backend=jax``: one trial of the spatial step
    (``spatial_jax.make_step``, equal to C MuJoCo's), pure JAX; vmap over trials and
    scan over intervals from outside (``closed_loop.make_jax_batch``), so a batch of
    trials is one GPU program. ``theta``: the ball quaternions as MuJoCo's qpos [4 m],
    ``omega`` their angular velocities [m, 3]; nodes and the grip check in xyz."""

    kind = "jax"  # one pure trial, vmapped and scanned from outside (env.registry)
    dim = 3

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float,
                 start=None):
        """``start``: as ``JaxPlant``'s, qpos [4 m] (default: the straight cable)."""
        self.sim, self.sample_dt = sim, sample_dt
        self.params = spatial_jax.spatial_params(sim)
        self._step = spatial_jax.make_step(self.params)
        self.ch = chain(sim)
        self.idx = np.asarray(rep.node_indices())
        self.R = round(sample_dt / sim.timestep)
        m = self.params.m
        self.nq = 4 * m
        q0 = np.zeros((m, 4))
        q0[:, 0] = 1.0  # identity ball joints: the straight start
        q0, pose = (q0.reshape(-1), (0.0, 0.0, sim.tcp_height, 0.0)) if start is None else start
        self.qpos0 = np.asarray(q0, np.float32)
        self.pose0 = np.asarray(pose, np.float32)

    def centers(self, theta):
        return capsule_centers(theta, self.ch, jnp)

    def init(self) -> PlantState:
        q = jnp.asarray(self.qpos0)
        tcp = jnp.zeros((8,), jnp.float32).at[:4].set(jnp.asarray(self.pose0))
        rel = self.centers(q)[self.idx] - tcp[:3]
        return PlantState(q, jnp.zeros((self.params.m, 3), jnp.float32), tcp, rel,
                          jnp.zeros_like(rel), jnp.asarray(True))

    def advance(self, ps: PlantState, tcp_new) -> PlantState:
        """One model interval towards the TCP state ``tcp_new [8]`` (x, y, z, psi linear)."""
        a, b = ps.tcp[:4], tcp_new[:4]
        m = self.params.m

        def sub(state, k):
            pose = a + (b - a) * (k + 1) / self.R
            return self._step(*state, pose), None

        (q, w), _ = jax.lax.scan(sub, (ps.theta.reshape(m, 4), ps.omega), jnp.arange(self.R))
        theta = q.reshape(-1)
        c = self.centers(theta)
        rel = c[self.idx] - tcp_new[:3]
        grip = jnp.linalg.norm(c[0] - tcp_new[:3])
        ok = ps.ok & jnp.isfinite(theta).all() & jnp.isfinite(w).all() & (grip < GRIP_LOST)
        new = PlantState(theta, w, tcp_new, rel, (rel - ps.rel) / self.sample_dt, ok)
        return jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), new, ps).replace(ok=ok)

    def absolute_nodes(self, ps: PlantState):
        return ps.rel + ps.tcp[None, :3]


# ------------------------------------------------------------------ the arm (sim.robot=panda)


@struct.dataclass
class ArmState:
    """A plant state with the Panda holding the cable. ``tcp`` is the arm's *measured*
    S_TCP (grip frame pose, velocity over the last model interval), what the controller
    sees; ``cmd`` [.., 8] is the tracking law's own state, the commanded path the mocap
    target moves along (the law continues from it, never from the measured TCP, so the
    arm's lag does not feed back into its targets)."""
    # C plant: [B, F] MuJoCo full physics state, then the IK's commanded q [7];
    # jax plant: [m + 7] the cable's joint angles, then the arm's (the scene's qpos)
    theta: object
    omega: object  # jax plant: [m + 7] their velocities (C plant: None)
    tcp: object  # [8] measured S_TCP
    rel: object  # [n, 2] node positions relative to the measured TCP
    vel: object  # [n, 2]
    ok: object
    cmd: object  # [8] the law's S_TCP: the mocap target's path
    q_cmd: object = None  # jax plant: [7] the IK's commanded joints (C plant: in theta)


def law_state(ps):
    """The S_TCP the tracking law continues from: the commanded one with an arm."""
    return ps.cmd if isinstance(ps, ArmState) else ps.tcp


class ArmMujocoPlant:
    """C MuJoCo plant with the Panda (``sim.robot=panda``): B trials one after the other
    (mink's IK is Python), each physics step as ``sim.arm_plant.ArmPlant.step``: the
    mocap target moves linearly along the law's path inside each model interval, mink ->
    servos -> ``mj_step``. Same interface as ``MujocoPlant`` (numpy in, numpy out)."""

    kind = "mujoco"  # steps a batch host-side (env.registry)

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float):
        self._mj = mujoco
        self.sim, self.sample_dt = sim, sample_dt
        self.arm = ArmPlant(sim)
        self.model = self.arm.model
        self.ch = chain(sim)
        self.idx = np.asarray(rep.node_indices())
        self.R = round(sample_dt / sim.timestep)
        self.nq = self.model.nq
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._nstate = mujoco.mj_stateSize(self.model, self._spec)
        self.arm.reset()
        self._state0 = np.concatenate([self._get(), self.arm.ik.q])

    def _get(self):
        s = np.empty(self._nstate)
        self._mj.mj_getState(self.model, self.arm.data, s, self._spec)
        return s

    def _set(self, state):
        self._mj.mj_setState(self.model, self.arm.data, state[:self._nstate], self._spec)
        self.arm.ik.reset(state[self._nstate:])
        self._mj.mj_forward(self.model, self.arm.data)

    def init(self, B: int) -> ArmState:
        self._set(self._state0)
        tcp = np.zeros(8)
        tcp[:4] = self.arm.tcp_pose()
        rel = capsule_centers(self.arm.qpos[:self.ch.nq], self.ch)[self.idx, :2] - tcp[:2]
        cmd = np.zeros(8)
        cmd[2] = self.sim.tcp_height
        return ArmState(np.tile(self._state0, (B, 1)), None, np.tile(tcp, (B, 1)),
                        np.tile(rel, (B, 1, 1)), np.zeros((B,) + rel.shape), np.ones(B, bool),
                        np.tile(cmd, (B, 1)), None)

    def capsules(self, ps: ArmState):
        """Capsule centres [B, N, 3] of the plant's state."""
        return capsule_centers(ps.theta[:, 1:1 + self.ch.nq], self.ch)

    def run_targets(self, state, targets):
        """One trial from ``state`` through the physics-step TCP targets [T, 4] ->
        (state after, measured TCP poses [T, 4], qpos [T, nq]), finite or not."""
        self._set(state)
        T = len(targets)
        tcp, qpos = np.empty((T, 4)), np.empty((T, self.nq))
        for k in range(T):
            self.arm.step(targets[k])
            tcp[k], qpos[k] = self.arm.tcp_pose(), self.arm.data.qpos
        return np.concatenate([self._get(), self.arm.ik.q]), tcp, qpos

    def advance(self, ps: ArmState, tcp_seq, centres: bool = False):
        """``tcp_seq [B, S, 8]``: the law's S_TCP at the end of S consecutive model intervals
        (the commanded path). ``centres``: also the capsule centres at each interval's end
        [B, S, N, 3], as ``MujocoPlant.advance``."""
        B, S = tcp_seq.shape[:2]
        prev = np.concatenate([ps.cmd[:, None], tcp_seq[:, :-1]], 1)[..., :4]
        frac = (np.arange(self.R) + 1) / self.R
        pose = prev[:, :, None] + (tcp_seq[..., None, :4] - prev[:, :, None]) * frac[:, None]
        pose = pose.reshape(B, S * self.R, 4)
        theta, tcp, rel, vel = ps.theta.copy(), ps.tcp.copy(), ps.rel.copy(), ps.vel.copy()
        ok, cmd = ps.ok.copy(), ps.cmd.copy()
        caps = np.repeat(self.capsules(ps)[:, None], S, 1)
        for b in np.flatnonzero(ps.ok):
            try:
                state, m_tcp, qpos = self.run_targets(ps.theta[b], pose[b])
            except (NoSolutionFound, NotWithinConfigurationLimits):  # the IK failed: diverged
                ok[b] = False
                continue
            ends = slice(self.R - 1, None, self.R)
            c = capsule_centers(qpos[ends, :self.ch.nq], self.ch)  # [S, N, 3]
            prev_tcp = np.concatenate([ps.tcp[b, None, :4], m_tcp[ends][:-1]], 0)
            good = (np.isfinite(state).all()
                    and np.linalg.norm(c[-1, 0, :2] - m_tcp[-1, :2]) < GRIP_LOST)
            if not good:
                ok[b] = False
                continue
            r = c[:, self.idx, :2] - m_tcp[ends][:, None, :2]  # [S, n, 2]
            r_prev = np.concatenate([ps.rel[b, None], r[:-1]], 0)
            theta[b], rel[b], vel[b] = state, r[-1], (r[-1] - r_prev[-1]) / self.sample_dt
            tcp[b] = np.concatenate([m_tcp[-1], (m_tcp[-1] - prev_tcp[-1]) / self.sample_dt])
            cmd[b] = tcp_seq[b, -1]
            caps[b] = c
        new = ArmState(theta, None, tcp, rel, vel, ok, cmd, None)
        return (new, caps) if centres else new

    def absolute_nodes(self, ps: ArmState):
        return ps.rel + ps.tcp[:, None, :2]


class JaxArmPlant:
    """The batched GPU plant with the Panda, one-way coupled (``sim.arm_jax``): per physics
    step the JAX IK and servo model move the arm towards the mocap target, and the grip
    frame's pose drives the planar ``jax`` cable step as its mocap TCP (the cable's load
    never reaches the arm; its error against the coupled C MuJoCo plant: docs/robot.md).
    Same interface as ``JaxPlant``: pure functions of one trial."""

    kind = "jax"  # one pure trial, vmapped and scanned from outside (env.registry)

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float):
        self.sim, self.sample_dt = sim, sample_dt
        self.params = planar_params(cable_only(sim))
        self._cable = make_step(self.params)
        self._arm = make_arm_step(sim, sim.robot_servo)
        self.ch = chain(sim)
        self.idx = np.asarray(rep.node_indices())
        self.R = round(sample_dt / sim.timestep)
        self._tcp0 = np.asarray(pk.tcp_pose(arm_jax.arm_start(sim)[0], tuple(sim.robot_base),
                                            float(sim.robot_base_yaw)))

    def centers(self, theta):
        return capsule_centers(theta[:self.params.m], self.ch, jnp)

    def init(self) -> ArmState:
        q, qd, qc = arm_jax.arm_start(self.sim)
        z = jnp.zeros((self.params.m,), jnp.float32)
        tcp = jnp.zeros((8,), jnp.float32).at[:4].set(jnp.asarray(self._tcp0, jnp.float32))
        cmd = jnp.zeros((8,), jnp.float32).at[2].set(self.sim.tcp_height)
        rel = self.centers(z)[self.idx, :2] - tcp[:2]
        return ArmState(jnp.concatenate([z, q]), jnp.concatenate([z, qd]), tcp, rel,
                        jnp.zeros_like(rel), jnp.asarray(True), cmd, qc)

    def advance(self, ps: ArmState, tcp_new) -> ArmState:
        """One model interval: the mocap target moves linearly from the law's last S_TCP to
        ``tcp_new [8]`` (the commanded path)."""
        m = self.params.m
        a, b = ps.cmd[:4], tcp_new[:4]

        def sub(state, k):
            th, om, arm = state
            arm, tcp = self._arm(arm, a + (b - a) * (k + 1) / self.R)
            th, om = self._cable(th, om, tcp[jnp.asarray([0, 1, 3])])
            return (th, om, arm), tcp

        arm0 = (ps.theta[m:], ps.omega[m:], ps.q_cmd)
        (th, om, (q, qd, qc)), tcps = jax.lax.scan(
            sub, (ps.theta[:m], ps.omega[:m], arm0), jnp.arange(self.R))
        pose = tcps[-1]
        tcp = jnp.concatenate([pose, (pose - ps.tcp[:4]) / self.sample_dt])
        c = self.centers(th)
        rel = c[self.idx, :2] - pose[:2]
        grip = jnp.linalg.norm(c[0, :2] - pose[:2])
        ok = (ps.ok & jnp.isfinite(th).all() & jnp.isfinite(om).all() & jnp.isfinite(q).all()
              & (grip < GRIP_LOST))
        new = ArmState(jnp.concatenate([th, q]), jnp.concatenate([om, qd]), tcp, rel,
                       (rel - ps.rel) / self.sample_dt, ok, tcp_new, qc)
        return jax.tree_util.tree_map(lambda n, o: jnp.where(ok, n, o), new, ps).replace(ok=ok)

    def absolute_nodes(self, ps: ArmState):
        return ps.rel + ps.tcp[None, :2]
