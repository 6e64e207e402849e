"""The 1 kHz interpolator of commanded TCP targets: linear, cubic Hermite, the velocity limit."""
from __future__ import annotations

import numpy as np
import pytest


def test_linear_segment_hits_the_target_at_constant_velocity():
    from dlo_jax.control.interpolate import interpolate_segment

    p0, p1 = np.array([0.1, -0.05, 0.15, 0.3]), np.array([0.103, -0.049, 0.15, 0.29])
    seg, v = interpolate_segment(p0, np.zeros(4), p1, 0.02, method="linear")
    assert seg.shape == (20, 4)
    np.testing.assert_array_equal(seg[-1], p1)
    vel = np.diff(np.vstack([p0, seg]), axis=0) * 1000.0
    np.testing.assert_allclose(vel, np.broadcast_to((p1 - p0) / 0.02, vel.shape), atol=1e-9)
    np.testing.assert_allclose(v, (p1 - p0) / 0.02)


def test_cubic_is_velocity_continuous_and_peaks_at_four_thirds_of_the_mean():
    """From rest to d with leaving slope d/dt: p(s) = d (2 s^2 - s^3), whose velocity peaks
    at s = 2/3 with 4/3 d/dt (by hand)."""
    from dlo_jax.control.interpolate import interpolate

    d = 0.004
    tg = np.array([[0.0], [d], [2 * d], [2 * d]])
    sp = interpolate(tg, 0.02, start=np.zeros(1))  # [80, 1]
    assert sp.shape == (80, 1)
    np.testing.assert_array_equal(sp[[19, 39, 59, 79], 0], tg[:, 0])  # exact at every end
    vel = np.diff(np.vstack([[0.0], sp]), axis=0)[:, 0] * 1000.0
    # the first segment starts from the first target (0): at rest throughout
    np.testing.assert_allclose(sp[:20], 0.0)
    peak = vel[20:40].max()
    assert 4 / 3 * d / 0.02 * 0.97 <= peak <= 4 / 3 * d / 0.02 + 1e-9
    assert abs(vel[40] - vel[39]) < 0.05 * d / 0.02  # no velocity jump at a segment end
    np.testing.assert_array_equal(sp[60:, 0], 2 * d)  # a held target: held, no overshoot
    # a reversal: no segment leaves the range between its start and its target
    sp = interpolate(np.array([[0.0], [d], [2 * d], [0.0]]), 0.02)
    assert sp.max() <= 2 * d and sp[60:].min() >= 0.0


def test_velocity_limit_is_never_exceeded_and_the_target_is_reached_later():
    from dlo_jax import TargetInterpolator

    vmax = np.array([0.4, 0.4, 0.4, 1.5])
    it = TargetInterpolator(0.02, 1000.0, "cubic", max_velocity=vmax)
    it.reset([0.0, 0.0, 0.15, 0.0])
    target = np.array([0.05, -0.02, 0.15, 0.2])  # 0.05 m: 125 ms at 0.4 m/s, not 20
    sp = np.vstack([it.push(target) for _ in range(15)])  # 300 ms
    vel = np.diff(np.vstack([[0.0, 0.0, 0.15, 0.0], sp]), axis=0) * 1000.0
    assert (np.abs(vel) <= vmax + 1e-9).all()
    first = np.argmax((sp == target).all(1))
    assert (sp[first:] == target).all() and first + 1 >= 0.05 / 0.4 * 1000  # not before 125 ms
    with pytest.raises(ValueError, match="whole number"):
        TargetInterpolator(0.0205)
    # refused before allocating 1e9 setpoints; a string or bool is not a time
    with pytest.raises(ValueError, match="1000000000 setpoints per interval, more than 100000"):
        TargetInterpolator(1e6)
    with pytest.raises(ValueError, match="setpoints per interval"):  # inf, no OverflowError
        TargetInterpolator(1e306)
    for bad in ("0.02", True):
        with pytest.raises(ValueError, match=f"dt={bad!r}: must be a finite number"):
            TargetInterpolator(bad)
    with pytest.raises(RuntimeError, match="reset"):
        TargetInterpolator(0.02).push(target)
