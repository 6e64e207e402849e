"""The cable's MPPI: TCP target poses, the learned model as predictor, the paper's cost.

It is one instance of the generic sampler (``control/generic.py``): state = the model's
``ModelState``, one control step = ``dt / sample_dt`` model steps through the tracking
law, running cost = the shape cost, action cost = the R term; ``args`` = (model params,
target).

    mppi = make_mppi(cfg, step, params, Scene.from_config(sim, dataset))
    state = mppi.init(key)
    action, state, info = mppi.command(state, obs, target[, params, i])   # jit once

* ``obs``: ``ModelState(pos [n, D] TCP-relative, vel [n, D], tcp [8])`` of one trial;
  ``target [n, D]``: absolute node positions (frame of the simulator); add a leading trial
  axis with ``jax.vmap`` (params shared). D = ``dim``: 2 (planar: z held at the TCP
  height) or 3 (the spatial model: z is an action inside ``controller.z_bounds``, the
  tracking law moves it, the reach disk becomes the ball around the clamp's vertex and
  the shape cost is on xyz).
* state: nominal sequence ``U [H, 4]`` (target poses), a noise buffer ``[K, L, 4]`` of
  unit-variance 1/f^beta noise drawn over L = ``noise_window`` control steps and consumed H
  steps per call (so its spectrum is 1/f over the window, not over 5 steps), the PRNG key.
* Each call: V_k = clip(U + sigma * noise window) for K samples; every V_k [H, 4] is rolled
  out through the tracking law and the model (``dt / sample_dt`` model steps per control
  step; vmap over K, lax.scan over H and the substeps); cost
  s_k = sum_h C_S(h) (the last h weighted ``terminal_weight`` times) + C_R, with
  C_S = 1/2 sum_i q_i |x_i - x_i*|^2 over absolute node positions after each control step
  and C_R = 1/2 sum_h (V_h - V_{h-1})^T R (V_h - V_{h-1}) on the commanded displacement
  (V_{-1} = the current TCP pose); w_k = exp(-(s_k - min s) / lambda), normalised, with
  zero weight for non-finite costs; U <- clip(U + sum_k w_k (V_k - U)); u_0 is applied;
  U is shifted one step and its last entry is the zero pose (paper) or held.
* If every sample's cost is non-finite, U is kept and ``info["all_nonfinite"]`` is set.
* Regulation (``controller=hold``, docs/mppi.md "Arrive and hold"; each off by default):
  ``init(key, u0, target, params)`` finds the target's equilibrium pose once
  (``control.equilibrium``) and the plan's last pose costs ``pose_prior_weight`` from it;
  a hold mode with hysteresis on the observed max node error (plan reset to the TCP's
  pose on entering, the plan a sample, sigma scaled), in hold mode a plan library
  (ramps to the equilibrium pose over ``hold_ramps`` control steps, judged beside the
  noisy samples) and a cost on the worst node's error past ``hold_tol``; sigma annealed
  with the error; a cost on the velocities at the horizon's end; each sample's settled
  shape; several updates per call.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from dlo_jax.config import ConfigError, ControllerConfig
from dlo_jax.control.equilibrium import make_pose_estimator
from dlo_jax.control.generic import MPPIConfig, MPPIState, make_generic_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.sim import tracking

__all__ = ["MPPI", "MPPIState", "make_mppi"]


class MPPI(NamedTuple):
    init: Callable
    command: Callable
    costs: Callable  # (obs, target, V [K, H, 4], net=None, state=None) -> [K] total cost
    clip: Callable  # u [..., 4] -> u inside the box and the reach disk


def _rollout(cfg: ControllerConfig, scene: Scene, step: Callable):
    """-> (dynamics, running cost, terminal cost or None) of the generic sampler: one
    control step = ``dt / sample_dt`` model steps through the tracking law; C_S after each
    (the last ``terminal_weight`` times; + the settled shape's, ``settle_steps``); the
    velocities at the horizon's end (``terminal_velocity_time``)."""
    H, dim = cfg.horizon, scene.dim
    n_sub = round(cfg.dt / scene.sample_dt)
    q = jnp.broadcast_to(jnp.asarray(cfg.q, jnp.float32), (scene.n_nodes,))
    hw = jnp.ones((H,), jnp.float32).at[-1].set(cfg.terminal_weight)
    track = tracking.prediction_law(cfg, scene.sample_dt, jnp, move_z=scene.spatial)

    def hold_at(s, u, net, n):  # n model steps with the TCP driven towards the pose u
        def model_step(s, _):
            return step(net, s, track(s.tcp, u)), None

        return jax.lax.scan(model_step, s, None, length=n)[0]

    def dynamics(s, u, args):  # one control step
        return hold_at(s, u, args[0], n_sub)

    def c_s(s, target):
        e = s.pos + s.tcp[None, :dim] - target
        return 0.5 * jnp.sum(q * jnp.sum(e * e, -1))

    def shape_cost(s, u, h, args):  # C_S after step h; the last one weighted terminal_weight
        return hw[h] * c_s(s, args[1])

    def shape_and_settle_cost(s, u, h, args):  # + the settled shape's C_S after the last step:
        # settle_steps more model steps with the TCP held at u (the shape the plan leaves);
        # h is the scan's counter, unbatched by the vmap over samples: a real branch
        tail = jax.lax.cond(
            h == H - 1, lambda: c_s(hold_at(s, u, args[0], cfg.settle_steps), args[1]),
            lambda: jnp.zeros((), jnp.float32))
        return shape_cost(s, u, h, args) + cfg.settle_weight * tail

    tv = jnp.asarray(cfg.terminal_velocity_time, jnp.float32)

    def velocity_cost(s, args):  # C_S of the nodes' and TCP's motion at the horizon's end
        # the absolute velocities, as a shape error: how far they would move in tv seconds
        v = s.vel + s.tcp[None, 4:4 + dim]
        return 0.5 * tv * tv * (jnp.sum(q * jnp.sum(v * v, -1))
                                + jnp.sum(q) * jnp.sum(s.tcp[4:4 + dim] ** 2))

    running = shape_and_settle_cost if cfg.settle_steps else shape_cost
    if cfg.hold_tol_weight > 0:  # + the worst node's error past hold_tol; args[3] is the
        # weight this call (0 outside hold mode)
        def running_with_tol(s, u, h, args):
            e = s.pos + s.tcp[None, :dim] - args[1]
            over = jax.nn.relu(jnp.sqrt(jnp.max(jnp.sum(e * e, -1))) - cfg.hold_tol)
            return base_running(s, u, h, args) + 0.5 * args[3] * over * over

        base_running, running = running, running_with_tol
    return (dynamics, running, velocity_cost if cfg.terminal_velocity_time > 0 else None)


def _action_cost(cfg: ControllerConfig, prior: bool) -> Callable:
    """C_R on V_h - V_{h-1} (V_{-1} = the current pose); with the pose prior, the plan's
    last pose from the target's equilibrium pose (``args[2]``), psi's error counted as the
    displacement of a point ``pose_prior_lever`` along the gripped end."""
    r = jnp.broadcast_to(jnp.asarray(cfg.r, jnp.float32), (4,))
    lever = jnp.asarray([1.0, 1.0, 0.0, cfg.pose_prior_lever], jnp.float32)

    def displacement_cost(v, obs, args):
        du = v - jnp.concatenate([obs.tcp[None, :4], v[:-1]], 0)
        c = 0.5 * jnp.sum(r * du * du)
        if prior:
            d = (v[-1] - args[2]) * lever
            c = c + 0.5 * cfg.pose_prior_weight * jnp.sum(d * d)
        return c

    return displacement_cost


def _max_error(dim: int) -> Callable:
    """-> f(obs, target [n, D]) -> the observed max node error [m]."""
    return lambda obs, target: jnp.sqrt(jnp.max(jnp.sum(
        (obs.pos + obs.tcp[None, :dim] - target) ** 2, -1)))


def _noise_scale(cfg: ControllerConfig, dim: int) -> Callable:
    """-> f(state, obs, target) -> (latched, sigma's factor) from the observed max node
    error e: annealed ``clip(e / noise_anneal_err, noise_min_scale, 1)``; latched (hold
    mode) from e <= hold_enter (and the max node speed <= hold_max_speed, if > 0) until
    e > hold_exit, with sigma times hold_noise_scale."""
    max_error = _max_error(dim)

    def noise_scale(state: MPPIState, obs, target):
        e = max_error(obs, target)
        scale = jnp.ones((), jnp.float32)
        if cfg.noise_anneal_err > 0:
            scale = jnp.clip(e / cfg.noise_anneal_err, cfg.noise_min_scale, 1.0)
        latched = state.latched
        if cfg.hold_enter > 0:
            enter = e <= cfg.hold_enter
            if cfg.hold_max_speed > 0:  # and the cable nearly at rest (its nodes' speed)
                v = obs.vel + obs.tcp[None, 4:4 + dim]
                enter = enter & (jnp.sqrt(jnp.max(jnp.sum(v * v, -1))) <= cfg.hold_max_speed)
            latched = jnp.where(state.latched, e <= cfg.hold_exit, enter)
            scale = scale * jnp.where(latched, cfg.hold_noise_scale, 1.0)
        return latched, scale

    return noise_scale


def _regulated(cfg: ControllerConfig, core, clip: Callable, dim: int) -> Callable:
    """-> command(state, obs, args, i) of the regulating controller (noise annealing, the
    hold mode) around the sampler's ``core.command``."""
    H, hold = cfg.horizon, cfg.hold_enter > 0
    noise_scale, max_error = _noise_scale(cfg, dim), _max_error(dim)
    h = jnp.arange(1, H + 1, dtype=jnp.float32)
    # [M, H] the fraction of the way to the equilibrium pose at each step of each ramp of
    # the library; [1, H] the hold_to_ref reset's one ramp over the horizon
    lib_a = jnp.minimum(h[None] / jnp.asarray(cfg.hold_ramps or (1,), jnp.float32)[:, None], 1.0)
    reset_a = h[None] / H

    def ramps(here, ref, a):  # [M, H] fractions -> [M, H, 4] poses from here towards ref
        return clip(here[None, None] + a[:, :, None] * (ref - here)[None, None])

    def command(state: MPPIState, obs, args, i):
        latched, scale = noise_scale(state, obs, args[1])
        U = state.U
        here = clip(obs.tcp[:4])
        if hold and cfg.hold_reset_plan:  # on entering hold mode the plan becomes "stay
            # where the TCP is": the approach's plan would carry its wide moves on
            enter = latched & ~state.latched
            if cfg.hold_to_ref:  # a ramp to the equilibrium pose over the horizon
                reset = ramps(here, state.ref, reset_a)[0]
            else:
                reset = jnp.broadcast_to(here, U.shape)
            U = jnp.where(enter, reset, U)
        library = None
        if hold and cfg.hold_ramps:  # the plan library: ramps to the equilibrium pose
            use = latched
            if cfg.hold_ramps_within > 0:  # and on the approach near the target
                use = use | (max_error(obs, args[1]) <= cfg.hold_ramps_within)
            library = (ramps(here, state.ref, lib_a), use)
        if cfg.hold_tol_weight > 0:
            args = args[:3] + (jnp.where(latched, cfg.hold_tol_weight, 0.0),)
        # in hold mode the plan is always a sample: a plan no sample beats is kept
        u, state, info = core.command(state.replace(latched=latched, U=U), obs, args, i, scale,
                                      latched if hold else None, library)
        if hold and cfg.warm_start == "zero":  # and the shifted plan ends where it was
            last = state.U[-2] if H > 1 else u
            state = state.replace(U=jnp.where(latched, state.U.at[-1].set(last), state.U))
        return u, state, info | {"latched": latched, "noise_scale": scale}

    return command


def make_mppi(cfg: ControllerConfig, step: Callable, params, scene: Scene, unroll: int = 1,
              pose_model: tuple | None = None) -> MPPI:
    """``step(params, ModelState, tcp_next [8]) -> ModelState``: the model. ``scene``
    (``env.scene``): the cell; commands farther than ``scene.reach`` from the clamp's
    vertex are pulled onto that circle (the box corners would overstretch the cable),
    with ``scene.dim`` 3 onto the ball around it. ``unroll``: of the scan over the
    horizon (1: unrolling makes the step slower, benchmarks/RESULTS.md, the node-major
    layout). ``controller.pose_prior_weight`` > 0 needs ``scene.grip_arc`` (the
    equilibrium pose's search, ``control.equilibrium``); ``pose_model``: (step, params)
    of the model that search asks (default: ``step`` and the params given to ``init``;
    the oracle, whose state is the simulator's, passes a learned one)."""
    cfg.check_against(scene.sample_dt, scene.n_nodes)
    prior = cfg.pose_prior_weight > 0
    if prior and (scene.spatial or scene.grip_arc is None):
        raise ConfigError(f"controller.pose_prior_weight={cfg.pose_prior_weight}: the "
                          "equilibrium pose search is planar and needs scene.grip_arc; use 0 "
                          "with the spatial model")
    clip = scene.clipper(cfg)
    # the rest action: the TCP's start pose (its z the TCP height: a spatial z_bounds must
    # not pull the rest plan to its lower bound; planar, the box sets z there anyway)
    u_rest = jnp.asarray([0.0, 0.0, scene.tcp_height, 0.0], jnp.float32)
    dynamics, running, terminal = _rollout(cfg, scene, step)
    core = make_generic_mppi(dynamics, running, terminal, MPPIConfig.from_controller(cfg),
                             u_rest, clip, _action_cost(cfg, prior), unroll)
    estimate = (make_pose_estimator(step if pose_model is None else pose_model[0],
                                    scene.tcp_height, cfg.psi_bounds, scene.grip_arc)
                if prior else None)

    def init(key, u0=None, target=None, net=None, cond=None) -> MPPIState:
        """``u0 [4]``: the plan's start (the TCP's pose; default the rest pose);
        ``target [n, D]``: the episode's target (needed with pose_prior_weight > 0: the
        state keeps its equilibrium pose as ``ref``); ``net``: the model params; ``cond``:
        a conditioned model's cable values."""
        st = core.init(key, u0)
        if prior:
            if target is None:
                raise ValueError("mppi.init: controller.pose_prior_weight > 0 needs the target")
            net = pose_model[1] if pose_model is not None else params if net is None else net
            pose, _ = estimate(net, target, cond)
            st = st.replace(ref=clip(pose))
        return st

    tol = cfg.hold_tol_weight > 0

    def _args(state, target, net):  # (net, target[, ref[, the hold tolerance's weight]])
        net = params if net is None else net
        if tol:  # the weight as the state's hold mode sets it (command sets it afresh)
            return (net, target, state.ref,
                    jnp.where(state.latched, cfg.hold_tol_weight, 0.0))
        return (net, target, state.ref) if prior else (net, target)

    def costs(obs, target, V, net=None, state=None):
        """``state``: with pose_prior_weight > 0, the one holding the equilibrium pose
        (with hold_tol_weight > 0 its hold mode sets that cost's weight)."""
        if (prior or tol) and state is None:
            raise ValueError("mppi.costs: controller.pose_prior_weight > 0 or hold_tol_weight > 0 "
                             "needs state")
        return core.costs(obs, _args(state, target, net), V)

    regulated = (_regulated(cfg, core, clip, scene.dim)
                 if cfg.noise_anneal_err > 0 or cfg.hold_enter > 0 else core.command)

    def command(state: MPPIState, obs, target, net=None, i=None):
        """``net``: the model params; pass them (jit argument, vmap axis None) rather than
        let the closure bake 15 MB of weights into the program as constants. ``i``: this
        call's index in the episode (see ``generic.make_generic_mppi``). With regulation
        the info adds ``latched`` (hold mode) and ``noise_scale`` (sigma's factor)."""
        return regulated(state, obs, _args(state, target, net), i)

    return MPPI(init, command, costs, clip)
