"""Simulators behind one interface: C MuJoCo (threaded rollout), MJX (jit+vmap+scan) and
``jax``, the chain's MuJoCo step written for its structure (``planar_jax``,
``spatial_jax``).

``simulator.simulate(waypoints [B, W+1, 4]) -> qpos [B, S, nq]`` returns the joint
positions (with ``sim.robot=panda``: the cable's, then the arm's 7) at the S recorded
times (every ``record_every`` steps, t = 0 included) of B trajectories driven by the
minimum-jerk TCP path through the waypoints. Everything
else recorded (capsule centres, TCP pose and velocity) is derived from these and the
path by the same code for both backends (``dlo_jax.data.generate``).
"""
from __future__ import annotations

import logging
import os
from concurrent.futures import ThreadPoolExecutor
from typing import Callable, Protocol

import jax
import numpy as np

from dlo_jax.config import DatasetConfig, SimConfig, n_samples
from dlo_jax.sim import tcp_path
from dlo_jax.sim.arm_plant import ArmSimulator
from dlo_jax.sim.batching import run_batched
from dlo_jax.sim.elasticity import cable_qfrc, stiffness
from dlo_jax.sim.model import build_model
from dlo_jax.sim.planar_jax import JaxPlanarSimulator
from dlo_jax.sim.spatial_jax import JaxSpatialSimulator

log = logging.getLogger(__name__)


class Simulator(Protocol):
    backend: str
    nq: int

    def simulate(self, waypoints: np.ndarray, progress: Callable[[int], None] | None = None
                 ) -> np.ndarray: ...


def resolve_backend(sim: SimConfig) -> str:
    """``auto``: the ``jax`` step (planar or spatial) on a GPU, else C MuJoCo.

    Never MJX: it lacks the weld's velocity term that C MuJoCo and the ``jax`` steps have,
    and drops the cable plugin (see benchmarks/RESULTS.md), so it runs only when asked for
    by name."""
    if sim.backend != "auto":
        return sim.backend
    if sim.robot != "none":  # the arm runs on C MuJoCo only (SimConfig checks the name)
        return "mujoco"
    return "jax" if jax.default_backend() == "gpu" else "mujoco"


def make_simulator(sim: SimConfig, ds: DatasetConfig) -> Simulator:
    backend = resolve_backend(sim)
    if sim.robot != "none":  # SimConfig allows only C MuJoCo with an arm
        return ArmSimulator(sim, ds)
    if backend == "jax":
        cls = JaxPlanarSimulator if sim.model == "planar" else JaxSpatialSimulator
        return cls(sim, ds)
    return MujocoSimulator(sim, ds) if backend == "mujoco" else MjxSimulator(sim, ds)


