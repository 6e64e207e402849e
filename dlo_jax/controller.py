"""``ShapeController``: the cable shape controller for your own loop (ROS node, real-time
loop at camera rate), no Hydra.

    ctrl = dlo_jax.ShapeController("bilstm_tracking", "paper_exp")   # compiles once here
    ctrl.reset(target_nodes)                        # [N, 2] m, absolute, the robot's frame
    while running:                                  # every ctrl.dt seconds
        tcp_target = ctrl.step(nodes, tcp_pose, t)  # [N, 2] m, [4] (x, y, z, psi), s -> [4]

Frame and units: the simulator's (the paper's data in our axes): x, y in metres in the
plane of the cable at the TCP height, psi in radians about z; the clamp's vertex at
(``sim.clamp_vertex_x``, 0). ``nodes`` are the N tracked points of the cable (the model's
``n_nodes``, 10 for the shipped models: capsules 2, 7, ..., 47 from the gripped end),
absolute, as a camera sees them. ``tcp_pose`` is the TCP's measured (x, y, z, psi), or the
full S_TCP [8] (x, y, z, psi, dx, dy, dz, dpsi) if you have its velocity. ``t`` is the time
of the observation in seconds (any monotonic clock); velocities are differences of
consecutive observations over their time difference (zero on the first step after a
reset: the cable is assumed at rest), which must be at least half the model's step
(``InputError`` otherwise).

Every command is finite and inside the controller's box. A step whose samples all predicted
non-finite costs (or, defensively, whose command is not finite or leaves the box) returns
the last safe command instead (the previous step's, or on the first step after a reset the
measured TCP pose clipped into the box: the robot stays where it is), warns
(``RuntimeWarning``), sets ``last_info["held_safe"]`` and counts it in ``n_held_safe``.

Call ``step`` once per control interval ``ctrl.dt`` (paper_exp 0.02 s, paper_sim 0.2 s):
each call shifts the plan by one interval. The output is the TCP target pose for the next
interval (z = the TCP height); the paper sends it to the robot at 1 kHz, for which see
``dlo_jax.TargetInterpolator``.
"""
from __future__ import annotations

import dataclasses
import math
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax.config import (ConfigError, ControllerConfig, DatasetConfig,
                            SimConfig, check_seed, controller_preset,
                            is_number)
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.env.targets import check_target
from dlo_jax.model import conditioning
from dlo_jax.model.dynamics import LoadedModel, ModelState, inference_step
from dlo_jax.model.pretrained import PRETRAINED_DIR, load_pretrained
from dlo_jax.model.train import load_model


class InputError(ValueError):
    """An argument of ``ShapeController.reset`` / ``step`` is unusable; the message starts
    with the argument's name."""


def _resolve_model(model, n_nodes, dt, params, model_dtype: str):
    """-> (step, params, n_nodes, dt, description, the LoadedModel or None)."""
    if isinstance(model, LoadedModel):
        return (inference_step(model, model_dtype), model.params, model.n_nodes, model.dt,
                str(model.meta.get("source", "a LoadedModel")), model)
    if isinstance(model, (str, Path)):
        name = str(model)
        bare = Path(name).name == name and name not in (".", "..")  # never a path out
        if bare and (PRETRAINED_DIR / f"{name}.card.json").is_file():
            m = load_pretrained(name)
        elif Path(name).expanduser().is_dir():
            m = load_model(name)
        else:
            shipped = sorted(p.name[:-len(".card.json")] for p in PRETRAINED_DIR.glob("*.card.json"))
            raise ConfigError(f"model={name!r}: neither a shipped model ({', '.join(shipped)}) "
                              "nor a checkpoint directory")
        return (inference_step(m, model_dtype), m.params, m.n_nodes, m.dt,
                str(m.meta.get("source", name)), m)
    if callable(model):
        if n_nodes is None or dt is None:
            raise ConfigError("model: a step function needs n_nodes= and dt= (its node count "
                              "and sample interval in s)")
        if isinstance(n_nodes, bool) or not (isinstance(n_nodes, int) and n_nodes >= 1):
            raise ConfigError(f"n_nodes={n_nodes!r}: must be an integer >= 1")
        if not (is_number(dt) and math.isfinite(dt) and dt > 0):
            raise ConfigError(f"dt={dt!r}: must be a finite number > 0 (seconds)")
        return model, ({} if params is None else params), n_nodes, float(dt), repr(model), None
    raise ConfigError(f"model={model!r}: expected a shipped model name, a checkpoint "
                      "directory, a LoadedModel or a step(params, ModelState, tcp_next) function")


