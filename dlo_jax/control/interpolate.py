"""1 kHz setpoints between the controller's targets (the rate the paper sends to the robot).

The controller commands a TCP pose every ``dt`` (0.02 or 0.2 s); a robot's Cartesian
interface wants a setpoint every millisecond. Each new target starts a segment of
n = dt * rate setpoints from the current setpoint to the target, reached at the
segment's last tick (one interval of delay: the target is not known before):

* ``linear``: constant velocity (target - start) / dt over the segment; position is
  continuous, velocity jumps between segments;
* ``cubic``: cubic Hermite from (start, v0) to (target, (target - start) / dt): the
  velocity leaving a target is the mean velocity of the segment that reached it, so
  position and velocity are continuous while the targets keep moving on. v0 is clamped
  per axis (Fritsch-Carlson: zero if the next target lies the other way or is the same,
  at most sqrt(8) x the new segment's mean velocity) so every segment is monotone between
  its start and its target: the setpoint never overshoots a target, and a held target is
  held exactly (at the price of a velocity step where the motion stops or reverses).

``max_velocity [D]`` (per dimension, units / s) limits every tick's step to
max_velocity / rate: a target too far for one interval is then reached later (the next
segment starts where the setpoint got to), never by a faster move. Without that limit,
or within it, the segment ends exactly on the target.

numpy, not JAX: this runs beside the robot, once per control step, a few dozen ticks; a
dispatch to an accelerator would cost more than the arithmetic.
"""
from __future__ import annotations

import math

import numpy as np

from dlo_jax.config import is_number

METHODS = ("linear", "cubic")
MAX_TICKS = 100_000  # setpoints per control interval (100 s at 1 kHz)


