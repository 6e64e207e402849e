"""The paper's representation on hand-computed inputs; the spatial model's (xyz nodes) and
its datasets, planar unchanged."""
import dataclasses

import numpy as np
import pytest

from dlo_jax.config import DatasetConfig, ModelConfig, RepresentationConfig, SimConfig, TrainConfig
from dlo_jax.data.generate import dataset_dir, generate
from dlo_jax.data.representation import model_state
from dlo_jax.sim.model import node_dim
from dlo_jax.data.store import load_dataset
from dlo_jax.model.dynamics import ModelState
from dlo_jax.model.train import load_model, train
from dlo_jax.sim import tcp_path
from tests.conftest import tiny_ds, tiny_sim


# capsules 1 and 3 of 5 as the model's nodes; 3 samples 0.02 s apart
REP, T, N = RepresentationConfig(n_nodes=2, stride=2, offset=1), 3, 5


def _recording():
    """(sample times [T], capsule positions [T, N, 3] spaced 1 cm in x, TCP pose [T, 4]),
    all else zero: each test sets the motion it checks."""
    t = np.arange(T) * 0.02
    pos = np.zeros((T, N, 3))
    pos[:, :, 0] = 0.01 * np.arange(N)
    return t, pos, np.zeros((T, 4))


def test_representation_values():
    t, pos, tcp = _recording()
    pos[:, :, 1] = 0.5 * t[:, None] * np.arange(N)  # node i moves at 0.5 i m/s in y
    tcp[:, 0] = 0.1 * t  # TCP moves at 0.1 m/s in x
    tcp_vel = np.tile([0.1, 0, 0, 0], (T, 1))
    st = model_state(pos, tcp, tcp_vel, REP, 0.02)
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


def test_spatial_state_is_xyz_relative_to_the_tcp():
    t, pos, tcp = _recording()
    pos[:, :, 2] = 0.2 - 0.5 * t[:, None] * np.arange(N)  # node i sinks at 0.5 i m/s
    tcp[:, 2] = 0.15 + 0.1 * t  # the TCP rises at 0.1 m/s
    tcp_vel = np.tile([0, 0, 0.1, 0], (T, 1))
    assert node_dim("planar") == 2 and node_dim("spatial") == 3
    st = model_state(pos, tcp, tcp_vel, REP, 0.02, dim=node_dim("spatial"))
    assert st["pos"].shape == (T, 2, 3) and st["vel"].shape == (T, 2, 3)
    # node 1 (capsule 3) at t = 0.04: x 0.03, z 0.2 - 0.06 - (0.15 + 0.004)
    np.testing.assert_allclose(st["pos"][2, 1], [0.03, 0.0, 0.2 - 0.06 - 0.154], atol=1e-7)
    np.testing.assert_allclose(st["vel"][1:, 0], [[0, 0, -0.5 - 0.1]] * 2, atol=1e-5)
    np.testing.assert_allclose(st["vel"][1:, 1], [[0, 0, -1.5 - 0.1]] * 2, atol=1e-5)
    # the planar state of the same recording is its xy columns
    planar = model_state(pos, tcp, tcp_vel, REP, 0.02)
    np.testing.assert_array_equal(planar["pos"], st["pos"][..., :2])


# dataset directories before 3D nodes and z tracking (computed on the commit before)
HASHES_BEFORE = {
    "planar_target": "tiny-be2d75877e32b1a1",
    "planar_tracking": "tiny-0ee39ee3b74c40d2",
    "spatial_tracking_flat": "tiny-39caafa518e81f73",
    "spatial_target_z": "tiny-f1951306f5c31aea",
    "paper_jax": "paper-54d9f969f515fba8",
}


def _hash_cases(cache):
    sp = dict(model="spatial", backend="mujoco", gravity=9.81)
    tr = dict(protocol="tracking", n_waypoints=4, move_time=0.1)
    return {
        "planar_target": (tiny_sim(backend="mujoco"), tiny_ds(cache)),
        "planar_tracking": (tiny_sim(backend="mujoco"), tiny_ds(cache, **tr)),
        "spatial_tracking_flat": (tiny_sim(**sp), tiny_ds(cache, **tr)),
        "spatial_target_z": (tiny_sim(**sp, clamp_height=0.01),
                             tiny_ds(cache, z_range=(0.14, 0.16))),
        "spatial_tracking_z": (tiny_sim(**sp, clamp_height=0.01),
                               tiny_ds(cache, z_range=(0.14, 0.16), **tr)),
        "paper_jax": (SimConfig(backend="jax"), DatasetConfig(cache_dir=str(cache))),
    }


