"""The controller's view of the cable: a camera's markers, a state estimator, pure JAX.

The paper's lab (section 5) tracks 9 markers on the cable with a colour filter, or a
markerless wire with FastDLO and 9 "virtual markers" placed along the detected shape,
from a camera processed at 40 fps. This module models that, and turns what the camera
gives back into the model's state (``ModelState``: TCP-relative node xy, their
velocities, S_TCP), so closed-loop trials can run the controller on an estimate while
success is judged on the true cable (``closed_loop``). docs/observation.md has the why.

Arc position ``s`` [m] is measured along the polyline through the capsule centres from
the gripped capsule's centre (the TCP point, s = 0) to the clamped capsule's centre
(s = span = (n_capsules - 1) * seg): both ends are known without a camera (the robot
knows its TCP, the clamp does not move), so they are knots of the estimator, not markers.

Observation (one frame, one trial; ``jax.vmap`` over trials, any D = 2 or 3):

* ``observe_markers(key, caps [N, D], s_markers [M], seg, noise_std, dropout)`` ->
  (markers [M, D], visible [M]): the points at ``s_markers`` plus N(0, noise_std^2) per
  coordinate; each marker independently missing with probability ``dropout``.
* ``observe_markerless(key, caps, span, seg, n_markers, n_dense, noise_std, end_offset,
  dropout)`` -> the same from a detected polyline: ``n_dense`` points evenly spaced from
  s = a to s = span - b (a, b ~ U(0, end_offset): a detector misses the ends hidden by
  gripper and clamp), each with N(0, noise_std^2) noise, resampled by the polyline's own
  arc length to ``n_markers`` virtual markers at fractions (j + 1) / (M + 1).

Estimation:

* ``arc_matrix(s_knots [K], s_query [Q], kind)`` -> W [Q, K + 2] (numpy, float64): the
  interpolant along the arc through K knots as a fixed linear map of the knot values and
  the two end tangents dr/ds (``cubic``: the clamped cubic spline; ``linear``: the
  polyline, tangents unused). Knots are [TCP point, markers..., clamp point], so node
  positions are ``estimate_nodes(W, markers, p0, t0, p1, t1)`` = W @ [p0; markers; p1;
  t0; t1]: one small matmul, jit/vmap-able, the same for 2D and 3D.
* ``alpha_beta(x, v, z, T, alpha, beta)``: one update of an alpha-beta filter per frame.
* ``make_observer(cfg, sim, rep, sample_dt)`` -> ``Observer(init, interval, estimate)``:
  the camera's timing over the plant's model intervals (frames at k / fps, delivered
  ``latency_frames`` frames later; a frame between two plant samples sees the capsules
  interpolated linearly between them), markers -> nodes -> alpha-beta filter; between
  frames the estimate is held.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dlo_jax.config import ObservationConfig, RepresentationConfig, SimConfig, frame_ratio
from dlo_jax.model.dynamics import ModelState


# ------------------------------------------------------------------------ geometry


def marker_arc(span: float, n_markers: int) -> np.ndarray:
    """[M] arc positions [m] of M markers dividing [0, span] into M + 1 equal parts (the
    paper's evenly spaced markers; both ends are the TCP and the clamp)."""
    return (np.arange(n_markers) + 1.0) * span / (n_markers + 1)


def points_along(caps, s, seg: float):
    """Points at arc positions ``s [Q]`` on the polyline through the capsule centres
    ``caps [..., N, D]`` (index 0 = gripped, spacing ``seg`` along the arc) -> [..., Q, D].
    ``s`` outside [0, (N - 1) seg] is clipped to the ends."""
    N = caps.shape[-2]
    u = jnp.clip(jnp.asarray(s) / seg, 0.0, N - 1.0)
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, N - 2)
    f = (u - i0)[..., None].astype(caps.dtype)
    a, b = caps[..., i0, :], caps[..., i0 + 1, :]
    return a + f * (b - a)


# --------------------------------------------------------------------- observation


def observe_markers(key, caps, s_markers, seg: float, noise_std: float, dropout: float):
    """One camera frame of markers: caps [N, D] -> (markers [M, D], visible [M] bool)."""
    k_noise, k_drop = jax.random.split(key)
    true = points_along(caps, s_markers, seg)
    noisy = true + noise_std * jax.random.normal(k_noise, true.shape, true.dtype)
    visible = jax.random.uniform(k_drop, true.shape[:-1]) >= dropout
    return noisy, visible


