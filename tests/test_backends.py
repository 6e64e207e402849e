"""Agreement is proven: MJX vs C MuJoCo, and the planar model vs the plugin reference."""
import dataclasses

import numpy as np
import pytest

from dlo_jax.config import DatasetConfig, SimConfig
from dlo_jax.sim import tcp_path
from dlo_jax.sim.backends import MjxSimulator, MujocoSimulator, make_simulator
from dlo_jax.sim.model import capsule_centers, chain
from dlo_jax.sim.planar_jax import JaxPlanarSimulator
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


def test_jax_planar_step_agrees_with_c_mujoco_at_full_size():
    """The structured planar step against C MuJoCo: 50 capsules, 5 s, every sample."""
    ds = DatasetConfig(n_trajectories=4, seed=5)
    c = _positions(SimConfig(), ds, np.arange(4), MujocoSimulator)
    j = _positions(SimConfig(), ds, np.arange(4), JaxPlanarSimulator)
    assert np.abs(c - c[:, :1]).max() > 0.05
    assert _max_dev_mm(c, j) < 1.0


def test_jax_step_is_mujocos_step_at_rest_velocity():
    """One step from a bent, loaded state at zero velocity: the same qvel as mj_step."""
    import jax
    import jax.numpy as jnp
    import mujoco

    from dlo_jax.sim.model import build_model
    from dlo_jax.sim.planar_jax import make_step, planar_params

    sim = SimConfig()
    m = build_model(sim)
    d = mujoco.MjData(m)
    th = np.random.default_rng(0).normal(0, 0.02, m.nq)
    tcp = np.array([0.003, -0.002, 0.01])
    d.qpos[:] = th
    d.mocap_pos[0] = [tcp[0], tcp[1], 0.15]
    d.mocap_quat[0] = [np.cos(tcp[2] / 2), 0, 0, np.sin(tcp[2] / 2)]
    mujoco.mj_step(m, d)
    with jax.enable_x64(True):
        _, w = make_step(planar_params(sim))(jnp.asarray(th), jnp.zeros(m.nv), jnp.asarray(tcp))
    np.testing.assert_allclose(np.asarray(w), d.qvel, rtol=1e-7, atol=1e-9 * np.abs(d.qvel).max())


def test_auto_backend_is_mujoco_without_gpu(tmp_path):
    s = make_simulator(tiny_sim(), tiny_ds(tmp_path))
    assert s.backend == "mujoco"


def test_c_threads_do_not_change_results(tmp_path):
    ds = tiny_ds(tmp_path)
    a = _positions(dataclasses.replace(tiny_sim(), n_threads=1), ds, np.arange(5), MujocoSimulator)
    b = _positions(dataclasses.replace(tiny_sim(), n_threads=2), ds, np.arange(5), MujocoSimulator)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("platform,model,want", [
    ("gpu", "planar", "jax"), ("gpu", "spatial", "mujoco"),
    ("cpu", "planar", "mujoco"), ("cpu", "spatial", "mujoco")])
def test_auto_backend_never_picks_mjx(monkeypatch, platform, model, want):
    """MJX disagreed with C over 5 s on an H100 (RESULTS.md): only an explicit choice runs it."""
    import jax

    from dlo_jax.sim.backends import resolve_backend

    monkeypatch.setattr(jax, "default_backend", lambda: platform)
    assert resolve_backend(SimConfig(model=model)) == want
    assert resolve_backend(SimConfig(model=model, backend="mjx")) == "mjx"
