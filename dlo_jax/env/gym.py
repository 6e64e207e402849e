"""Our tasks as Gymnasium environments (``pip install "dlo_jax[gym]"``), so RL and other
control libraries can be scored on them.

    from dlo_jax.env.gym import DLOEnv, DLOVectorEnv
    env = DLOEnv("u_shape")                    # gymnasium.Env, one trial
    venv = DLOVectorEnv("random_goals", 64)    # gymnasium.vector.VectorEnv, one batched step

Both run the planar ``jax`` plant (``env.registry.make_plant``), jitted; the vector env
steps all its trials in one vmapped call. One ``step`` is one control interval
(``controller.dt``: 0.2 s with the default ``ControllerConfig()``, the paper's; pass
``controller=controller_preset("hold")`` for 0.1 s): the TCP follows the commanded pose
through the tracking law, ``dt / sample_dt`` model intervals.

* action [3]: the TCP's target pose (x, y, psi) inside the controller's box
  (``controller.x_bounds``, ``y_bounds``, ``psi_bounds``); a pose beyond the cable's
  reach is pulled onto the reach disk (``Scene.clipper``), as MPPI's commands are;
* observation [6 n + 8] float32: node positions relative to the TCP [n, 2], their
  velocities [n, 2], S_TCP [8] and the target's absolute node positions [n, 2]
  (flattened in that order): the learned model's state plus the goal;
* reward: minus the largest node error [m] after the step (0 at the target);
* terminated: the plant diverged (non-finite, or the grip lost); truncated: after
  ``eval.max_time``; info: ``max_err`` [m], ``success`` (every node within
  ``eval.success_tol``);
* reset: the straight cable at rest (or the task's start state) and one of the task's
  targets, drawn with the env's ``np_random`` (the U: always the same).

The vector env resets a finished trial in the same step (``AutoresetMode.SAME_STEP``):
the observation returned is its new start; as Gymnasium's own vector envs do, its last
observation and info are in ``infos["final_obs"]`` and ``infos["final_info"]`` (masks
``_final_obs``, ``_final_info``), its new target in ``infos["target_index"]``.
"""
from __future__ import annotations

import dataclasses

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from dlo_jax.config import ConfigError, ControllerConfig, DatasetConfig, EvalConfig, SimConfig
from dlo_jax.env.registry import make
from dlo_jax.sim import tracking


class _Batch:
    """The jitted, vmapped plant steps of ``n`` trials of one task."""

    def __init__(self, task: str, n_targets: int, sim: SimConfig | None,
                 dataset: DatasetConfig | None, eval: EvalConfig | None,  # noqa: A002
                 controller: ControllerConfig | None):
        sim = dataclasses.replace(sim or SimConfig(), backend="jax")
        if sim.model != "planar" or sim.robot != "none":
            raise ConfigError(f"sim.model={sim.model}, sim.robot={sim.robot}: the Gymnasium "
                              "adapter runs the planar cable with the ideal TCP")
        self.ctrl = ControllerConfig() if controller is None else controller
        self.env = make(task, n_targets, sim=sim, dataset=dataset, eval=eval,
                        controller=self.ctrl)
        plant, scene, t = self.env.plant, self.env.scene, self.env.task
        self.n_sub = round(self.ctrl.dt / scene.sample_dt)
        self.max_steps = int(round(t.max_time / self.ctrl.dt))
        self.targets = np.asarray(t.targets, np.float32)  # [T, n, 2]
        lo, hi = scene.action_box(self.ctrl)
        self.action_space = spaces.Box(np.float32([lo[0], lo[1], lo[3]]),
                                       np.float32([hi[0], hi[1], hi[3]]), dtype=np.float32)
        n = scene.n_nodes
        self.observation_space = spaces.Box(-np.inf, np.inf, (6 * n + 8,), np.float32)
        clip, track = scene.clipper(self.ctrl), tracking.law(self.ctrl, scene.sample_dt, jnp)
        z, tol = scene.tcp_height, t.success_tol

        def observe(ps, target):
            return jnp.concatenate([ps.rel.ravel(), ps.vel.ravel(), ps.tcp, target.ravel()])

        def step(ps, a, target):  # one control interval towards the pose a = (x, y, psi)
            u = clip(jnp.stack([a[0], a[1], jnp.asarray(z, jnp.float32), a[2]]))

            def interval(ps, _):
                return plant.advance(ps, track(ps.tcp, u)), None

            ps = jax.lax.scan(interval, ps, None, length=self.n_sub)[0]
            err = jnp.max(jnp.linalg.norm(plant.absolute_nodes(ps) - target, axis=-1))
            return ps, observe(ps, target), -err, ~ps.ok, err, err <= tol

        # the trials' start state, built once and broadcast to a batch of n
        start = plant.init()
        self.init = lambda n: jax.tree_util.tree_map(
            lambda x: jnp.broadcast_to(x, (n,) + x.shape), start)
        self.observe = jax.jit(jax.vmap(observe))
        self.step = jax.jit(jax.vmap(step))


