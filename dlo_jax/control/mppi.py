"""The cable's MPPI: TCP target poses, the learned model as predictor, the paper's cost.

It is one instance of the generic sampler (``control/generic.py``): state = the model's
``ModelState``, one control step = ``dt / sample_dt`` model steps through the tracking
law, running cost = the shape cost, action cost = the R term; ``args`` = (model params,
target).

    mppi = make_mppi(cfg, step, params, n_nodes, sample_dt, tcp_height)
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
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from dlo_jax.config import ControllerConfig
from dlo_jax.control.generic import MPPIConfig, MPPIState, make_generic_mppi
from dlo_jax.sim import tracking

__all__ = ["MPPI", "MPPIState", "make_mppi"]


class MPPI(NamedTuple):
    init: Callable
    command: Callable
    costs: Callable  # (obs, target, V [K, H, 4]) -> [K] total cost
    clip: Callable  # u [..., 4] -> u inside the box and the reach disk


def make_mppi(cfg: ControllerConfig, step: Callable, params, n_nodes: int, sample_dt: float,
              tcp_height: float, clamp_xy=(0.485, 0.0), reach: float = 0.485 * 0.99,
              unroll: int = 1, dim: int = 2, clamp_z: float | None = None) -> MPPI:
    """``step(params, ModelState, tcp_next [8]) -> ModelState``: the model.
    ``clamp_xy``, ``reach``: targets farther than ``reach`` from the clamp's vertex are
    pulled onto that circle (the box corners would overstretch the cable); with ``dim``
    3 onto the sphere around (``clamp_xy``, ``clamp_z``), ``reach`` then the 3D one.
    ``unroll``: of the scan over the horizon (1: unrolling makes the step slower,
    benchmarks/RESULTS.md, the node-major layout)."""
    cfg.check_against(sample_dt, n_nodes)
    if dim not in (2, 3):
        raise ValueError(f"make_mppi: dim={dim}: 2 (xy) or 3 (xyz)")
    spatial = dim == 3
    if spatial and clamp_z is None:
        raise ValueError("make_mppi: dim=3 needs clamp_z, the clamp vertex's height")
    H = cfg.horizon
    n_sub = round(cfg.dt / sample_dt)
    zlo, zhi = (cfg.z_bounds or (tcp_height, tcp_height)) if spatial else (tcp_height, tcp_height)
    lo = jnp.asarray([cfg.x_bounds[0], cfg.y_bounds[0], zlo, cfg.psi_bounds[0]], jnp.float32)
    hi = jnp.asarray([cfg.x_bounds[1], cfg.y_bounds[1], zhi, cfg.psi_bounds[1]], jnp.float32)
    q = jnp.broadcast_to(jnp.asarray(cfg.q, jnp.float32), (n_nodes,))
    r = jnp.broadcast_to(jnp.asarray(cfg.r, jnp.float32), (4,))
    hw = jnp.ones((H,), jnp.float32).at[-1].set(cfg.terminal_weight)
    track = tracking.prediction_law(cfg, sample_dt, jnp, move_z=spatial)  # controller.tcp_law

    c = jnp.asarray(clamp_xy, jnp.float32)
    c3 = jnp.asarray(tuple(clamp_xy) + (clamp_z or 0.0,), jnp.float32)

    def clip(u):  # [..., 4]: box, then the reach disk (convex: the TCP's path stays inside)
        u = jnp.clip(u, lo, hi)
        if spatial:  # the reach ball
            d = u[..., :3] - c3
            n = jnp.sqrt(jnp.sum(d * d, -1, keepdims=True))
            xyz = c3 + d * jnp.minimum(1.0, reach / jnp.maximum(n, 1e-12))
            return jnp.concatenate([xyz, u[..., 3:]], -1)
        d = u[..., :2] - c
        n = jnp.sqrt(jnp.sum(d * d, -1, keepdims=True))
        xy = c + d * jnp.minimum(1.0, reach / jnp.maximum(n, 1e-12))
        return jnp.concatenate([xy, u[..., 2:]], -1)

    def dynamics(s, u, args):  # one control step: n_sub model steps towards the pose u
        net, _ = args

        def model_step(s, _):
            return step(net, s, track(s.tcp, u)), None

        s, _ = jax.lax.scan(model_step, s, None, length=n_sub)
        return s

    def shape_cost(s, u, h, args):  # C_S after step h; the last one weighted terminal_weight
        e = s.pos + s.tcp[None, :dim] - args[1]
        return hw[h] * (0.5 * jnp.sum(q * jnp.sum(e * e, -1)))

    def displacement_cost(v, obs, args):  # C_R on V_h - V_{h-1}, V_{-1} = the current pose
        du = v - jnp.concatenate([obs.tcp[None, :4], v[:-1]], 0)
        return 0.5 * jnp.sum(r * du * du)

    # the rest action: the TCP's start pose (its z the TCP height: a spatial z_bounds must
    # not pull the rest plan to its lower bound; planar, the box sets z there anyway)
    u_rest = jnp.asarray([0.0, 0.0, tcp_height, 0.0], jnp.float32)
    core = make_generic_mppi(dynamics, shape_cost, None, MPPIConfig.from_controller(cfg),
                             u_rest, clip, displacement_cost, unroll)

    def costs(obs, target, V, net=None):
        return core.costs(obs, (params if net is None else net, target), V)

    def command(state: MPPIState, obs, target, net=None, i=None):
        """``net``: the model params; pass them (jit argument, vmap axis None) rather than
        let the closure bake 15 MB of weights into the program as constants. ``i``: this
        call's index in the episode (see ``generic.make_generic_mppi``)."""
        return core.command(state, obs, (params if net is None else net, target), i)

    return MPPI(core.init, command, costs, clip)