def test_dataset_hashes_stay_where_the_content_stays():
    """Planar datasets and spatial ones whose TCP never left its height keep their
    directories; a spatial tracking dataset with z targets, whose TCP now follows z, gets
    a new one (its bytes changed)."""
    names = {k: dataset_dir(s, d).name for k, (s, d) in _hash_cases("/c").items()}
    for k, h in HASHES_BEFORE.items():
        assert names[k] == h, k
    assert names["spatial_tracking_z"] != "tiny-be2bda6a71801356"  # the z-frozen data's


@pytest.fixture(scope="module")
def spatial_tracking(tmp_path_factory):
    """A tiny spatial tracking dataset with gravity, a raised clamp and z targets."""
    cache = tmp_path_factory.mktemp("cache")
    sim = tiny_sim(model="spatial", backend="mujoco", gravity=9.81, clamp_height=0.01)
    ds = tiny_ds(cache, protocol="tracking", n_waypoints=4, move_time=0.1, z_range=(0.14, 0.16))
    sim.validate()
    ds.validate(sim)
    return sim, ds, load_dataset(generate(sim, ds, progress=False)["dataset_dir"])


def test_spatial_tracking_dataset_moves_the_tcp_in_z(spatial_tracking):
    sim, ds, data = spatial_tracking
    assert data.manifest["n_trajectories_done"] == ds.n_trajectories
    assert data.manifest["config"]["tcp_z"] == "tracked"
    wp = data.waypoints.astype(np.float64)
    z = data.tcp_pose[..., 2]
    # every sample: the tracking law towards the held waypoint, z included (by hand:
    # one interval moves min(1, 0.02 / 0.1) = 1/5 of the way, the speed limit not hit)
    delta = ds.record_every * sim.timestep
    z1 = 0.15 + (wp[:, 1, 2] - 0.15) * delta / ds.track_time_constant
    np.testing.assert_allclose(z[:, 1], z1, atol=1e-6)
    np.testing.assert_allclose(data.tcp_pose, tcp_path.tracking_knots(wp, ds, sim), atol=1e-6)
    assert np.ptp(z) > 5e-3
    # the gripped capsule follows the TCP in 3D; the clamp's capsule stays on the platform
    np.testing.assert_allclose(data.capsule_pos[:, :, 0], data.tcp_pose[:, :, :3], atol=2e-3)
    np.testing.assert_allclose(data.capsule_pos[:, :, -1, 2], sim.clamp_vertex[1]
                               + 0.5 * sim.cable.length / 6 * sim.cable_direction[1], atol=1e-5)
    st = data.model_state()
    assert st["pos"].shape[-1] == st["vel"].shape[-1] == 3
    idx = ds.representation.node_indices()
    np.testing.assert_allclose(
        st["pos"], data.capsule_pos[:, :, idx] - data.tcp_pose[:, :, None, :3], atol=1e-6)


def test_planar_dataset_state_stays_xy(cache):
    data = load_dataset(generate(tiny_sim(backend="mujoco"), tiny_ds(cache, n_trajectories=4),
                                 progress=False)["dataset_dir"])
    assert data.model_state()["pos"].shape[-1] == 2


def test_a_tiny_model_trains_on_the_spatial_dataset(spatial_tracking, tmp_path):
    sim, ds, data = spatial_tracking
    st = data.model_state()
    mcfg = ModelConfig(kind="mlp", hidden=8, layers=1)  # the biLSTM's D: tests/model
    tcfg = TrainConfig(epochs=2, batch_size=16, lr=3e-3, eval_rollouts=2, eval_horizon=5)
    fig = train(mcfg, tcfg, st, data.sample_dt, tmp_path / "ckpt", tmp_path / "run",
                {"model": dataclasses.asdict(mcfg), "n_nodes": 2, "dt": data.sample_dt},
                progress=False)
    assert np.isfinite(fig["val_loss"])
    m = load_model(fig["checkpoint_dir"])
    assert m.dim == 3 and m.params["net"]["head"]["kernel"].shape == (8, 2 * 3)
    # the normaliser saw the TCP's z move (a real input, not the planar constant)
    assert float(m.params["norm"].tcp_std[2]) > 1e-3
    out = m.rollout(m.params, _state(st, 0), np.moveaxis(st["tcp"][:, 1:6], 1, 0))
    assert out.pos.shape == (5, len(st["pos"]), 2, 3) and np.isfinite(out.pos).all()


def _state(st, t):
    return ModelState(st["pos"][:, t], st["vel"][:, t], st["tcp"][:, t])
