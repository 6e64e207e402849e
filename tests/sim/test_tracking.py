"""The TCP tracking law that the data, the predictor and the plants share."""
import numpy as np
import pytest

from dlo_jax.sim import tracking


def test_tracking_law_limits_speed_and_does_not_overshoot():
    tcp = np.zeros(8)
    u = np.array([1.0, 0.0, 0.0, 3.0])
    nxt = tracking.tcp_next(tcp, u, 0.02, 0.1, 0.4, 1.5)
    np.testing.assert_allclose(nxt[[4, 7]], [0.4, 1.5])
    np.testing.assert_allclose(nxt[[0, 3]], [0.008, 0.03])
    near = tracking.tcp_next(tcp, np.array([0.001, 0, 0, 0]), 0.02, 0.01, 0.4, 1.5)
    assert nxt.shape == (8,) and near[0] == pytest.approx(0.001)  # no overshoot
