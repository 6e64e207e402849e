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
* ``tcp_prior(m [M, D], tcp_from, tcp_to, a [M], b [M])`` -> [M, D]: how points on the
  cable move when the TCP moves (gains ``PRIOR_A``, ``PRIOR_B`` along the arc);
  ``kalman_predict`` / ``kalman_update``: the per-marker Kalman filter's two halves
  (state m, r [M, D], covariance P [M, 2, 2]); ``kalman_state_at``: markers -> the
  model's node state [n, D] and velocities.
* ``make_observer(cfg, sim, rep, sample_dt)`` -> ``Observer(init, interval, estimate)``:
  the camera's timing over the plant's model intervals (frames at k / fps, delivered
  ``latency_frames`` frames later; a frame between two plant samples sees the capsules
  interpolated linearly between them), then ``eval.observation.estimator``:

  - ``alpha_beta``: markers -> nodes -> an alpha-beta filter per node; between frames
    the estimate is held (or extrapolated with ``predict``).
  - ``kalman``: a Kalman filter per marker in the world frame whose known input is the
    TCP's motion (``tcp_prior``: the gripped end moves with the TCP, the clamped end not
    at all, the cable in between by gains fitted on simulated motions), fused at each
    frame's capture time; the estimate is predicted from there to now with the TCP's
    motion since (latency compensation and prediction between frames), and the nodes
    are the spline through [TCP now, the predicted markers, clamp].
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import math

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


# ------------------------------------------------------- Kalman filter on the markers

# The TCP prior's gains along the arc, u = s / span: a marker at u moves by
# a(u) dc + b(u) (R(dpsi) - I)(m - c) when the TCP moves by dc and turns by dpsi about
# its point c (a = b = 1: rigidly with the gripper, u = 0; a = b = 0: the clamp, u = 1).
# Least squares of the 20 ms world displacements of points at u = 0.05..0.95 in 8
# closed-loop trials of random goals (``mlp_tracking``, ``controller=hold``, 10 s, the
# paper cable; ``experiments/bench_estimator.py --fit`` prints them again); the ends are
# the exact limits. The U-shape trials and the ``small`` dataset the benchmark also plays
# are not in this fit. (The paper protocol's slower motions give the same a within 0.06
# and a larger b, up to 1.09: a fast turn drags the cable less than a slow one.)
PRIOR_U = np.linspace(0.0, 1.0, 21)
PRIOR_A = np.array([1.0, 0.959, 0.934, 0.892, 0.839, 0.777, 0.712, 0.646, 0.580, 0.515,
                    0.448, 0.384, 0.322, 0.264, 0.211, 0.160, 0.112, 0.069, 0.032, 0.009,
                    0.0])
PRIOR_B = np.array([1.0, 0.846, 0.717, 0.598, 0.492, 0.394, 0.305, 0.224, 0.156, 0.102,
                    0.065, 0.040, 0.026, 0.018, 0.013, 0.010, 0.007, 0.004, 0.002, 0.001,
                    0.0])


def tcp_prior(m, tcp_from, tcp_to, a, b):
    """The world displacement [M, D] of points m [M, D] (D = 2 or 3) when the TCP moves
    from ``tcp_from`` to ``tcp_to`` [>= 4] (x, y, z, psi): ``a [M]`` times the TCP point's
    displacement plus ``b [M]`` times the rotation by dpsi about the TCP's vertical axis.
    Linear in the TCP's motion for a small step; the Kalman filter's known input."""
    D = m.shape[-1]
    c = tcp_from[:D]
    dpsi = tcp_to[3] - tcp_from[3]
    rel = m[:, :2] - c[None, :2]
    cs, sn = jnp.cos(dpsi), jnp.sin(dpsi)
    rot = jnp.stack([cs * rel[:, 0] - sn * rel[:, 1], sn * rel[:, 0] + cs * rel[:, 1]], -1) - rel
    if D == 3:  # a turn about z leaves z
        rot = jnp.concatenate([rot, jnp.zeros_like(rot[:, :1])], -1)
    return a[:, None] * (tcp_to[:D] - c)[None] + b[:, None] * rot