def resample_polyline(pts, fractions):
    """Points at ``fractions [M]`` of the arc length of the polyline ``pts [P, D]`` ->
    [M, D] (linear between its vertices)."""
    d = jnp.linalg.norm(jnp.diff(pts, axis=0), axis=-1)  # [P - 1]
    cum = jnp.concatenate([jnp.zeros((1,), d.dtype), jnp.cumsum(d)])  # [P]
    ell = cum[-1] * jnp.asarray(fractions, d.dtype)
    # compare_all: P x M comparisons, tiny here, and far quicker to compile than a scan
    i = jnp.clip(jnp.searchsorted(cum, ell, side="right", method="compare_all") - 1, 0,
                 pts.shape[0] - 2)
    t = (ell - cum[i]) / jnp.maximum(d[i], 1e-12)
    return pts[i] + t[:, None] * (pts[i + 1] - pts[i])


def observe_markerless(key, caps, span: float, seg: float, n_markers: int, n_dense: int,
                       noise_std: float, end_offset: float, dropout: float):
    """One frame of a FastDLO-like detector: caps [N, D] -> (virtual markers [M, D],
    visible [M]); see the module docstring."""
    k_ends, k_noise, k_drop = jax.random.split(key, 3)
    a, b = end_offset * jax.random.uniform(k_ends, (2,), caps.dtype)
    s = a + (span - a - b) * jnp.linspace(0.0, 1.0, n_dense, dtype=caps.dtype)
    pts = points_along(caps, s, seg)
    pts = pts + noise_std * jax.random.normal(k_noise, pts.shape, pts.dtype)
    fr = (np.arange(n_markers) + 1.0) / (n_markers + 1)
    virtual = resample_polyline(pts, fr)
    visible = jax.random.uniform(k_drop, (n_markers,)) >= dropout
    return virtual, visible


# ---------------------------------------------------------------------- estimation


def _hermite(y, m, s_knots, s_query):
    """Piecewise cubic Hermite values at s_query from knot values y [K] and slopes m [K]."""
    i = np.clip(np.searchsorted(s_knots, s_query, side="right") - 1, 0, len(s_knots) - 2)
    h = s_knots[i + 1] - s_knots[i]
    t = (s_query - s_knots[i]) / h
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    return h00 * y[i] + h10 * h * m[i] + h01 * y[i + 1] + h11 * h * m[i + 1]


def _clamped_slopes(y, d0, d1, s_knots):
    """Knot slopes of the clamped cubic spline (C2, end slopes d0, d1) through y [K]."""
    K = len(s_knots)
    h = np.diff(s_knots)
    A, rhs = np.zeros((K, K)), np.zeros(K)
    A[0, 0] = A[-1, -1] = 1.0
    rhs[0], rhs[-1] = d0, d1
    for i in range(1, K - 1):  # continuity of the second derivative at knot i
        A[i, i - 1], A[i, i], A[i, i + 1] = 1 / h[i - 1], 2 / h[i - 1] + 2 / h[i], 1 / h[i]
        rhs[i] = 3 * ((y[i] - y[i - 1]) / h[i - 1] ** 2 + (y[i + 1] - y[i]) / h[i] ** 2)
    return np.linalg.solve(A, rhs)


def arc_matrix(s_knots, s_query, kind: str = "cubic") -> np.ndarray:
    """W [Q, K + 2]: values at ``s_query`` of the interpolant through K knots at
    ``s_knots`` (increasing), as a linear map of (knot values [K], slope at the first
    knot, slope at the last knot). ``cubic``: the clamped cubic spline (error <= 5/384
    h^4 max|f''''| for a smooth f, h the knot spacing: Hall & Meyer 1976); ``linear``:
    the polyline (<= h^2/8 max|f''|; the slope columns are zero)."""
    s_knots, s_query = np.asarray(s_knots, np.float64), np.asarray(s_query, np.float64)
    K = len(s_knots)
    if K < 2 or np.any(np.diff(s_knots) <= 0):
        raise ValueError(f"arc_matrix: need >= 2 increasing knots, got {s_knots.tolist()}")
    W = np.zeros((len(s_query), K + 2))
    for c in range(K + 2):
        e = np.zeros(K + 2)
        e[c] = 1.0
        y, d0, d1 = e[:K], e[K], e[K + 1]
        if kind == "linear":
            W[:, c] = np.interp(s_query, s_knots, y)
        elif kind == "cubic":
            W[:, c] = _hermite(y, _clamped_slopes(y, d0, d1, s_knots), s_knots, s_query)
        else:
            raise ValueError(f"arc_matrix: kind={kind!r}: allowed: cubic, linear")
    return W