# beyond these an observation is not of a cable held by a robot (a unit or frame slip):
# nodes and the TCP within this many cable lengths of the clamp, TCP speeds below these
MAX_REACH_LENGTHS = 1.5
MAX_TCP_SPEED, MAX_TCP_ANGULAR_SPEED = 10.0, 50.0  # [m/s], [rad/s]


def _array(name: str, x, shapes: tuple) -> np.ndarray:
    """``x`` as float64, one of ``shapes``, finite; else an InputError naming ``name``."""
    if np.iscomplexobj(x):
        raise InputError(f"{name}: complex values; expected real numbers")
    try:
        a = np.asarray(x, np.float64)
    except (TypeError, ValueError) as e:
        raise InputError(f"{name}: not an array of numbers ({e})") from None
    if a.shape not in shapes:
        want = " or ".join(str(list(s)) for s in shapes)
        raise InputError(f"{name}: shape {list(a.shape)}, expected {want}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0].tolist()
        raise InputError(f"{name}: non-finite value at index {bad}")
    return a


class ShapeController:
    """MPPI shape control of the cable with a learned model, for your own loop.

    ``model``: a shipped model name (``"bilstm_tracking"``, ``"bilstm_paper"``,
    ``"mlp_tracking"``), a checkpoint directory (``python -m dlo_jax.main
    +experiment=train``'s output), a ``LoadedModel``, or any JAX function
    ``step(params, ModelState(pos [N, 2], vel [N, 2], tcp [8]), tcp_next [8]) -> ModelState``
    with ``n_nodes=N`` and ``dt`` (its sample interval, s) and its ``params`` pytree.
    ``controller``: a preset name (``paper_sim``, ``paper_exp``, ``tuned``: the YAMLs in
    ``dlo_jax/conf/controller/``) or a ``ControllerConfig``. ``sim``: the cell's geometry
    (TCP height, clamp position, reach); the default is the paper's. ``seed``: of the
    sampling noise (default ``controller.seed``); each ``reset`` starts from it again.
    A model conditioned on the cable (``model.condition``) is told ``sim``'s cable
    (``cond``, its raw values); one outside its training range warns
    (``cond_warnings``) and runs.

    The MPPI step is compiled here, once (``compile_s`` says how long it took); ``step``
    then runs it without recompiling.
    """

    def __init__(self, model="bilstm_tracking", controller: str | ControllerConfig = "paper_sim", *,
                 n_nodes: int | None = None, dt: float | None = None, params=None,
                 sim: SimConfig | None = None, seed: int | None = None):
        if isinstance(controller, str):
            cfg = controller_preset(controller)
        elif isinstance(controller, ControllerConfig):
            controller.validate()
            cfg = controller
        else:
            raise ConfigError(f"controller={controller!r}: expected a preset name or a "
                              "ControllerConfig")
        self.config = cfg
        if sim is not None and not isinstance(sim, SimConfig):
            raise ConfigError(f"sim={sim!r}: expected a SimConfig")
        self.sim = SimConfig() if sim is None else sim
        self.sim.validate()  # one built by hand is checked as the CLI checks it
        if seed is not None:
            check_seed("seed", seed)
        if self.sim.model != "planar" or cfg.z_bounds:  # the planar API: nodes [N, 2]
            raise ConfigError(f"sim.model={self.sim.model!r}, controller.z_bounds="
                              f"{list(cfg.z_bounds)}: ShapeController is planar (nodes "
                              "[N, 2], z held at sim.tcp_height); the spatial model runs "
                              "through the control stage")
        step, self._params, self.n_nodes, self.model_dt, self.model_source, loaded = \
            _resolve_model(model, n_nodes, dt, params, cfg.model_dtype)
        names = loaded.cfg.condition if loaded is not None else ()
        self.cond = conditioning.cable_cond(names, self.sim)  # None: unconditioned
        self.cond_warnings = ([] if self.cond is None else conditioning.out_of_range(
            loaded.params["norm"], names, np.asarray(self.cond)))
        for w in self.cond_warnings:
            warnings.warn(w, stacklevel=2)
        self.dt = cfg.dt
        self.seed = cfg.seed if seed is None else int(seed)
        # the planar control stage's cell, with the model's node count and interval
        scene = dataclasses.replace(Scene.from_config(self.sim, DatasetConfig()),
                                    n_nodes=self.n_nodes, sample_dt=self.model_dt)
        self._mppi = make_mppi(cfg, step, self._params, scene)
        self._box = tuple(np.asarray(b, np.float64) for b in scene.action_box(cfg))
        self.n_held_safe = 0  # steps that returned the last safe command (see step)
        N = self.n_nodes
        # the episode's start: with controller.pose_prior_weight the equilibrium pose of
        # the target is searched here, once per reset; a placeholder target's state below
        # only gives the command its shapes to compile for
        self._init = jax.jit(lambda key, target, net: self._mppi.init(key, None, target, net,
                                                                      self.cond))
        st = self._init(jax.random.PRNGKey(self.seed),
                        jnp.zeros((self.n_nodes, 2), jnp.float32) + jnp.asarray([0.2, 0.0]),
                        self._params)
        obs = ModelState(jnp.zeros((N, 2), jnp.float32), jnp.zeros((N, 2), jnp.float32),
                         jnp.zeros((8,), jnp.float32), self.cond)
        t0 = time.perf_counter()
        # ahead of time: the first real step is as fast as the others, and an argument of
        # another shape or dtype is refused instead of silently compiling a second program
        self._command = jax.jit(self._mppi.command).lower(
            st, obs, jnp.zeros((N, 2), jnp.float32), self._params, jnp.int32(0)).compile()
        self.compile_s = time.perf_counter() - t0
        self._state = None
        self.last_info: dict = {}

    # -- episode --------------------------------------------------------------------------
    def reset(self, target_nodes) -> None:
        """Starts an episode towards ``target_nodes [N, 2]`` (m, absolute): a fresh plan
        (every entry the rest pose), the noise from ``seed``, no previous observation."""
        tgt = _array("target_nodes", target_nodes, ((self.n_nodes, 2),))
        check_target(tgt[None], self.n_nodes, self.sim, what="target_nodes")
        self._target = jnp.asarray(tgt, jnp.float32)
        self._state = self._init(jax.random.PRNGKey(self.seed), self._target, self._params)
        self._i = 0
        self._prev = None  # (rel [N, 2], pose [4], t) of the last observation
        self._safe = None  # the last command returned: what a failed step holds
        self.last_info = {}

    def step(self, observation, tcp_pose, t: float) -> np.ndarray:
        """One control step: ``observation [N, 2]`` node positions (m, absolute),
        ``tcp_pose [4]`` (x, y, z in m, psi in rad) or S_TCP ``[8]``, ``t`` the observation's
        time (s) -> the TCP target pose ``[4]`` (x, y, z, psi), float64."""
        if self._state is None:
            raise RuntimeError("ShapeController.step: call reset(target_nodes) first")
        nodes = _array("observation", observation, ((self.n_nodes, 2),))
        tcp = _array("tcp_pose", tcp_pose, ((4,), (8,)))
        if (isinstance(t, bool) or not isinstance(t, (int, float, np.floating, np.integer))
                or not math.isfinite(t)):
            raise InputError(f"t: {t!r}, expected a finite time in seconds")
        self._check_in_cell(nodes, tcp)
        rel = nodes - tcp[None, :2]
        if self._prev is None:
            vel = np.zeros_like(rel)
            tcp_vel = np.zeros(4)
        else:
            p_rel, p_pose, p_t = self._prev
            gap = float(t) - p_t
            if gap <= 0:
                raise InputError(f"t: {t!r} is not after the previous step's t={p_t!r}")
            if gap < 0.5 * self.model_dt:  # a difference over a shorter gap is the camera's
                # noise divided by almost nothing: every sample's prediction blows up
                raise InputError(
                    f"t: {t!r} is {1e3 * gap:.3g} ms after the previous step's t={p_t!r}, "
                    f"under half the model step ({1e3 * self.model_dt:.3g} ms): velocities "
                    f"from observations that close are noise; call step once per ctrl.dt "
                    f"({self.dt} s) and drop the frames between")
            vel = (rel - p_rel) / gap
            tcp_vel = (tcp[:4] - p_pose) / gap
        if tcp.shape == (8,):
            tcp_vel = tcp[4:]
        s_tcp = np.concatenate([tcp[:4], tcp_vel])
        obs = ModelState(jnp.asarray(rel, jnp.float32), jnp.asarray(vel, jnp.float32),
                         jnp.asarray(s_tcp, jnp.float32), self.cond)
        u, self._state, info = self._command(self._state, obs, self._target, self._params,
                                             jnp.int32(self._i))
        self._i += 1
        self._prev = (rel, tcp[:4].copy(), float(t))
        u = np.asarray(u, np.float64)
        lo, hi = self._box
        failed = bool(info["all_nonfinite"])
        unsafe = not (np.isfinite(u).all() and (u >= lo - 1e-6).all() and (u <= hi + 1e-6).all())
        self.last_info = {**info, "held_safe": failed or unsafe}  # device arrays: read
        # them only if you need them
        if failed or unsafe:
            u = self._safe if self._safe is not None else np.clip(tcp[:4], lo, hi)
            self.n_held_safe += 1
            why = ("every sample's predicted cost was non-finite (an observation far outside "
                   "the model's data?)" if failed else "the command was not finite or left "
                   "the controller's box")
            warnings.warn(f"ShapeController.step at t={t!r}: {why}; the last safe command "
                          f"{np.round(u, 4).tolist()} is held (n_held_safe={self.n_held_safe})",
                          RuntimeWarning, stacklevel=2)
        self._safe = u.copy()
        return u

    def _check_in_cell(self, nodes, tcp) -> None:
        """Nodes and TCP near the clamp, TCP speeds a robot can have: else an InputError
        (a frame or unit slip the model would extrapolate from silently)."""
        c = np.asarray([self.sim.clamp_vertex_x, 0.0])
        far = MAX_REACH_LENGTHS * self.sim.cable.length
        d = np.linalg.norm(nodes - c, axis=-1)
        if d.max() > far:
            i = int(d.argmax())
            raise InputError(f"observation: node {i} is {d[i]:.3g} m from the clamp at "
                             f"{c.tolist()}, beyond {far:.3g} m ({MAX_REACH_LENGTHS} x the "
                             f"{self.sim.cable.length} m cable): another frame or unit?")
        dt = float(np.linalg.norm(tcp[:2] - c))
        if dt > far:
            raise InputError(f"tcp_pose: (x, y) is {dt:.3g} m from the clamp at {c.tolist()}, "
                             f"beyond {far:.3g} m: another frame or unit?")
        if tcp.shape == (8,):
            v, w = float(np.linalg.norm(tcp[4:7])), abs(float(tcp[7]))
            if v > MAX_TCP_SPEED or w > MAX_TCP_ANGULAR_SPEED:
                raise InputError(f"tcp_pose: velocity {v:.3g} m/s, {w:.3g} rad/s: beyond "
                                 f"{MAX_TCP_SPEED} m/s or {MAX_TCP_ANGULAR_SPEED} rad/s")

    @property
    def plan(self) -> np.ndarray:
        """The nominal sequence ``[H, 4]`` the next step starts from (TCP poses)."""
        if self._state is None:
            raise RuntimeError("ShapeController.plan: call reset(target_nodes) first")
        return np.asarray(self._state.U, np.float64)
