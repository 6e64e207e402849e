"""Agreement is proven: MJX vs C MuJoCo, and the planar model vs the plugin reference."""
import dataclasses

import numpy as np
import pytest

from dlo_jax.config import DatasetConfig, SimConfig
from dlo_jax.sim import tcp_path
from dlo_jax.sim.backends import MjxSimulator, MujocoSimulator, make_simulator
from dlo_jax.sim.model import capsule_centers, chain
from tests.conftest import tiny_ds, tiny_sim


def _positions(sim, ds, ids, cls):
    wp = tcp_path.sample_waypoints(ds, sim, ids)
    q = cls(sim, ds).simulate(wp)
    assert q.shape == (len(ids), ds.duration / sim.timestep / ds.record_every + 1, chain(sim).nq)
    return capsule_centers(q.astype(np.float64), chain(sim))


def _max_dev_mm(a, b):
    return 1e3 * np.linalg.norm(a - b, axis=-1).max()


def test_planar_agrees_with_the_spatial_plugin_at_full_size():
    """Paper protocol, 50 capsules, every recorded time of 5 s trajectories."""
    ds = DatasetConfig(n_trajectories=4, seed=3)
    ids = np.arange(4)
    planar = _positions(SimConfig(model="planar"), ds, ids, MujocoSimulator)
    spatial = _positions(SimConfig(model="spatial"), ds, ids, MujocoSimulator)
    assert np.abs(planar - planar[:, :1]).max() > 0.05  # the cable really moved
    assert _max_dev_mm(planar, spatial) < 1.0


@pytest.mark.mjx
@pytest.mark.timeout(900)
@pytest.mark.parametrize("model", ["planar", "spatial"])
def test_mjx_agrees_with_c_mujoco(model, tmp_path):
    sim = tiny_sim(model=model)
    ds = tiny_ds(tmp_path, duration=1.0, move_time=0.8)
    ids = np.arange(3)
    c = _positions(sim, ds, ids, MujocoSimulator)
    mjx = _positions(sim, ds, ids, MjxSimulator)
    assert np.isfinite(mjx).all()
    assert np.abs(c - c[:, :1]).max() > 0.01
    assert _max_dev_mm(c, mjx) < 1.0


def test_auto_backend_is_mujoco_without_gpu(tmp_path):
    s = make_simulator(tiny_sim(), tiny_ds(tmp_path))
    assert s.backend == "mujoco"


def test_c_threads_do_not_change_results(tmp_path):
    ds = tiny_ds(tmp_path)
    a = _positions(dataclasses.replace(tiny_sim(), n_threads=1), ds, np.arange(5), MujocoSimulator)
    b = _positions(dataclasses.replace(tiny_sim(), n_threads=2), ds, np.arange(5), MujocoSimulator)
    np.testing.assert_array_equal(a, b)