class DLOEnv(gym.Env):
    """One trial of a task (one of ``config.TASKS``), see the module docstring.
    ``n_targets``: random goals drawn at construction (reset picks one). ``sim``,
    ``dataset``, ``eval``, ``controller``: config objects (defaults: the dataclasses')."""

    metadata = {"render_modes": []}

    def __init__(self, task: str = "u_shape", n_targets: int = 16, *, sim=None, dataset=None,
                 eval=None, controller=None):  # noqa: A002
        self._b = _Batch(task, n_targets, sim, dataset, eval, controller)
        self.action_space, self.observation_space = self._b.action_space, self._b.observation_space
        self._ps = self._target = None
        self._t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        i = int(self.np_random.integers(len(self._b.targets)))
        self._target = jnp.asarray(self._b.targets[i:i + 1])
        self._ps, self._t = self._b.init(1), 0
        obs = np.array(self._b.observe(self._ps, self._target)[0])
        return obs, {"target_index": i}

    def step(self, action):
        a = jnp.asarray(np.asarray(action, np.float32)[None])
        self._ps, obs, r, dead, err, ok = self._b.step(self._ps, a, self._target)
        self._t += 1
        info = {"max_err": float(err[0]), "success": bool(ok[0])}
        return (np.array(obs[0]), float(r[0]), bool(dead[0]), self._t >= self._b.max_steps,
                info)


class DLOVectorEnv(VectorEnv):
    """``num_envs`` trials stepped in one vmapped call; each draws its targets like
    ``DLOEnv`` (from its own ``n_targets``, default ``num_envs``)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, task: str = "u_shape", num_envs: int = 8, n_targets: int | None = None,
                 *, sim=None, dataset=None, eval=None, controller=None):  # noqa: A002
        self._b = _Batch(task, n_targets or num_envs, sim, dataset, eval, controller)
        self.num_envs = num_envs
        self.single_action_space = self._b.action_space
        self.single_observation_space = self._b.observation_space
        self.action_space = spaces.Box(np.tile(self._b.action_space.low, (num_envs, 1)),
                                       np.tile(self._b.action_space.high, (num_envs, 1)),
                                       dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf,
                                            (num_envs,) + self._b.observation_space.shape,
                                            np.float32)
        self._ps = self._target = None
        self._t = np.zeros(num_envs, int)

    def _draw(self, n: int) -> np.ndarray:
        return self.np_random.integers(len(self._b.targets), size=n)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        idx = self._draw(self.num_envs)
        self._target = jnp.asarray(self._b.targets[idx])
        self._ps = self._b.init(self.num_envs)
        self._t[:] = 0
        return np.array(self._b.observe(self._ps, self._target)), {"target_index": idx}

    def step(self, actions):
        a = jnp.asarray(np.asarray(actions, np.float32).reshape(self.num_envs, 3))
        self._ps, obs, r, dead, err, ok = self._b.step(self._ps, a, self._target)
        self._t += 1
        term, trunc = np.asarray(dead), self._t >= self._b.max_steps
        obs = np.array(obs)
        err, ok = np.asarray(err), np.asarray(ok)
        infos: dict = {}
        for i in range(self.num_envs):  # Gymnasium's layout: each key with its _key mask
            infos = self._add_info(infos, {"max_err": float(err[i]), "success": bool(ok[i])}, i)
        done = term | trunc
        if done.any():  # SAME_STEP: the finished trials start again now
            idx = self._draw(self.num_envs)
            for i in np.flatnonzero(done):
                infos = self._add_info(infos, {"final_obs": obs[i].copy(), "final_info": {
                    "max_err": float(err[i]), "success": bool(ok[i])},
                    "target_index": int(idx[i])}, i)
            target = jnp.where(jnp.asarray(done)[:, None, None],
                               jnp.asarray(self._b.targets[idx]), self._target)
            fresh = self._b.init(self.num_envs)
            mask = jnp.asarray(done)
            self._ps = jax.tree_util.tree_map(
                lambda f, o: jnp.where(mask.reshape((-1,) + (1,) * (o.ndim - 1)), f, o),
                fresh, self._ps)
            self._target = target
            self._t[done] = 0
            obs = np.array(self._b.observe(self._ps, self._target))
        return obs, np.array(r, np.float64), term, trunc, infos
