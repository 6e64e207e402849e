"""The paper's failure modes as targets and starts (tiny 6-capsule cable, C MuJoCo):
settled, gripped, in the controller's box, and with the hand-derived properties each
claims: the sign of the bend against the pre-bend, the side of the wrong start's bulge,
the total curvature the grip's psi fixes; and the spatial cable's settled equilibrium under
gravity on a raised clamp (the 3D targets)."""
from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from dlo_jax.config import (CableConfig, ConfigError, ControllerConfig, EvalConfig,
                            RepresentationConfig, SimConfig)
from dlo_jax.env import targets
from dlo_jax.env.plant import JaxPlant, MujocoPlant
from dlo_jax.sim import tcp_path
from dlo_jax.sim.model import build_model, capsule_centers, chain
from tests.conftest import tiny_sim

REP = RepresentationConfig(n_nodes=2, stride=2, offset=1)
SEG = 0.01  # tiny cable: 6 capsules over 0.06 m
# a 6 cm cable: the default 2 cm tolerance would call every shape the start
EV = EvalConfig(success_tol=0.002, u_shape_pose=(0.02, 0.0, 0.3), start_pose=(0.01, 0.0, -0.3),
                large_deformation_pose=(0.03, 0.005, 0.8))


def _prebent(k0):
    return SimConfig(cable=CableConfig(n_capsules=6, length=0.06, rest_curvature=k0))


def _settled_and_gripped(u):
    assert u.remaining_motion_mm <= 0.1 and u.last_second_motion_mm <= 0.1
    assert np.linalg.norm(u.capsules[0, :2] - u.pose[0, :2]) < targets.GRIP_TOL


@pytest.mark.parametrize("k0", [10.0, -10.0])
def test_against_prebend_bends_the_other_way_and_mirrors_the_u(k0):
    """The grip fixes the total curvature: sum(k) * seg = psi of the held pose, so the
    target against a pre-bend k0 has psi of the sign opposite to k0. A uniform pre-bend
    adds only EI k0 x (total turning, fixed by the ends) to the energy, so the
    equilibrium is the straight cable's U, mirrored when psi flips."""
    sim = _prebent(k0)
    st = targets.task_setup(sim, dataclasses.replace(EV, task="against_prebend"), REP)
    _settled_and_gripped(st.target)
    turn = targets.curvature(st.target.qpos, sim).sum() * SEG
    psi = st.target.pose[0, 3]
    assert psi == pytest.approx(-0.3 if k0 > 0 else 0.3)
    assert turn == pytest.approx(psi, abs=np.radians(1.0)) and turn * k0 < 0
    u = targets.u_shape_equilibrium(tiny_sim(), EV, REP).nodes[0]  # straight cable, psi 0.3
    want = u * (np.array([1.0, -1.0]) if k0 > 0 else 1.0)
    np.testing.assert_allclose(st.target.nodes[0], want, atol=1e-5)


def test_against_prebend_needs_a_prebend_and_a_turning_pose():
    with pytest.raises(ConfigError, match=r"^eval\.task=.*rest_curvature"):
        EvalConfig.from_dict({"task": "against_prebend"}, tiny_sim())
    with pytest.raises(ConfigError, match=r"^eval\.u_shape_pose=.*neither"):
        targets.against_prebend(_prebent(10.0), dataclasses.replace(
            EV, task="against_prebend", u_shape_pose=(0.02, 0.004, 0.0)), REP)


def test_wrong_start_bulges_to_the_other_side_and_the_plants_start_there():
    """The start bulges to the side opposite the target's (either given pose or its
    mirror gives the same start); both plants begin in it, at rest."""
    sim = tiny_sim()
    ev = dataclasses.replace(EV, task="wrong_start")
    st = targets.task_setup(sim, ev, REP)
    s, t = st.start, st.target
    _settled_and_gripped(s)
    b_s, b_t = targets.bulge(s.capsules, s.pose[0]), targets.bulge(t.capsules, t.pose[0])
    assert b_t > 1e-3 and b_s < -1e-3  # the U (psi 0.3) to +y, the start (psi -0.3) to -y
    assert (s.nodes[0, :, 1] < 0).all() and (t.nodes[0, :, 1] > 0).all()
    assert targets.curvature(s.qpos, sim).sum() * SEG == pytest.approx(-0.3, abs=np.radians(1.0))
    same_side = targets.task_setup(sim, dataclasses.replace(ev, start_pose=(0.01, 0.0, 0.3)), REP)
    np.testing.assert_allclose(same_side.start.nodes, s.nodes, atol=1e-6)  # its mirror
    start = (s.qpos, s.pose[0])
    jp = JaxPlant(sim, REP, 0.02, start)
    ps = jp.init()
    np.testing.assert_allclose(np.asarray(jp.absolute_nodes(ps)), s.nodes[0], atol=1e-6)
    mp = MujocoPlant(sim, REP, 0.02, start)
    ps = mp.init(1)
    np.testing.assert_allclose(mp.absolute_nodes(ps)[0], s.nodes[0], atol=1e-12)
    hold = np.zeros((1, 5, 8))
    hold[..., :4] = s.pose[0]
    ps = mp.advance(ps, hold)  # 0.1 s holding the start pose
    assert ps.ok.all()
    assert np.abs(mp.absolute_nodes(ps)[0] - s.nodes[0]).max() < 1e-4