def estimate_nodes(W, markers, p0, t0, p1, t1):
    """Node positions [..., Q, D] from markers [..., M, D], the first and last knot
    p0, p1 [..., D] (TCP point, clamp point) and the tangents dr/ds there t0, t1 [..., D]
    (``W = arc_matrix(...)`` with K = M + 2 knots)."""
    Y = jnp.concatenate([p0[..., None, :], markers, p1[..., None, :], t0[..., None, :],
                         t1[..., None, :]], axis=-2)  # [..., M + 4, D]
    return jnp.einsum("qk,...kd->...qd", jnp.asarray(W, markers.dtype), Y)


def alpha_beta(x, v, z, T: float, alpha: float, beta: float):
    """One alpha-beta update: estimate (x, v), measurement z (any shape), frame period T
    -> (x, v). Predicts x + T v, corrects position by alpha and velocity by beta / T of
    the innovation; unbiased (zero steady-state error) for a constant velocity."""
    xp = x + T * v
    r = z - xp
    return xp + alpha * r, v + (beta / T) * r


# ------------------------------------------------------------------------ observer


@struct.dataclass
class ObserverState:
    key: jnp.ndarray
    caps: jnp.ndarray  # [N, D] true capsule positions at the last plant sample
    tcp: jnp.ndarray  # [8] TCP state at the last plant sample
    held: jnp.ndarray  # [M, D] last seen marker positions (a dropped marker keeps its own)
    fifo: jnp.ndarray  # [L, n, D] frames captured but not yet delivered (oldest first)
    pos: jnp.ndarray  # [n, D] filtered TCP-relative node positions
    vel: jnp.ndarray  # [n, D] their velocities [m/s]
    clamp: jnp.ndarray  # [D] the clamped capsule's centre (fixed)
    age: jnp.ndarray  # [s] now (the last plant sample) minus the capture of the estimate's frame


class Observer(NamedTuple):
    """``init(key, caps0 [N, >=2], tcp0 [8])``; ``interval(state, caps [N, >=2], tcp [8],
    j)``: the plant has moved over model interval j, i.e. (j dt, (j + 1) dt], and is now at
    caps, tcp; ``estimate(state, tcp_now [8]) -> ModelState`` (the TCP is the robot's own,
    exact). One trial; vmap over trials. xy is observed for the planar model, xyz for the
    spatial one (``make_observer``'s ``dim``)."""

    init: Callable
    interval: Callable
    estimate: Callable
    info: dict


def frame_schedule(fps: float, sample_dt: float, key: str = "eval.observation.fps"):
    """(p, q) with fps * sample_dt = p / q exactly: frame k (at k / fps) falls in model
    interval j iff j p < k q <= (j + 1) p; integer arithmetic, so no frame is lost or
    doubled by rounding over a long trial. A rate without such a ratio is a ConfigError
    naming ``key``."""
    return frame_ratio(fps, sample_dt, key)


def _measure(cfg: ObservationConfig, key, caps, s_m, seg: float, span: float):
    """One frame of ``eval.observation.kind``: markers at arc ``s_m`` or a markerless
    detection resampled to ``n_markers`` points -> (points [M, D], visible [M])."""
    if cfg.kind == "markers":
        return observe_markers(key, caps, s_m, seg, cfg.noise_std, cfg.dropout)
    return observe_markerless(key, caps, span, seg, cfg.n_markers, cfg.n_dense,
                              cfg.noise_std, cfg.end_offset, cfg.dropout)


