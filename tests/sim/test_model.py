"""The cable models: kinematics, the JAX plugin torque, and the grip."""
import mujoco
import numpy as np
import pytest

from dlo_jax.config import CableConfig, SimConfig
from dlo_jax.sim import tcp_path
from dlo_jax.sim.model import build_model, capsule_centers, chain, grip_angle
from tests.conftest import tiny_sim


def _random_state(m, model, rng):
    d = mujoco.MjData(m)
    if model == "spatial":
        q = rng.normal(size=(m.njnt, 4))
        q[:, 0] += 3
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        d.qpos[:] = q.ravel()
    else:
        d.qpos[:] = rng.normal(0, 0.3, m.nq)
    mujoco.mj_forward(m, d)
    return d


@pytest.mark.parametrize("model", ["planar", "spatial"])
def test_capsule_centers_match_mujoco(model):
    sim = tiny_sim(model=model)
    m = build_model(sim)
    d = _random_state(m, model, np.random.default_rng(0))
    ch = chain(sim)
    # geoms are created from the clamp; index 0 of ours is the gripped capsule
    np.testing.assert_allclose(capsule_centers(d.qpos.copy(), ch), d.geom_xpos[::-1], atol=1e-12)
    body = m.nbody - 1  # the gripped capsule is the deepest body in both models
    axis = d.xmat[body].reshape(3, 3)[:, 0] * (1 if model == "planar" else -1)
    assert np.isclose(grip_angle(d.qpos.copy(), ch), np.arctan2(axis[1], axis[0]))


def test_straight_cable_geometry():
    sim = SimConfig()
    p = capsule_centers(build_model(sim).qpos0.copy(), chain(sim))
    np.testing.assert_allclose(p[:, 0], 0.01 * np.arange(50), atol=1e-12)
    np.testing.assert_allclose(p[:, 1:], [[0.0, 0.15]] * 50, atol=1e-12)


def test_jax_plugin_torque_matches_the_c_plugin():
    import jax
    import jax.numpy as jnp

    from dlo_jax.sim.elasticity import cable_qfrc, stiffness

    sim = tiny_sim(model="spatial")
    m = build_model(sim)
    d = _random_state(m, "spatial", np.random.default_rng(1))
    d.qvel[:] = 0  # qfrc_passive is then the plugin's torque alone
    mujoco.mj_forward(m, d)
    with jax.enable_x64(True):
        f = np.asarray(cable_qfrc(jnp.asarray(d.qpos), stiffness(sim)))
    np.testing.assert_allclose(f, d.qfrc_passive, rtol=1e-6, atol=1e-12)
    assert np.abs(f).max() > 1e-3  # a real load, not zeros


def test_planar_hinge_stiffness_is_EI_over_L():
    sim = SimConfig()
    m = build_model(sim)
    EI = 4e6 * np.pi * 0.005**4 / 4
    np.testing.assert_allclose(m.jnt_stiffness, EI / 0.01)
    np.testing.assert_allclose(m.dof_damping, 1.0)


def _max_grip_error_deg(sim, target, T=3.0):
    m = build_model(sim)
    d = mujoco.MjData(m)
    wp = np.array([[[0, 0, 0.15, 0], target]])
    ch = chain(sim)
    worst = 0.0
    for k in range(int(T / sim.timestep)):
        pose, _ = tcp_path.pose_and_velocity((k + 1) * sim.timestep, wp, 2.0)
        d.mocap_pos[0] = pose[0, :3]
        d.mocap_quat[0] = tcp_path.mocap_quat(pose[0, 3])
        mujoco.mj_step(m, d)
        if k % 10 == 9:
            err = grip_angle(d.qpos.copy(), ch) - pose[0, 3]
            worst = max(worst, abs(np.degrees(err)))
    return worst


@pytest.mark.parametrize("model", ["planar", "spatial"])
def test_grip_holds_orientation_under_load(model):
    # the hardest corner of the paper's box: far from the clamp, full rotation
    err = _max_grip_error_deg(SimConfig(model=model), [0.05, 0.2, 0.15, 1.0])
    assert err < 1.0, f"gripped end deviates {err:.2f} deg from psi"


def test_without_armature_the_grip_is_a_pin():
    """Why the armature is there: MuJoCo's weld alone lets the end turn freely."""
    sim = SimConfig(cable=CableConfig(armature=0.0))
    assert _max_grip_error_deg(sim, [0.05, 0.2, 0.15, 1.0]) > 5.0