def kalman_predict(m, r, P, prior, tau, accel_std: float, prior_err: float,
                   tau_r: float = float("inf")):
    """One prediction of the per-marker filter over ``tau`` [s] with the TCP prior's
    displacement ``prior [M, D]`` as the known input.

    State per marker and coordinate: position m [M, D] and residual velocity r [M, D]
    (the cable's own motion beyond the prior: lag, swing), covariance P [M, 2, 2]
    shared by the coordinates (isotropic noise). m <- m + prior + tau r; r is a random
    walk driven by white acceleration of std ``accel_std`` [m/s^2 per sqrt(Hz)]; the
    prior is ``prior_err`` x its own size uncertain (a fixed gain per arc position can't
    know the shape's own response). ``tau_r`` [s]: the residual velocity decays with
    this time constant (an Ornstein-Uhlenbeck velocity: a swing beyond the prior does
    not persist; inf: constant velocity), so it moves m by tau_r (1 - exp(-tau / tau_r)) r."""
    phi = jnp.exp(-tau / tau_r) if math.isfinite(tau_r) else jnp.ones_like(jnp.asarray(tau))
    ell = tau_r * (1.0 - phi) if math.isfinite(tau_r) else tau + 0.0 * phi
    m = m + prior + ell * r
    r = phi * r
    F = jnp.stack([jnp.stack([jnp.ones_like(ell), ell]), jnp.stack([jnp.zeros_like(phi), phi])]
                  ).astype(P.dtype)
    q = accel_std**2 * jnp.asarray([[tau**3 / 3, tau**2 / 2], [tau**2 / 2, tau]], P.dtype)
    # the prior's error per coordinate: prior_err x the displacement's size
    qp = (prior_err**2) * jnp.sum(prior**2, -1) / prior.shape[-1]  # [M]
    P = F @ P @ F.T + q + qp[:, None, None] * jnp.asarray([[1.0, 0.0], [0.0, 0.0]], P.dtype)
    return m, r, P


def kalman_update(m, r, P, z, visible, R):
    """Fuse one frame: measured points z [M, D] (``visible [M]``: a missed marker is not
    fused, its prediction stands), measurement variance per coordinate ``R [M]``."""
    S = P[:, 0, 0] + R  # [M] innovation variance
    K = P[:, :, 0] / S[:, None]  # [M, 2] gains (position, residual velocity)
    y = jnp.where(visible[:, None], z - m, 0.0)
    m = m + K[:, 0:1] * y
    r = r + K[:, 1:2] * y
    Pn = P - K[:, :, None] * P[:, None, 0, :]  # (I - K H) P with H = [1, 0]
    P = jnp.where(visible[:, None, None], Pn, P)
    return m, r, P