class MujocoSimulator:
    """C MuJoCo: all trajectories of a call step in parallel threads (mujoco.rollout)."""

    backend = "mujoco"

    def __init__(self, sim: SimConfig, ds: DatasetConfig):
        import mujoco
        from mujoco import rollout

        self._mj, self._rollout = mujoco, rollout
        self.sim, self.ds = sim, ds
        self.model = build_model(sim)
        self.nq = self.model.nq
        n_threads = sim.n_threads or os.cpu_count() or 1
        self._datas = [mujoco.MjData(self.model) for _ in range(n_threads)]
        d = mujoco.MjData(self.model)
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self._state0 = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, d, self._state0, spec)
        # FULLPHYSICS = time, qpos, qvel, ...: qpos follows the time
        assert np.array_equal(self._state0[1:1 + self.nq], self.model.qpos0)
        self._ctrl_spec = mujoco.mjtState.mjSTATE_MOCAP_POS | mujoco.mjtState.mjSTATE_MOCAP_QUAT
        # randomized plugin models: a data per trajectory (``_step_each``), stepped in a pool
        self._own, self._own_of = [], []
        self._pool = ThreadPoolExecutor(n_threads)

    # takes one cable per trajectory (``sims``): domain randomization
    randomizable = True

    def _models(self, sims):
        """One compiled model per trajectory's config (same structure as ``self.sim``)."""
        models = list(self._pool.map(build_model, sims))  # MuJoCo compiles outside the GIL
        for m in models:
            if (m.nq, m.nv, m.nbody) != (self.model.nq, self.model.nv, self.model.nbody):
                raise ValueError("sims: every trajectory's cable must have sim's structure")
        return models

    def _step_all(self, model, state, ctrl, nstep):
        """One rollout call over the batch, in the threads' shared data."""
        return self._rollout.rollout(model, self._datas, state, ctrl, control_spec=self._ctrl_spec,
                                     nstep=nstep, persistent_pool=True)[0]

    def _step_each(self, models, state, ctrl, nstep):
        """A rollout per trajectory in its own data: a plugin (the spatial cable's
        elasticity) reads its model's stiffness into the data it is made with, so data
        shared between models would simulate the first model's cable."""
        if len(self._own) != len(models) or any(a is not b for a, b in zip(self._own_of, models)):
            self._own, self._own_of = [self._mj.MjData(m) for m in models], list(models)

        def one(b):
            return self._rollout.rollout(models[b], self._own[b], state[b:b + 1], ctrl[b:b + 1],
                                         control_spec=self._ctrl_spec, nstep=nstep)[0][0]

        return np.stack(list(self._pool.map(one, range(len(models)))))

    def simulate(self, waypoints, progress=None, sims=None):
        """``sims``: a ``SimConfig`` per trajectory [B] (a randomized cable each; its timestep,
        solver and capsule count are ``self.sim``'s), one compiled model each."""
        prepare, path = tcp_path.make_path(self.ds, self.sim)
        wp = np.asarray(prepare(waypoints), dtype=np.float64)
        B, R = len(wp), self.ds.record_every
        S = n_samples(self.ds, self.sim)
        dt = self.sim.timestep
        model = self.model if sims is None else self._models(sims)
        step = self._step_each if sims is not None and self.model.nplugin else self._step_all
        state = np.tile(self._state0, (B, 1))
        out = np.empty((B, S, self.nq))
        out[:, 0] = self.model.qpos0
        for s in range(S - 1):
            t = (s * R + np.arange(1, R + 1)) * dt  # pose each step moves towards
            pose, _ = path(t, wp)  # [B, R, 4]
            ctrl = np.concatenate([pose[..., :3], tcp_path.mocap_quat(pose[..., 3])], -1)
            states = step(model, state, ctrl, R)
            state = states[:, -1]
            out[:, s + 1] = state[:, 1:1 + self.nq]
            if progress is not None:
                progress((s + 1) / (S - 1))
        return out


class MjxSimulator:
    """MJX: one compiled call runs a whole batch: vmap over trajectories, scan over time.

    Batches are padded to ``sim.mjx_batch`` (or the smallest call seen, if smaller) so the
    function compiles once per shape. For ``spatial`` the cable plugin's torque is computed
    in JAX each step and applied as ``qfrc_applied`` (MJX ignores plugins).
    """

    backend = "mjx"

    def __init__(self, sim: SimConfig, ds: DatasetConfig):
        import jax
        import jax.numpy as jnp
        from mujoco import mjx

        self.sim, self.ds = sim, ds
        if jax.default_backend() == "gpu":
            log.warning("sim.backend=mjx lacks the weld's velocity term of C MuJoCo and "
                        "disagreed with it on an H100 (benchmarks/RESULTS.md): check its "
                        "data, or use sim.backend=jax or mujoco")
        model = build_model(sim)
        self.nq = model.nq
        mx = mjx.put_model(model)
        R, S = ds.record_every, n_samples(ds, sim)
        dt = sim.timestep
        self._prepare, path = tcp_path.make_path(ds, sim)
        k_over_l = stiffness(sim) if sim.model == "spatial" else None
        d0 = mjx.make_data(mx)

        def one(wp):  # wp [W+1, 4] -> qpos [S, nq]
            def substep(d, k):
                pose, _ = path((k + 1) * dt, wp, jnp)
                d = d.replace(mocap_pos=pose[None, :3],
                              mocap_quat=tcp_path.mocap_quat(pose[3], jnp)[None])
                if k_over_l is not None:
                    d = d.replace(qfrc_applied=cable_qfrc(d.qpos, k_over_l))
                return mjx.step(mx, d), None

            def sample(d, s):
                d, _ = jax.lax.scan(substep, d, s * R + jnp.arange(R))
                return d, d.qpos

            _, qs = jax.lax.scan(sample, d0, jnp.arange(S - 1))
            return jnp.concatenate([d0.qpos[None], qs], axis=0)

        self._fn = jax.jit(jax.vmap(one))

    def simulate(self, waypoints, progress=None):
        return run_batched(self._fn, self._prepare(waypoints), self.sim.mjx_batch, progress)
