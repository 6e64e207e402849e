"""Agreement is proven: MJX vs C MuJoCo, and the planar model vs the plugin reference."""
import dataclasses

import numpy as np
import pytest

from dlo_jax.config import DatasetConfig, SimConfig
from dlo_jax.sim import tcp_path
from dlo_jax.sim.backends import MjxSimulator, MujocoSimulator, make_simulator
from dlo_jax.sim.model import capsule_centers, chain
from dlo_jax.sim.planar_jax import JaxPlanarSimulator
from dlo_jax.sim.spatial_jax import JaxSpatialSimulator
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


def _moving_state(m, rng, speed, model):
    """A bent cable at a random moving state (joint rates ~ ``speed`` rad/s), the TCP off
    the grip by millimetres: -> (qpos, qvel, tcp pose (x, y, z, psi))."""
    if model == "planar":
        q = rng.normal(0, 0.05, m.nq)
    else:
        q = np.tile([1.0, 0, 0, 0], (m.nv // 3, 1)) + rng.normal(0, 0.03, (m.nv // 3, 4))
        q = (q / np.linalg.norm(q, axis=1, keepdims=True)).ravel()
    w = rng.normal(0, speed, m.nv)
    z = 0.15 + (rng.normal(0, 0.002) if model == "spatial" else 0.0)
    return q, w, np.array([rng.normal(0, 0.003), rng.normal(0, 0.003), z, rng.normal(0, 0.01)])


def _mj_step(m, q, w, tcp):
    import mujoco

    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, w
    d.mocap_pos[0] = tcp[:3]
    d.mocap_quat[0] = [np.cos(tcp[3] / 2), 0, 0, np.sin(tcp[3] / 2)]
    mujoco.mj_step(m, d)
    return d.qpos.copy(), d.qvel.copy()


def test_jax_planar_step_is_mujocos_step_at_moving_states():
    """One step from bent, moving, off-grip states: the same qvel as mj_step to 1e-9
    (with the weld's Jdot qdot; without it the error grew with speed to ~0.1 at 3 rad/s)."""
    import jax
    import jax.numpy as jnp

    from dlo_jax.sim.model import build_model
    from dlo_jax.sim.planar_jax import make_step, planar_params

    sim = SimConfig()
    m = build_model(sim)
    with jax.enable_x64(True):
        step = jax.jit(make_step(planar_params(sim)))
        rng = np.random.default_rng(0)
        for speed in (0.0, 0.1, 1.0, 5.0, 20.0):
            q, w, tcp = _moving_state(m, rng, speed, "planar")
            q_ref, w_ref = _mj_step(m, q, w, tcp)
            q1, w1 = step(jnp.asarray(q), jnp.asarray(w), jnp.asarray(tcp[[0, 1, 3]]))
            assert np.linalg.norm(np.asarray(w1) - w_ref) <= 1e-9 * np.linalg.norm(w_ref)
            np.testing.assert_allclose(np.asarray(q1), q_ref, rtol=0, atol=1e-11)


@pytest.mark.parametrize("n,gravity", [(6, 0.0), (6, 9.81), (16, 9.81)])
def test_jax_spatial_step_is_mujocos_step_at_moving_states(n, gravity):
    """The spatial step (ball chain, cable plugin, weld with Jdot qdot, gravity) against
    mj_step from random moving states, joint rates up to 20 rad/s, the TCP off in x y z psi."""
    import jax
    import jax.numpy as jnp

    from dlo_jax.config import CableConfig
    from dlo_jax.sim.model import build_model
    from dlo_jax.sim.spatial_jax import make_step, spatial_params

    sim = SimConfig(model="spatial", gravity=gravity,
                    cable=CableConfig(n_capsules=n, length=0.01 * n))
    m = build_model(sim)
    with jax.enable_x64(True):
        step = jax.jit(make_step(spatial_params(sim)))
        rng = np.random.default_rng(n)
        for speed in (0.0, 1.0, 5.0, 20.0):
            q, w, tcp = _moving_state(m, rng, speed, "spatial")
            q_ref, w_ref = _mj_step(m, q, w, tcp)
            q1, w1 = step(jnp.asarray(q.reshape(-1, 4)), jnp.asarray(w.reshape(-1, 3)),
                          jnp.asarray(tcp))
            w1 = np.asarray(w1).ravel()
            assert np.linalg.norm(w1 - w_ref) <= 1e-9 * np.linalg.norm(w_ref)
            np.testing.assert_allclose(np.asarray(q1).ravel(), q_ref, rtol=0, atol=1e-11)


def test_jax_planar_step_agrees_on_stress_paths():
    """Fast waypoints, psi reversals, near-folding, the workspace edge: 50 capsules, 5 s,
    every sample, float32 <= 0.5 mm and float64 <= 1e-3 mm (before the weld's velocity
    term: up to 1.1 mm in float32, 0.82 mm in float64)."""
    import jax

    from dlo_jax.sim import tcp_path

    sim = SimConfig()
    ds = tcp_path.stress_dataset(sim)
    wp = np.stack(list(tcp_path.stress_waypoints(sim).values()))
    ch = chain(sim)
    c = capsule_centers(MujocoSimulator(sim, ds).simulate(wp), ch)
    assert np.abs(c - c[:, :1]).max(axis=(1, 2, 3)).min() > 0.15  # each path really moved
    for x64, tol in ((False, 0.5), (True, 1e-3)):
        with jax.enable_x64(x64):
            q = JaxPlanarSimulator(sim, ds).simulate(wp)
        assert q.dtype == (np.float64 if x64 else np.float32)
        assert _max_dev_mm(c, capsule_centers(q.astype(np.float64), ch)) < tol


@pytest.mark.parametrize("n,gravity,clamp_height", [(8, 0.0, 0.0), (8, 9.81, 0.02),
                                                    (20, 9.81, 0.0)])
def test_jax_spatial_agrees_with_c_mujoco_on_3d_paths(n, gravity, clamp_height, tmp_path):
    """The spatial jax step against the C plugin reference at every sample (float32), TCP
    targets moving up and down: a tiny cable for 1 s (level, and from a raised clamp under
    gravity), and a 20-capsule, 0.2 m cable for 3 s sagging under gravity (the full cable
    over 5 s: benchmarks/RESULTS.md and experiments/bench_sim.py --parts agree3d)."""
    from dlo_jax.config import CableConfig

    if n == 20:
        sim = SimConfig(model="spatial", gravity=gravity,
                        cable=CableConfig(n_capsules=n, length=0.2))
        ds = DatasetConfig(n_trajectories=2, seed=7, duration=3.0, x_range=(0.02, 0.14),
                           y_range=(-0.08, 0.08), z_range=(0.13, 0.17))
    else:
        sim = SimConfig(model="spatial", gravity=gravity, clamp_height=clamp_height,
                        cable=CableConfig(n_capsules=n, length=0.01 * n))
        ds = tiny_ds(tmp_path, duration=1.0, move_time=0.8, x_range=(0.005, 0.04),
                     z_range=(0.145, 0.155))
    c = _positions(sim, ds, np.arange(2), MujocoSimulator)
    j = _positions(sim, ds, np.arange(2), JaxSpatialSimulator)
    assert np.abs(c[..., 2] - c[:, :1, :, 2]).max() > (0.02 if n == 20 else 0.002)
    assert _max_dev_mm(c, j) < 0.2


@pytest.mark.parametrize("clamp_height", [0.0, 0.07])
def test_capsule_centers_are_mujocos_geoms(clamp_height):
    """The kinematics every backend's data goes through, against MuJoCo's own geom
    positions, for a level and a raised (platform) clamp: the start is straight, the
    gripped centre at the TCP, the clamped one at clamp_height."""
    import mujoco

    from dlo_jax.sim.model import build_model

    sim = SimConfig(model="spatial", clamp_height=clamp_height)
    m = build_model(sim)
    d = mujoco.MjData(m)
    q = np.tile([1.0, 0, 0, 0], (m.nv // 3, 1)) + np.random.default_rng(0).normal(
        0, 0.05, (m.nv // 3, 4))
    for qpos in (m.qpos0, (q / np.linalg.norm(q, axis=1, keepdims=True)).ravel()):
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] >= m.body("cB_first").id]
        c = capsule_centers(d.qpos.copy(), chain(sim))
        np.testing.assert_allclose(c[::-1], d.geom_xpos[geoms], atol=1e-7)
    c0 = capsule_centers(m.qpos0, chain(sim))
    np.testing.assert_allclose(c0[0], [0, 0, sim.tcp_height], atol=1e-9)
    assert c0[-1, 2] == pytest.approx(sim.tcp_height + clamp_height)


def test_auto_backend_is_mujoco_without_gpu(tmp_path):
    s = make_simulator(tiny_sim(), tiny_ds(tmp_path))
    assert s.backend == "mujoco"


def test_c_threads_do_not_change_results(tmp_path):
    ds = tiny_ds(tmp_path)
    a = _positions(dataclasses.replace(tiny_sim(), n_threads=1), ds, np.arange(5), MujocoSimulator)
    b = _positions(dataclasses.replace(tiny_sim(), n_threads=2), ds, np.arange(5), MujocoSimulator)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("platform,model,want", [
    ("gpu", "planar", "jax"), ("gpu", "spatial", "jax"),
    ("cpu", "planar", "mujoco"), ("cpu", "spatial", "mujoco")])
def test_auto_backend_never_picks_mjx(monkeypatch, platform, model, want):
    """MJX lacks the weld's velocity term and the plugin (RESULTS.md): only asked for by name."""
    import jax

    from dlo_jax.sim.backends import resolve_backend

    monkeypatch.setattr(jax, "default_backend", lambda: platform)
    assert resolve_backend(SimConfig(model=model)) == want
    assert resolve_backend(SimConfig(model=model, backend="mjx")) == "mjx"


def test_dataset_hash_follows_the_jax_step_not_the_c_backend():
    """Data of the corrected jax step never reuses a cache of the old one; C MuJoCo data
    and unset new keys keep their hashes (the small dataset of docs/data.md)."""
    from dlo_jax.data.generate import JAX_STEP_VERSION, content_configs, dataset_dir

    small = DatasetConfig(name="small", n_trajectories=64, shard_size=16)
    assert dataset_dir(SimConfig(backend="mujoco"), small).name == "small-8bb0fbd202abf9ba"
    jx = content_configs(SimConfig(backend="jax"), small)
    assert jx["jax_step"] == JAX_STEP_VERSION["planar"] >= 2
    assert "jax_step" not in content_configs(SimConfig(backend="mujoco"), small)
    g = content_configs(SimConfig(model="spatial", backend="mujoco", gravity=9.81), small)
    assert g["sim"]["gravity"] == 9.81