@struct.dataclass
class KalmanState:
    key: jnp.ndarray
    caps: jnp.ndarray  # [N, D] true capsule positions at the last plant sample
    tcp: jnp.ndarray  # [8] TCP state at the last plant sample
    fifo_z: jnp.ndarray  # [L, M, D] frames captured but not yet delivered (oldest first)
    fifo_vis: jnp.ndarray  # [L, M] their visibility
    fifo_tcp: jnp.ndarray  # [L, 8] the TCP at their capture
    m: jnp.ndarray  # [M, D] filtered world marker positions at the last fused frame's capture
    r: jnp.ndarray  # [M, D] their residual velocities [m/s]
    P: jnp.ndarray  # [M, 2, 2] covariance of (position, residual velocity) per coordinate
    tcp_f: jnp.ndarray  # [8] the TCP at the last fused frame's capture
    clamp: jnp.ndarray  # [D] the clamped capsule's centre (fixed)
    age: jnp.ndarray  # [s] now (the last plant sample) minus the last fused frame's capture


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
    the spatial model's representation: markers seen in 3D). ``cfg.estimator`` picks
    the estimator behind the same camera and the same ``Observer`` interface."""
    if cfg.kind == "exact":
        raise ValueError("make_observer: kind 'exact' needs no observer (the plant's state)")
    if dim not in (2, 3):
        raise ValueError(f"make_observer: dim={dim}: 2 (xy) or 3 (xyz)")
    if cfg.estimator == "kalman":
        return _make_kalman_observer(cfg, sim, rep, sample_dt, dim)
    if cfg.estimator != "alpha_beta":
        raise ValueError(f"make_observer: estimator={cfg.estimator!r}: alpha_beta or kalman")
    return _make_alpha_beta_observer(cfg, sim, rep, sample_dt, dim)


def camera_interval(st, caps, tcp, j, frame, p: int, q: int, L: int, fps: float):
    """The frames of model interval j (those k with j p < k q <= (j + 1) p) applied by
    ``frame(st, caps_k, tcp_k)`` to either observer's state ``st`` (fields caps, tcp: the
    last plant sample), each seeing the capsules and TCP interpolated linearly to its
    capture; -> (st, age [s]: now minus the capture of the last delivered frame)."""
    j = jnp.asarray(j, jnp.int32)
    first, last = (j * p) // q + 1, ((j + 1) * p) // q  # frames in (j dt, (j+1) dt]
    for f in range(-(-p // q)):  # the most frames in one model interval
        k = first + f
        # where in the interval frame k is taken: the capsules (and the TCP, which the
        # plant moves linearly) between the two plant samples
        tau = ((k * q - j * p).astype(jnp.float32) / p)
        new = frame(st, st.caps + tau * (caps - st.caps), st.tcp + tau * (tcp - st.tcp))
        st = jax.tree_util.tree_map(lambda a, b: jnp.where(k <= last, a, b), new, st)
    # the delivered frame was captured L frames before the last one: (last - L) / fps
    return st, ((j + 1) * p - (last - L) * q).astype(jnp.float32) / (q * fps)


def _make_alpha_beta_observer(cfg: ObservationConfig, sim: SimConfig,
                              rep: RepresentationConfig, sample_dt: float,
                              dim: int) -> Observer:
    """``estimator=alpha_beta``: markers -> nodes -> an alpha-beta filter per node."""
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
        st, age = camera_interval(st, caps, tcp, j, frame, p, q, L, cfg.fps)
        return st.replace(caps=caps, tcp=tcp, age=age)

    def estimate(st: ObserverState, tcp_now) -> ModelState:
        """Held between frames; ``predict``: extrapolated by the filter's velocity over
        the estimate's age (latency and the time since the frame)."""
        pos = st.pos + st.age * st.vel if cfg.predict else st.pos
        return ModelState(pos, st.vel, jnp.asarray(tcp_now, jnp.float32))

    return Observer(init, interval, estimate, _info(cfg, s_m, s_nodes, p / q, dim))


class KalmanGeometry(NamedTuple):
    """The Kalman observer's fixed parts (numpy / constants, built once)."""

    seg: float  # [m] capsule spacing along the arc
    span: float  # [m] TCP point to clamp point
    s_m: np.ndarray  # [M] arc of the camera's markers (the truth)
    s_k: np.ndarray  # [M] arc of the estimator's knots (markerless: where they are on average)
    s_nodes: np.ndarray  # [n] arc of the model's nodes
    W: np.ndarray  # [n, M + 4] the spline (arc_matrix)
    a: jnp.ndarray  # [M] the TCP prior's translation gains at the knots
    b: jnp.ndarray  # [M] ... its rotation gains
    R: jnp.ndarray  # [M] measurement variance per coordinate [m^2]
    Pi: jnp.ndarray  # [M, M] projection of the residual velocities on the sine modes
    cx: float  # the clamped end's tangent: xy part
    sz: float  # ... and z
    dim: int


