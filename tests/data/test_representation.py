"""The paper's representation on hand-computed inputs."""
import numpy as np

from dlo_jax.config import RepresentationConfig
from dlo_jax.data.representation import model_state
from dlo_jax.sim import tcp_path


def test_representation_values():
    rep = RepresentationConfig(n_nodes=2, stride=2, offset=1)  # capsules 1 and 3
    T, N = 3, 5
    t = np.arange(T) * 0.02
    pos = np.zeros((T, N, 3))
    pos[:, :, 0] = 0.01 * np.arange(N)
    pos[:, :, 1] = 0.5 * t[:, None] * np.arange(N)  # node i moves at 0.5 i m/s in y
    tcp = np.zeros((T, 4))
    tcp[:, 0] = 0.1 * t  # TCP moves at 0.1 m/s in x
    tcp_vel = np.tile([0.1, 0, 0, 0], (T, 1))
    st = model_state(pos, tcp, tcp_vel, rep, 0.02)
    assert st["pos"].shape == (T, 2, 2) and st["vel"].shape == (T, 2, 2) and st["tcp"].shape == (T, 8)
    np.testing.assert_allclose(st["pos"][2, 1], [0.03 - 0.004, 0.5 * 0.04 * 3], atol=1e-7)
    np.testing.assert_allclose(st["vel"][0], 0.0)
    np.testing.assert_allclose(st["vel"][1:, 0], [[-0.1, 0.5]] * 2, atol=1e-5)
    np.testing.assert_allclose(st["vel"][1:, 1], [[-0.1, 1.5]] * 2, atol=1e-5)
    np.testing.assert_allclose(st["tcp"][1], [0.002, 0, 0, 0, 0.1, 0, 0, 0], atol=1e-7)


def test_minimum_jerk_path():
    wp = np.array([[[0, 0, 0.15, 0], [0.2, -0.1, 0.15, 0.5]]])
    p0, v0 = tcp_path.pose_and_velocity(0.0, wp, 2.0)
    p1, v1 = tcp_path.pose_and_velocity(1.0, wp, 2.0)
    p2, v2 = tcp_path.pose_and_velocity(3.0, wp, 2.0)
    np.testing.assert_allclose(p0, wp[:, 0])
    np.testing.assert_allclose(v0, 0.0)
    np.testing.assert_allclose(p1, 0.5 * (wp[:, 0] + wp[:, 1]))  # symmetric profile
    np.testing.assert_allclose(v1[0, 0], 1.875 * 0.2 / 2.0)  # peak speed 15/8 d/T
    np.testing.assert_allclose(p2, wp[:, 1])
    np.testing.assert_allclose(v2, 0.0)
    # velocity is the derivative of the pose
    pa, _ = tcp_path.pose_and_velocity(0.7 - 1e-6, wp, 2.0)
    pb, _ = tcp_path.pose_and_velocity(0.7 + 1e-6, wp, 2.0)
    _, va = tcp_path.pose_and_velocity(0.7, wp, 2.0)
    np.testing.assert_allclose((pb - pa) / 2e-6, va, rtol=1e-5)


def test_waypoints_depend_on_seed_and_id_only():
    from dlo_jax.config import DatasetConfig, SimConfig

    ds, sim = DatasetConfig(protocol="waypoints", n_waypoints=3, move_time=1.0), SimConfig()
    a = tcp_path.sample_waypoints(ds, sim, [5, 6, 7])
    b = tcp_path.sample_waypoints(ds, sim, [7])
    np.testing.assert_array_equal(a[2], b[0])
    assert (a[:, 1:, 0] >= 0.05).all() and (a[:, 1:, 0] <= 0.35).all()
    assert (np.abs(a[:, 1:, 3]) <= 1).all() and a.shape == (3, 4, 4)