def test_large_deformation_moves_farther_than_the_u_or_is_refused():
    sim = tiny_sim()
    ev = dataclasses.replace(EV, task="large_deformation")
    st = targets.task_setup(sim, ev, REP)
    _settled_and_gripped(st.target)
    assert st.info["deformation_m"] > st.info["u_deformation_m"] > 0.01
    k = targets.curvature(st.target.qpos, sim)
    assert k.sum() * SEG == pytest.approx(0.8, abs=np.radians(1.0))  # the pose's psi
    # a 6 cm cable turned 0.8 rad: mean curvature 0.8 / 0.05 m; somewhere at least that
    assert np.abs(k).max() >= 0.8 / 0.05
    with pytest.raises(ConfigError, match=r"^eval\.large_deformation_pose=.*not beyond"):
        targets.task_setup(sim, dataclasses.replace(ev, large_deformation_pose=EV.u_shape_pose),
                           REP)


@pytest.mark.parametrize("kw,key", [
    ({"task": "wrong_start", "start_pose": (0.1, 0.3, 0.0)}, "eval.start_pose"),
    ({"task": "wrong_start", "start_pose": (0.1, 0.0, 1.2)}, "eval.start_pose"),
    ({"task": "large_deformation", "large_deformation_pose": (0.36, 0.1, 1.0)},
     "eval.large_deformation_pose"),
    ({"task": "against_prebend", "u_shape_pose": (0.3, 0.0, 1.0)}, None),
])
def test_task_poses_outside_the_controllers_box_are_refused(kw, key):
    ev = dataclasses.replace(EvalConfig(), **kw)
    if key is None:
        targets.check_task_poses(ev, ControllerConfig(), SimConfig())
        return
    with pytest.raises(ConfigError, match="^" + key.replace(".", r"\.") + "=.*bounds"):
        targets.check_task_poses(ev, ControllerConfig(), SimConfig())


# soft and lightly damped so that gravity bends the 6 cm cable by millimetres and it
# settles in seconds (relaxation d / (EI/L) = 0.5 s)
SIM = SimConfig(model="spatial", gravity=9.81, clamp_height=0.01, backend="mujoco",
                cable=CableConfig(n_capsules=6, length=0.06, damping=0.001, youngs_modulus=4e4,
                                  shear_modulus=1e4))
POSE = (0.02, 0.005, 0.155, 0.3)
CTRL = ControllerConfig(x_bounds=(0.0, 0.04), y_bounds=(-0.02, 0.02), z_bounds=(0.14, 0.17))


@pytest.fixture(scope="module")
def target():
    return targets.spatial_equilibrium(SIM, POSE, REP, CTRL)


def test_the_3d_target_is_at_rest_gripped_and_clamped(target):
    ch = chain(SIM)
    m = build_model(SIM)
    d = mujoco.MjData(m)
    d.qpos[:] = target.qpos
    d.mocap_pos[0], d.mocap_quat[0] = POSE[:3], tcp_path.mocap_quat(POSE[3])
    start = capsule_centers(d.qpos.copy(), ch)
    for _ in range(1000):  # one more second, from rest, in C MuJoCo
        mujoco.mj_step(m, d)
    moved = np.linalg.norm(capsule_centers(d.qpos.copy(), ch) - start, axis=-1).max()
    assert moved < 2 * targets.SETTLE_TOL
    assert target.settle_time_s < targets.MAX_SETTLE_TIME and target.remaining_motion_mm <= 0.1
    np.testing.assert_allclose(target.capsules[0], POSE[:3], atol=1e-3)  # the grip held
    np.testing.assert_allclose(target.capsules[-1], ch.clamp_center, atol=1e-9)  # the platform
    assert target.nodes.shape == (1, 2, 3)
    np.testing.assert_allclose(target.nodes[0], target.capsules[REP.node_indices()], atol=1e-7)
    np.testing.assert_array_equal(target.pose[0], POSE)
    # gravity pulled it below the straight line from the TCP up to the clamp
    line = np.linspace(target.capsules[0], target.capsules[-1], 6)
    assert (target.capsules[1:-1, 2] < line[1:-1, 2] - 2e-3).all()


def test_3d_poses_the_controller_cannot_command_are_refused():
    with pytest.raises(ConfigError,
                       match=r"eval.u_shape_pose.*z=0.18 is outside controller.z_bounds"):
        targets.spatial_equilibrium(SIM, (0.02, 0.0, 0.18, 0.0), REP, CTRL)
    with pytest.raises(ConfigError, match=r"z=0.16 is outside .*held at sim.tcp_height"):
        targets.check_spatial_pose((0.02, 0.0, 0.16, 0.0), ControllerConfig(), SIM)
    with pytest.raises(ConfigError, match="from the clamp; the cable reaches"):
        targets.check_spatial_pose((-0.02, 0.0, 0.15, 0.0), dataclasses.replace(
            CTRL, x_bounds=(-0.05, 0.05)), SIM)
    targets.check_u_pose(EvalConfig.from_dict({"u_shape_pose": list(POSE)}, SIM), CTRL, SIM)


def test_a_3d_target_equal_to_the_start_is_refused():
    straight = capsule_centers(build_model(SIM).qpos0.copy(), chain(SIM))[REP.node_indices()]
    with pytest.raises(ConfigError, match="its equilibrium is the start's"):
        targets.spatial_equilibrium(SIM, (0.0, 0.0, 0.15, 0.0), REP, CTRL, start=straight,
                                    success_tol=0.002)