def kalman_geometry(cfg: ObservationConfig, sim: SimConfig, rep: RepresentationConfig,
                    dim: int) -> KalmanGeometry:
    """Knots, spline, prior gains, measurement variances and the modes' projection."""
    n_caps = sim.cable.n_capsules
    seg = sim.cable.length / n_caps
    span = (n_caps - 1) * seg
    s_m = marker_arc(span, cfg.n_markers)  # where the camera's markers are (the truth)
    M = cfg.n_markers
    s_nodes = np.asarray(rep.node_indices(), np.float64) * seg
    R = np.full(M, cfg.noise_std**2)
    s_k = s_m
    if cfg.kind == "markerless":
        # virtual marker j is at a + f_j (span - a - b), a, b ~ U(0, e): on average at
        # e / 2 + f_j (span - e), which the knots use; its slide about that,
        # a (1 - f_j) - b f_j (variance e^2 / 12 ((1 - f)^2 + f^2)), is along the cable:
        # counted in the measurement variance, spread over the D coordinates
        e = cfg.end_offset
        f = (np.arange(M) + 1.0) / (M + 1)
        s_k = e / 2 + f * (span - e)
        R = R + e**2 / 12 * ((1 - f) ** 2 + f**2) / dim
    W = arc_matrix(np.concatenate([[0.0], s_k, [span]]), s_nodes, cfg.interpolation)
    a = jnp.asarray(np.interp(s_k / span, PRIOR_U, PRIOR_A), jnp.float32)
    b = jnp.asarray(np.interp(s_k / span, PRIOR_U, PRIOR_B), jnp.float32)
    if cfg.kalman_prior == "none":  # a constant-velocity filter, blind to the TCP
        a, b = jnp.zeros_like(a), jnp.zeros_like(b)
    # a floor: noise_std = 0 (a perfect camera) must not divide by zero
    R = jnp.asarray(np.maximum(R, 1e-10), jnp.float32)
    # the residual velocity field along the cable, smooth and zero at both known ends:
    # projected after each frame onto its first kalman_modes sine modes sin(k pi u)
    # (least squares over the markers), which averages the frame's noise over the
    # markers instead of keeping 9 independent noisy velocities; 0: not projected
    K = cfg.kalman_modes
    if 0 < K < M:
        Phi = np.sin(np.pi * np.outer(s_k / span, np.arange(1, K + 1)))  # [M, K]
        Pi = jnp.asarray(Phi @ np.linalg.pinv(Phi), jnp.float32)  # [M, M]
    else:
        Pi = jnp.eye(M, dtype=jnp.float32)
    cx, sz = sim.cable_direction
    return KalmanGeometry(seg, span, s_m, s_k, s_nodes, W, a, b, R, Pi, cx, sz, dim)


def _end_tangents(g: KalmanGeometry, psi):
    """The spline's end tangents dr/ds [D]: the gripped capsule along psi, the clamped
    one along the straight start cable (the xy part cx, the z part sz)."""
    t0 = g.cx * jnp.stack([jnp.cos(psi), jnp.sin(psi)])
    if g.dim == 3:
        t0 = jnp.concatenate([t0, jnp.full((1,), g.sz, t0.dtype)])
    return t0, jnp.asarray([g.cx, 0.0, g.sz][:g.dim], jnp.float32)


