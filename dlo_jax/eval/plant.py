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

Observations are the model's representation (``data.representation``): node positions
relative to the TCP (xy, or xyz for the spatial model: ``dim``), node velocities as the
difference of the last two samples over ``sample_dt``, and S_TCP. The spatial plants can
start from a given rest state (``qpos0``: e.g. a settled equilibrium) instead of the
straight cable.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dlo_jax.config import RepresentationConfig, SimConfig
from dlo_jax.data.representation import node_dim
from dlo_jax.sim import spatial_jax, tcp_path
from dlo_jax.sim.model import build_model, capsule_centers, chain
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
    dim = 2

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float,
                 start=None):
        """``start``: None (the straight cable, the TCP at the origin) or (qpos [nq], TCP
        pose [4]) of a settled equilibrium (``eval.targets``) the trials start from."""
        self.sim, self.sample_dt, self.start = sim, sample_dt, start
        self.params = planar_params(sim)
        self._step = make_step(self.params)
        self.ch = chain(sim)
        self.idx = np.asarray(rep.node_indices())
        self.R = round(sample_dt / sim.timestep)

    def centers(self, theta):
        import jax.numpy as jnp

        return capsule_centers(theta, self.ch, jnp)

    def init(self) -> PlantState:
        import jax.numpy as jnp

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
        import jax
        import jax.numpy as jnp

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

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float,
                 start=None):
        """``start``: as ``JaxPlant``'s."""
        import os

        import mujoco
        from mujoco import rollout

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

    def init(self, B: int, qpos0=None) -> PlantState:
        """``qpos0 [nq]``: start at rest there (the TCP at the start pose) instead of the
        constructor's ``start``."""
        state0, q0 = self._state0.copy(), self._q0
        if qpos0 is not None:
            state0[1:1 + self.nq] = qpos0  # FULLPHYSICS: time, qpos, qvel (zero), ...
            q0 = np.asarray(qpos0)
        tcp = np.zeros(8)
        tcp[:4] = self._tcp0
        rel = capsule_centers(q0, self.ch)[self.idx, :self.dim] - tcp[:self.dim]
        return PlantState(np.tile(state0, (B, 1)), None, np.tile(tcp, (B, 1)),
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

    dim = 3

    def __init__(self, sim: SimConfig, rep: RepresentationConfig, sample_dt: float,
                 qpos0=None):
        """``qpos0 [4 m]``: the rest state trials start from (default: straight)."""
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
        self.qpos0 = np.asarray(q0.reshape(-1) if qpos0 is None else qpos0, np.float32)

    def centers(self, theta):
        return capsule_centers(theta, self.ch, jnp)

    def init(self) -> PlantState:
        q = jnp.asarray(self.qpos0)
        tcp = jnp.zeros((8,), jnp.float32).at[2].set(self.sim.tcp_height)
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