def make_observer(cfg: ObservationConfig, sim: SimConfig, rep: RepresentationConfig,
                  sample_dt: float, dim: int = 2) -> Observer:
    """``dim``: coordinates observed and estimated, 2 (xy, the planar model) or 3 (xyz,
    the spatial model's representation: markers seen in 3D)."""
    if cfg.kind == "exact":
        raise ValueError("make_observer: kind 'exact' needs no observer (the plant's state)")
    if dim not in (2, 3):
        raise ValueError(f"make_observer: dim={dim}: 2 (xy) or 3 (xyz)")
    n_caps = sim.cable.n_capsules
    seg = sim.cable.length / n_caps
    span = (n_caps - 1) * seg
    s_m = marker_arc(span, cfg.n_markers)
    s_nodes = np.asarray(rep.node_indices(), np.float64) * seg
    W = arc_matrix(np.concatenate([[0.0], s_m, [span]]), s_nodes, cfg.interpolation)
    # tangents dr/ds in xy: the gripped capsule lies along psi; the clamped one along the
    # straight start cable (+x; a raised clamp shortens its xy projection to cx)
    cx, sz = sim.cable_direction
    # 3D: the same directions with their z, sz (the start cable inclined up to the clamp;
    # the grip turns it about z by psi)
    t_end = jnp.asarray([cx, 0.0, sz][:dim], jnp.float32)
    p, q = frame_schedule(cfg.fps, sample_dt)
    n_per = -(-p // q)  # most frames in one model interval
    T = 1.0 / cfg.fps
    L = cfg.latency_frames

    def measure(key, caps):  # -> (markers [M, D], visible [M]) of one frame
        return _measure(cfg, key, caps, s_m, seg, span)

    def nodes_rel(held, tcp, clamp):
        """TCP-relative nodes [n, D] from (held) markers and the TCP at capture."""
        psi = tcp[3]
        t0 = cx * jnp.stack([jnp.cos(psi), jnp.sin(psi)])
        if dim == 3:
            t0 = jnp.concatenate([t0, jnp.full((1,), sz, t0.dtype)])
        return estimate_nodes(W, held, tcp[:dim], t0, clamp, t_end) - tcp[None, :dim]

    def init(key, caps0, tcp0) -> ObserverState:
        """The start shape at rest, seen whole once (no dropout): before t = 0 the
        estimator holds it; the latency queue holds copies of it."""
        caps0 = jnp.asarray(caps0, jnp.float32)[:, :dim]
        tcp0 = jnp.asarray(tcp0, jnp.float32)
        key, k = jax.random.split(key)
        m, _ = measure(k, caps0)
        rel = nodes_rel(m, tcp0, caps0[-1])
        return ObserverState(key, caps0, tcp0, m, jnp.tile(rel[None], (L, 1, 1)), rel,
                             jnp.zeros_like(rel), caps0[-1], jnp.float32(L * T))

    def frame(st: ObserverState, caps, tcp) -> ObserverState:
        key, k = jax.random.split(st.key)
        m, vis = measure(k, caps)
        held = jnp.where(vis[:, None], m, st.held)
        queue = jnp.concatenate([st.fifo, nodes_rel(held, tcp, st.clamp)[None]], 0)
        pos, vel = alpha_beta(st.pos, st.vel, queue[0], T, cfg.filter_alpha, cfg.filter_beta)
        return st.replace(key=key, held=held, fifo=queue[1:], pos=pos, vel=vel)

    def interval(st: ObserverState, caps, tcp, j) -> ObserverState:
        caps = jnp.asarray(caps, jnp.float32)[:, :dim]
        tcp = jnp.asarray(tcp, jnp.float32)
        j = jnp.asarray(j, jnp.int32)
        first, last = (j * p) // q + 1, ((j + 1) * p) // q  # frames in (j dt, (j+1) dt]
        for f in range(n_per):
            k = first + f
            # where in the interval frame k is taken: the capsules (and the TCP, which the
            # plant moves linearly) between the two plant samples
            tau = ((k * q - j * p).astype(jnp.float32) / p)
            new = frame(st, st.caps + tau * (caps - st.caps), st.tcp + tau * (tcp - st.tcp))
            st = jax.tree_util.tree_map(lambda a, b: jnp.where(k <= last, a, b), new, st)
        # the delivered frame was captured L frames before the last one: (last - L) / fps
        age = ((j + 1) * p - (last - L) * q).astype(jnp.float32) / (q * cfg.fps)
        return st.replace(caps=caps, tcp=tcp, age=age)

    def estimate(st: ObserverState, tcp_now) -> ModelState:
        """Held between frames; ``predict``: extrapolated by the filter's velocity over
        the estimate's age (latency and the time since the frame)."""
        pos = st.pos + st.age * st.vel if cfg.predict else st.pos
        return ModelState(pos, st.vel, jnp.asarray(tcp_now, jnp.float32))

    return Observer(init, interval, estimate, _info(cfg, s_m, s_nodes, p / q, dim))


def _info(cfg: ObservationConfig, s_m, s_nodes, frames_per_step: float, dim: int) -> dict:
    """What control.json says about the camera and the estimator."""
    T = 1.0 / cfg.fps
    return {"kind": cfg.kind, "marker_arc_m": s_m.tolist(), "node_arc_m": s_nodes.tolist(),
            "frame_period_s": T, "frames_per_model_step": frames_per_step,
            "latency_s": cfg.latency_frames * T, "interpolation": cfg.interpolation,
            "filter_alpha": cfg.filter_alpha, "filter_beta": cfg.filter_beta,
            "predict": cfg.predict} | ({"dim": 3} if dim == 3 else {})