def kalman_state_at(g: KalmanGeometry, m, r, tcp, clamp) -> ModelState:
    """The model's state from world markers m [M, D], their residual velocities
    r [M, D], the TCP state tcp [8] of the same instant and the clamp point [D]:
    TCP-relative nodes [n, D] by the spline (its ends exact), and their velocities
    [n, D]: the markers' world velocity (the TCP prior's rate at the TCP's own velocity,
    plus r) through the same linear map (the TCP knot moves with the TCP, its tangent
    turns with psi, the clamp rests), less the TCP's velocity."""
    D = g.dim
    t0, t_end = _end_tangents(g, tcp[3])
    pos = estimate_nodes(g.W, m, tcp[:D], t0, clamp, t_end) - tcp[None, :D]
    v_c = tcp[4:4 + D]
    eps = 1e-3  # [s]: the prior is linear in the TCP's motion; its rate by a short step
    tcp_e = tcp.at[:3].add(eps * tcp[4:7]).at[3].add(eps * tcp[7])
    v_m = tcp_prior(m, tcp, tcp_e, g.a, g.b) / eps + r
    dt0 = g.cx * tcp[7] * jnp.stack([-jnp.sin(tcp[3]), jnp.cos(tcp[3])])
    if D == 3:
        dt0 = jnp.concatenate([dt0, jnp.zeros((1,), dt0.dtype)])
    vw = estimate_nodes(g.W, v_m, v_c, dt0, jnp.zeros((D,), m.dtype), jnp.zeros_like(t_end))
    return ModelState(pos, vw - v_c[None], tcp)


def _make_kalman_observer(cfg: ObservationConfig, sim: SimConfig, rep: RepresentationConfig,
                          sample_dt: float, dim: int) -> Observer:
    """``estimator=kalman`` (module docstring): the same camera as ``alpha_beta``, a
    Kalman filter per marker with the TCP's motion as its known input."""
    g = kalman_geometry(cfg, sim, rep, dim)
    M, R, Pi, a, b = cfg.n_markers, g.R, g.Pi, g.a, g.b
    p, q = frame_schedule(cfg.fps, sample_dt)
    T = 1.0 / cfg.fps
    L = cfg.latency_frames
    acc, perr, tau_r = cfg.kalman_accel, cfg.kalman_prior_err, cfg.kalman_tau

    def measure(key, caps):
        return _measure(cfg, key, caps, g.s_m, g.seg, g.span)

    def init(key, caps0, tcp0) -> KalmanState:
        """The resting start seen whole once; the latency queue holds L unseen frames of
        it (the cable rests: they only predict)."""
        caps0 = jnp.asarray(caps0, jnp.float32)[:, :dim]
        tcp0 = jnp.asarray(tcp0, jnp.float32)
        key, k = jax.random.split(key)
        z, _ = measure(k, caps0)
        # the start rests: its residual velocity is ~0 (a prior std of 1 cm/s)
        P0 = jnp.zeros((M, 2, 2), jnp.float32).at[:, 0, 0].set(R).at[:, 1, 1].set(1e-4)
        return KalmanState(key, caps0, tcp0, jnp.tile(z[None], (L, 1, 1)),
                           jnp.zeros((L, M), bool), jnp.tile(tcp0[None], (L, 1)), z,
                           jnp.zeros_like(z), P0, tcp0, caps0[-1], jnp.float32(L * T))

    def fuse(st: KalmanState, z, vis, tcp_c) -> KalmanState:
        """The filter from the last fused capture to this frame's (one period T later,
        the TCP from tcp_f to tcp_c), then this frame's markers."""
        prior = tcp_prior(st.m, st.tcp_f, tcp_c, a, b)
        m, r, P = kalman_predict(st.m, st.r, st.P, prior, T, acc, perr, tau_r)
        m, r, P = kalman_update(m, r, P, z, vis, R)
        return st.replace(m=m, r=Pi @ r, P=P, tcp_f=tcp_c)

    def frame(st: KalmanState, caps, tcp) -> KalmanState:
        key, k = jax.random.split(st.key)
        z, vis = measure(k, caps)
        qz = jnp.concatenate([st.fifo_z, z[None]], 0)
        qv = jnp.concatenate([st.fifo_vis, vis[None]], 0)
        qt = jnp.concatenate([st.fifo_tcp, tcp[None]], 0)
        st = fuse(st, qz[0], qv[0], qt[0])
        return st.replace(key=key, fifo_z=qz[1:], fifo_vis=qv[1:], fifo_tcp=qt[1:])

    def interval(st: KalmanState, caps, tcp, j) -> KalmanState:
        caps = jnp.asarray(caps, jnp.float32)[:, :dim]
        tcp = jnp.asarray(tcp, jnp.float32)
        st, age = camera_interval(st, caps, tcp, j, frame, p, q, L, cfg.fps)
        return st.replace(caps=caps, tcp=tcp, age=age)

    def predicted(st: KalmanState, tcp, age):
        """World markers [M, D] predicted to the instant ``age`` [s] after the last fused
        capture, where the TCP is ``tcp``: moved by the TCP prior and the (decaying)
        residual velocity."""
        ell = tau_r * (1.0 - jnp.exp(-age / tau_r)) if math.isfinite(tau_r) else age
        return st.m + tcp_prior(st.m, st.tcp_f, tcp, a, b) + ell * st.r

    def estimate(st: KalmanState, tcp_now) -> ModelState:
        """``tcp_now`` [8]: the TCP at the last plant sample (the closed loop's call).
        ``kalman_predict``: the filter predicted to now (latency compensation, and
        prediction between frames). Without: the filter at its last fused capture (held).
        The residual velocity enters the velocity undecayed: the cable's own motion at
        the last frames, which the decay only discounts for the position's extrapolation."""
        tcp_now = jnp.asarray(tcp_now, jnp.float32)
        if cfg.kalman_predict:
            out = kalman_state_at(g, predicted(st, tcp_now, st.age), st.r, tcp_now, st.clamp)
        else:
            out = kalman_state_at(g, st.m, st.r, st.tcp_f, st.clamp)
        return out.replace(tcp=tcp_now)

    return Observer(init, interval, estimate, _info(cfg, g.s_m, g.s_nodes, p / q, dim)
                    | {"knot_arc_m": g.s_k.tolist()})