def ticks_per_interval(dt: float, rate_hz: float) -> int:
    """n = dt * rate_hz setpoints per control interval; it must be a whole number."""
    if not (is_number(dt) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt={dt!r}: must be a finite number > 0 (s)")
    if not (is_number(rate_hz) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz={rate_hz!r}: must be a finite number > 0")
    if dt * rate_hz > MAX_TICKS:  # one interval's setpoints are allocated at once
        raise ValueError(f"dt={dt!r}, rate_hz={rate_hz!r}: {dt * rate_hz:.0f} setpoints per "
                         f"interval, more than {MAX_TICKS}")
    n = round(dt * rate_hz)
    if n < 1 or abs(dt * rate_hz - n) > 1e-6:
        raise ValueError(f"dt={dt!r}, rate_hz={rate_hz!r}: dt * rate_hz must be a whole "
                         "number of ticks >= 1")
    return n


def interpolate_segment(p0, v0, p1, dt: float, rate_hz: float = 1000.0, method: str = "cubic",
                        max_velocity=None):
    """One control interval of setpoints, a pure function.

    ``p0 [D]``: the setpoint now, ``v0 [D]``: its velocity (cubic only), ``p1 [D]``: the
    new target -> (setpoints ``[n, D]`` at t = dt/n, 2 dt/n, ..., dt; velocity ``[D]`` at
    the segment's end, to pass as the next ``v0``)."""
    if method not in METHODS:
        raise ValueError(f"method={method!r}: allowed: {', '.join(METHODS)}")
    n = ticks_per_interval(dt, rate_hz)
    p0, v0, p1 = (np.asarray(a, np.float64) for a in (p0, v0, p1))
    s = (np.arange(1, n + 1) / n)[:, None]  # [n, 1], s = 1 exactly at the last tick
    d = p1 - p0
    v1 = d / dt
    if method == "linear":
        ref = p0 + d * s
    else:
        # monotone (no overshoot) for a start slope in [0, sqrt(8)] x the mean slope with
        # the end slope at 1 x (Fritsch-Carlson: alpha^2 + beta^2 <= 9)
        v0 = np.where(v0 * d > 0, np.sign(d) * np.minimum(np.abs(v0), np.sqrt(8.0) * np.abs(v1)), 0.0)
        h10, h01, h11 = s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        # written from p0 so that d = 0, v0 = 0 gives p0 exactly (h00 + h01 = 1 only up
        # to round-off)
        ref = p0 + h01 * d + h10 * dt * v0 + h11 * dt * v1
    ref[-1] = p1  # the basis gives p1 at s = 1 up to round-off; make it exact
    if max_velocity is None:
        return ref, v1
    vmax = np.broadcast_to(np.asarray(max_velocity, np.float64), p0.shape)
    if not (np.isfinite(vmax).all() and (vmax > 0).all()):
        raise ValueError(f"max_velocity={np.asarray(max_velocity).tolist()}: must be finite "
                         "numbers > 0")
    lim = vmax / rate_hz
    out, q = np.empty_like(ref), p0
    for k in range(n):  # sequential: each tick's step depends on where the last one got to
        d = ref[k] - q
        # within the limit take the reference itself (q + d need not round to it): the
        # segment then ends exactly on the target
        q = np.where(np.abs(d) <= lim, ref[k], q + np.clip(d, -lim, lim))
        out[k] = q
    if np.array_equal(out[-1], p1):
        return out, v1
    # held back by the limit: leave with the velocity of the last tick
    return out, (out[-1] - (out[-2] if n > 1 else p0)) * rate_hz


def interpolate(targets, dt: float, start=None, rate_hz: float = 1000.0, method: str = "cubic",
                max_velocity=None) -> np.ndarray:
    """Setpoints for a whole sequence of targets ``[T, D]`` (one every ``dt``), from
    ``start [D]`` (default: the first target, at rest) -> ``[T * n, D]``; setpoint
    ``(j + 1) * n - 1`` is target j (when the velocity limit allows)."""
    tg = np.asarray(targets, np.float64)
    if tg.ndim != 2:
        raise ValueError(f"targets: shape {list(tg.shape)}, expected [T, D]")
    p = tg[0] if start is None else np.asarray(start, np.float64)
    v = np.zeros_like(p)
    parts = []
    for target in tg:
        seg, v = interpolate_segment(p, v, target, dt, rate_hz, method, max_velocity)
        parts.append(seg)
        p = seg[-1]
    return np.concatenate(parts, 0)


class TargetInterpolator:
    """The stateful helper for a robot loop: ``reset(pose)`` with the robot's pose, then
    ``push(target) -> [n, D]`` once per control step gives the next ``dt`` of 1 kHz
    setpoints (send them one per millisecond; ``n = dt * rate_hz``)."""

    def __init__(self, dt: float, rate_hz: float = 1000.0, method: str = "cubic",
                 max_velocity=None):
        if method not in METHODS:
            raise ValueError(f"method={method!r}: allowed: {', '.join(METHODS)}")
        self.n = ticks_per_interval(dt, rate_hz)
        self.dt, self.rate_hz, self.method, self.max_velocity = dt, rate_hz, method, max_velocity
        self._p = None

    def reset(self, pose) -> None:
        """The current setpoint ``[D]`` (e.g. the robot's TCP pose), at rest."""
        p = np.asarray(pose, np.float64)
        if p.ndim != 1 or not np.isfinite(p).all():
            raise ValueError(f"pose: shape {list(p.shape)}, expected a finite [D]")
        self._p, self._v = p, np.zeros_like(p)

    def push(self, target) -> np.ndarray:
        if self._p is None:
            raise RuntimeError("TargetInterpolator.push: call reset(pose) first")
        tg = np.asarray(target, np.float64)
        if tg.shape != self._p.shape or not np.isfinite(tg).all():
            raise ValueError(f"target: shape {list(tg.shape)} or non-finite, expected a "
                             f"finite {list(self._p.shape)}")
        seg, self._v = interpolate_segment(self._p, self._v, tg, self.dt, self.rate_hz,
                                           self.method, self.max_velocity)
        self._p = seg[-1]
        return seg

    @property
    def setpoint(self) -> np.ndarray:
        return self._p
