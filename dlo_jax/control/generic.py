"""Generic MPPI with colored noise: any dynamics, any cost, pure JAX over pytrees.

    mppi = make_generic_mppi(dynamics, running_cost, terminal_cost, cfg, u_rest)
    state = mppi.init(key)
    u, state, info = mppi.command(state, x0, args[, i])     # jit at the outermost call

User functions (pure JAX; ``x`` any pytree, ``u [nu]``, ``args`` any pytree handed to
``command`` each call: network weights, the goal, ... so they are jit arguments, not
constants baked into the program):

* ``dynamics(x, u, args) -> x'``: one control step;
* ``running_cost(x', u, h, args) -> scalar``: the cost of step ``h`` (0 .. H-1) judged on
  the state it leads to (pytorch_mppi's order: step, then cost);
* ``terminal_cost(x_H, args) -> scalar`` or None;
* ``action_cost(V [H, nu], x0, args) -> scalar`` or None: terms over the whole sequence
  (smoothness: V_h - V_{h-1} with V_{-1} taken from ``x0``).

The cost of a sequence is sum_h running_cost + terminal_cost + action_cost (in that order:
the cable controller's float32 sums are the same as before this module existed).

Per call: V_k = clip(U + sigma * eps_k) for K samples, eps a window of H steps of one
unit-variance 1/f^beta buffer [K, L, nu] drawn every L / H calls (so its spectrum is 1/f
over L steps, not over H); every V_k is rolled out (vmap over K, lax.scan over H);
w_k = exp(-(s_k - min s) / lambda), normalised, zero for non-finite costs;
U <- clip(U + sum_k w_k (V_k - U)); u_0 is returned; U shifts one step, its last entry
``u_rest`` (warm_start="zero") or held. All samples non-finite: U is kept and
``info["all_nonfinite"]`` is set. ``n_iterations`` > 1 repeats the update around the new
U with fresh noise before u_0 is taken; ``command(..., scale, nominal)`` lets an instance
scale sigma and make the plan a sample on a given call (the cable's hold mode); the state
carries ``latched`` and ``ref`` for such an instance.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from dlo_jax.config import TEMPERATURES, WARM_STARTS, ConfigError, ControllerConfig
from dlo_jax.control.noise import colored_noise


@dataclass(frozen=True)
class MPPIConfig:
    """The sampler's settings, independent of the system (``ControllerConfig`` holds
    these for the cable plus its workspace and tracking law: ``from_controller``)."""

    n_samples: int = 256  # K
    horizon: int = 16  # H control steps
    noise_std: tuple[float, ...] = (1.0,)  # sigma per action dim (nu of them)
    noise_beta: float = 1.0  # 1/f^beta: 1 pink, 0 white
    noise_window: int = 256  # L control steps per noise buffer, >= horizon
    temperature: float = 1.0  # lambda (fixed mode)
    temperature_mode: str = "fixed"  # adaptive: lambda = adaptive_scale * (mean - min cost)
    adaptive_scale: float = 0.1
    warm_start: str = "zero"  # the entry appended after the shift: zero (= u_rest) or hold
    # sample 0 is the current plan itself, without noise: a plan no sample beats is kept
    # (with K noisy samples only, the update moves even when the plan is already optimal)
    nominal_sample: bool = False
    # MPPI updates per call, each sampling afresh around the plan the previous one left
    # (the later ones draw their own 1/f^beta windows of H steps)
    n_iterations: int = 1

    def validate(self, p: str = "mppi") -> None:
        for k in ("n_samples", "horizon", "noise_window", "n_iterations"):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"{p}.{k}={v!r}: must be an integer >= 1")
        if self.noise_window < self.horizon:
            raise ConfigError(f"{p}.noise_window={self.noise_window}: must be >= "
                              f"{p}.horizon={self.horizon}")
        if len(self.noise_std) < 1 or not all(math.isfinite(s) and s >= 0 for s in self.noise_std):
            raise ConfigError(f"{p}.noise_std={list(self.noise_std)}: must be finite numbers "
                              ">= 0, one per action dim")
        if not 0 <= self.noise_beta <= 3:
            raise ConfigError(f"{p}.noise_beta={self.noise_beta}: must be in [0, 3]")
        for k in ("temperature", "adaptive_scale"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{p}.{k}={v!r}: must be a finite number > 0")
        if self.temperature_mode not in TEMPERATURES:
            raise ConfigError(f"{p}.temperature_mode={self.temperature_mode!r}: allowed: "
                              f"{', '.join(TEMPERATURES)}")
        if self.warm_start not in WARM_STARTS:
            raise ConfigError(f"{p}.warm_start={self.warm_start!r}: allowed: "
                              f"{', '.join(WARM_STARTS)}")
        if not isinstance(self.nominal_sample, bool):
            raise ConfigError(f"{p}.nominal_sample={self.nominal_sample!r}: must be true or false")

    @classmethod
    def from_controller(cls, c: ControllerConfig) -> "MPPIConfig":
        return cls(n_samples=c.n_samples, horizon=c.horizon, noise_std=tuple(c.noise_std),
                   noise_beta=c.noise_beta, noise_window=c.noise_window,
                   temperature=c.temperature, temperature_mode=c.temperature_mode,
                   adaptive_scale=c.adaptive_scale, warm_start=c.warm_start,
                   nominal_sample=c.nominal_sample, n_iterations=c.n_iterations)


@struct.dataclass
class MPPIState:
    U: jnp.ndarray  # [H, nu] nominal sequence
    noise: jnp.ndarray  # [K, L, nu] unit-variance colored noise
    t: jnp.ndarray  # int32 index of the next unused noise step
    key: jnp.ndarray
    # what an instance may keep across calls, the sampler only carries them: a latch
    # (bool; the cable's hold mode) and a reference action [nu] (the cable's
    # equilibrium pose; u_rest unless the instance sets it)
    latched: jnp.ndarray
    ref: jnp.ndarray


class GenericMPPI(NamedTuple):
    init: Callable  # key -> MPPIState
    command: Callable  # (state, x0, args, i=None) -> (u [nu], state, info)
    costs: Callable  # (x0, args, V [K, H, nu]) -> [K] total cost
    clip: Callable  # u [..., nu] -> u inside the admissible set


def box(lo, hi) -> Callable:
    """A ``clip`` for box bounds ``lo``/``hi`` [nu]."""
    lo, hi = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    return lambda u: jnp.clip(u, lo, hi)


def _batch_cost(dynamics, running_cost, terminal_cost, action_cost, H: int,
                unroll: int) -> Callable:
    """-> costs(x0, args, V [K, H, nu]) -> [K]: each sequence rolled out (lax.scan over the
    horizon, vmap over the samples), sum_h running_cost + terminal_cost + action_cost."""
    def sequence_cost(x0, args, v):  # v [H, nu] -> scalar
        def body(x, hu):
            h, u = hu
            x = dynamics(x, u, args)
            return x, running_cost(x, u, h, args)

        xH, stage = jax.lax.scan(body, x0, (jnp.arange(H), v), unroll=unroll)
        s = jnp.sum(stage)
        if terminal_cost is not None:
            s = s + terminal_cost(xH, args)
        if action_cost is not None:
            s = s + action_cost(v, x0, args)
        return s

    return jax.vmap(sequence_cost, in_axes=(None, None, 0))


def _update(cfg: MPPIConfig, clip: Callable, costs: Callable, U, eps, x0, args,
            nominal=None, candidates=None):
    """One MPPI update of the plan ``U [H, nu]`` from the perturbations ``eps [K, H, nu]``
    -> (U', info); ``nominal``: a traced bool, sample 0 the plan itself where it is true
    (besides where ``nominal_sample`` makes it so on every call); ``candidates``:
    (V_c [M, H, nu], use: traced bool), the last M samples are these sequences where
    ``use`` is true."""
    if cfg.nominal_sample:
        eps = eps.at[0].set(0.0)
    elif nominal is not None:
        eps = eps.at[0].set(jnp.where(nominal, 0.0, eps[0]))
    if candidates is not None:
        Vc, use = candidates
        m = Vc.shape[0]
        eps = eps.at[-m:].set(jnp.where(use, Vc - U[None], eps[-m:]))
    V = clip(U[None] + eps)
    s = costs(x0, args, V)
    finite = jnp.isfinite(s)
    any_finite = finite.any()
    s_min = jnp.min(jnp.where(finite, s, jnp.inf))
    n_ok = jnp.maximum(finite.sum(), 1)
    s_mean = jnp.sum(jnp.where(finite, s, 0.0)) / n_ok
    if cfg.temperature_mode == "adaptive":
        lam = jnp.maximum(cfg.adaptive_scale * (s_mean - s_min), 1e-12)
    else:
        lam = jnp.asarray(cfg.temperature, jnp.float32)
    w = jnp.where(finite, jnp.exp(-(jnp.where(finite, s, s_min) - s_min) / lam), 0.0)
    w = w / jnp.maximum(w.sum(), 1e-30)
    U_new = clip(U + jnp.einsum("k,khd->hd", w, V - U[None]))
    U_new = jnp.where(any_finite, U_new, U)
    info = {"cost_min": jnp.where(any_finite, s_min, jnp.nan), "cost_mean": s_mean,
            "n_nonfinite": V.shape[0] - finite.sum(), "all_nonfinite": ~any_finite,
            "temperature": lam}
    return U_new, info


def _check_candidates(candidates, K: int) -> None:
    if candidates is not None and not 0 < candidates[0].shape[0] < K:
        raise ConfigError(f"candidates: {candidates[0].shape[0]} sequences, need 1 .. "
                          f"{K - 1} (mppi.n_samples={K})")


def make_generic_mppi(dynamics: Callable, running_cost: Callable,
                      terminal_cost: Callable | None, cfg: MPPIConfig, u_rest,
                      clip: Callable | None = None, action_cost: Callable | None = None,
                      unroll: int = 1) -> GenericMPPI:
    """``u_rest [nu]``: the initial nominal action and, with warm_start="zero", the one
    appended after each shift (clipped). ``clip``: u [..., nu] -> admissible u (identity
    if None); it must be convex-set-like (clip(U + mean of V - U) stays admissible).
    ``unroll``: of the scan over the horizon."""
    cfg.validate()
    clip = (lambda u: u) if clip is None else clip
    K, H, L = cfg.n_samples, cfg.horizon, cfg.noise_window
    u_rest = clip(jnp.asarray(u_rest, jnp.float32))
    if u_rest.ndim != 1:
        raise ConfigError(f"u_rest: shape {list(u_rest.shape)}, expected [nu]")
    nu = u_rest.shape[0]
    if len(cfg.noise_std) not in (1, nu):
        raise ConfigError(f"mppi.noise_std={list(cfg.noise_std)}: one value or one per action "
                          f"dim ({nu})")
    sigma = jnp.broadcast_to(jnp.asarray(cfg.noise_std, jnp.float32), (nu,))
    calls_per_window = L // H

    def init(key, u0=None) -> MPPIState:
        """``u0 [nu]``: the initial plan holds it (clipped; default ``u_rest``): the
        system's current action where a trial starts away from rest."""
        k_noise, key = jax.random.split(key)
        start = u_rest if u0 is None else clip(jnp.asarray(u0, jnp.float32))
        return MPPIState(U=jnp.tile(start, (H, 1)),
                         noise=colored_noise(k_noise, cfg.noise_beta, (K, L, nu)),
                         t=jnp.zeros((), jnp.int32), key=key,
                         latched=jnp.zeros((), bool), ref=u_rest)

    costs = _batch_cost(dynamics, running_cost, terminal_cost, action_cost, H, unroll)

    def update(U, eps, x0, args, nominal=None, candidates=None):
        return _update(cfg, clip, costs, U, eps, x0, args, nominal, candidates)

    def command(state: MPPIState, x0, args, i=None, scale=None, nominal=None, candidates=None):
        """``i``: this call's index in the episode (0, 1, ...), the same for every trial:
        pass it unbatched (vmap axis None) and the noise buffer is redrawn only when a
        window is used up. The per-trial ``state.t`` gives the same schedule, but vmapped
        over trials its cond becomes a select that draws a fresh window on every call.
        ``scale``: a factor on sigma for this call (scalar or [nu]; None = 1), e.g. the
        cable's noise annealing and hold mode. ``nominal``: a traced bool, the plan itself
        is sample 0 this call where true (the cable's hold mode). ``candidates``:
        (V_c [M, H, nu], use), M < K given sequences that take the last M samples' place
        where ``use`` (a traced bool) is true: a plan library judged beside the noise (the
        cable's hold ramps). With ``n_iterations`` > 1 the info is the last update's
        (``all_nonfinite``: every update's samples were)."""
        key, k_noise = jax.random.split(state.key)
        if i is None:
            fresh = state.t + H > L
            t = jnp.where(fresh, 0, state.t)
        else:
            j = jnp.asarray(i, jnp.int32) % calls_per_window
            fresh = (j == 0) & (jnp.asarray(i) > 0)
            t = j * H
        noise = jax.lax.cond(fresh, lambda: colored_noise(k_noise, cfg.noise_beta, (K, L, nu)),
                             lambda: state.noise)
        sig = sigma if scale is None else sigma * jnp.asarray(scale, jnp.float32)
        eps = jax.lax.dynamic_slice_in_dim(noise, t, H, axis=1) * sig  # [K, H, nu]
        _check_candidates(candidates, K)
        U_new, info = update(state.U, eps, x0, args, nominal, candidates)
        if cfg.n_iterations > 1:
            key, k_iter = jax.random.split(key)

            def again(U, k):
                e = colored_noise(k, cfg.noise_beta, (K, H, nu)) * sig
                U, inf = update(U, e, x0, args, nominal, candidates)
                return U, inf

            U_new, infos = jax.lax.scan(again, U_new,
                                        jax.random.split(k_iter, cfg.n_iterations - 1))
            first = info["all_nonfinite"]
            info = jax.tree_util.tree_map(lambda x: x[-1], infos)
            info["all_nonfinite"] = first & infos["all_nonfinite"].all()
        fill = u_rest if cfg.warm_start == "zero" else U_new[-1]
        U_next = jnp.concatenate([U_new[1:], fill[None]], 0)
        return U_new[0], MPPIState(U_next, noise, t + H, key, state.latched, state.ref), info

    return GenericMPPI(init, command, costs, clip)