def _info(cfg: ObservationConfig, s_m, s_nodes, frames_per_step: float, dim: int) -> dict:
    """What control.json says about the camera and the estimator."""
    T = 1.0 / cfg.fps
    est = ({"filter_alpha": cfg.filter_alpha, "filter_beta": cfg.filter_beta,
            "predict": cfg.predict} if cfg.estimator == "alpha_beta" else
           {"kalman_accel": cfg.kalman_accel, "kalman_prior_err": cfg.kalman_prior_err,
            "kalman_prior": cfg.kalman_prior, "kalman_predict": cfg.kalman_predict})
    return {"kind": cfg.kind, "marker_arc_m": s_m.tolist(), "node_arc_m": s_nodes.tolist(),
            "frame_period_s": T, "frames_per_model_step": frames_per_step,
            "latency_s": cfg.latency_frames * T, "interpolation": cfg.interpolation,
            "estimator": cfg.estimator, **est} | ({"dim": 3} if dim == 3 else {})


def replay(ob: "Observer", key, caps, tcp):
    """The observer fed recorded motion as the closed loop feeds it: ``caps [B, S, N, 3]``,
    ``tcp [B, S, 8]`` -> the estimate after each of the S - 1 intervals, (pos, vel)
    [B, S - 1, n, D] each (trial b's camera draws from ``split(key, B)[b]``)."""
    def one(k, c, t):
        def body(st, x):
            cj, tj, j = x
            st = ob.interval(st, cj, tj, j)
            e = ob.estimate(st, tj)
            return st, (e.pos, e.vel)

        st = ob.init(k, c[0], t[0])
        return jax.lax.scan(body, st, (c[1:], t[1:], jnp.arange(c.shape[0] - 1)))[1]

    keys = jax.random.split(key, caps.shape[0])
    return jax.jit(jax.vmap(one))(keys, jnp.asarray(caps, jnp.float32), jnp.asarray(tcp))
