"""The Panda: our MJCF against Franka's published DH parameters, reach over the TCP box,
the JAX IK against mink, the arm holding the cable, datasets through the arm."""
from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from dlo_jax.sim import panda, panda_kinematics as pk

# Franka's modified (Craig) DH parameters of the Panda, from Franka's FCI documentation
# ("Robot and interface specifications"): a, d, alpha per joint, then the flange d = 0.107
DH_A = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088]
DH_D = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0]
DH_ALPHA = [0.0, -math.pi / 2, math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2, math.pi / 2]
DH_FLANGE_D = 0.107


def _craig(a, d, alpha, theta):
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array([[ct, -st, 0, a], [st * ca, ct * ca, -sa, -d * sa],
                     [st * sa, ct * sa, ca, d * ca], [0, 0, 0, 1.0]])


def dh_flange(q):
    T = np.eye(4)
    for i in range(7):
        T = T @ _craig(DH_A[i], DH_D[i], DH_ALPHA[i], q[i])
    return T @ _craig(0.0, DH_FLANGE_D, 0.0, 0.0)


def _configs():
    rng = np.random.default_rng(0)
    return [np.zeros(7), np.array([0, 0, 0, -1.57079, 0, 1.57079, -0.7853]), pk.Q_HOME,
            *rng.uniform(pk.Q_MIN, pk.Q_MAX, (4, 7))]


def test_home_flange_from_dh_by_hand():
    """The flange at two poses worked out by hand from the DH table, no code shared.

    q = 0: the arm stands straight, only a7 = 0.088 reaches forward: x = 0.088,
    z = 0.333 + 0.316 + 0.384 - 0.107 = 0.926 (a4 and a5 cancel, the flange points down).
    Franka's ready pose (0, 0, 0, -pi/2, 0, pi/2, pi/4): joint 4 lays the forearm
    horizontal: x = a4 + d5 + a7 = 0.0825 + 0.384 + 0.088 = 0.5545,
    z = d1 + d3 + a4 (a5 = -a4, turned up) - d_flange = 0.333 + 0.316 + 0.0825 - 0.107 = 0.6245.
    """
    model = mujoco.MjModel.from_xml_string(panda.standalone_xml(base=(0, 0, 0), yaw=0.0))
    data = mujoco.MjData(model)
    ready = np.array([0, 0, 0, -math.pi / 2, 0, math.pi / 2, math.pi / 4])
    for q, want in ((np.zeros(7), [0.088, 0.0, 0.926]), (ready, [0.5545, 0.0, 0.6245])):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.body("panda_hand").xpos, want, atol=1e-9)
        np.testing.assert_allclose(dh_flange(q)[:3, 3], want, atol=1e-12)


def test_mjcf_forward_kinematics_equals_franka_dh():
    """The flange of our MJCF (MuJoCo's kinematics) where Franka's DH table puts it, at
    several configurations, < 1e-6 m (and orientation < 1e-9), with the base turned and
    moved."""
    base, yaw = (0.1, -0.2, 0.05), 0.7
    model = mujoco.MjModel.from_xml_string(panda.standalone_xml(base=base, yaw=yaw))
    data = mujoco.MjData(model)
    T_base = np.eye(4)
    T_base[:3, :3] = pk.rot_z(np.array(yaw))
    T_base[:3, 3] = base
    for q in _configs():
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        T = T_base @ dh_flange(q)
        assert np.abs(data.body("panda_hand").xpos - T[:3, 3]).max() < 1e-6
        # the hand is the flange turned by HAND_YAW about its z
        R_flange = data.body("panda_hand").xmat.reshape(3, 3) @ pk.rot_z(np.array(-pk.HAND_YAW))
        assert np.abs(R_flange - T[:3, :3]).max() < 1e-9
        # our numpy kinematics (used by the JAX IK) agree with MuJoCo's
        p, R = pk.grip_pose(q, base, yaw)
        assert np.abs(data.site(panda.GRIP_BODY).xpos - p).max() < 1e-12
        assert np.abs(data.site(panda.GRIP_BODY).xmat.reshape(3, 3) - R).max() < 1e-12
        jp, jr = np.zeros((3, 7)), np.zeros((3, 7))
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, model.site(panda.GRIP_BODY).id)
        assert np.abs(np.vstack([jp, jr]) - pk.grip_jacobian(q, base, yaw)).max() < 1e-12


def test_mjcf_carries_the_published_figures():
    """Masses, joint ranges, servo gains, damping and armature of the compiled model are
    the published ones (Menagerie panda.xml; kv moved into the joint damping)."""
    model = mujoco.MjModel.from_xml_string(panda.standalone_xml())
    # link0 .. link7 (Menagerie) + hand 0.73 + 2 fingers 0.015
    links = [0.629769, 4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522]
    assert model.body_mass.sum() == pytest.approx(sum(links) + 0.73 + 0.03, abs=1e-9)
    np.testing.assert_allclose(model.jnt_range[:, 0], [-2.8973, -1.7628, -2.8973, -3.0718,
                                                       -2.8973, -0.0175, -2.8973])
    np.testing.assert_allclose(model.jnt_range[:, 1], [2.8973, 1.7628, 2.8973, -0.0698,
                                                       2.8973, 3.7525, 2.8973])
    np.testing.assert_allclose(model.actuator_gainprm[:, 0], [4500, 4500, 3500, 3500,
                                                              2000, 2000, 2000])
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], [87] * 4 + [12] * 3)
    np.testing.assert_allclose(model.dof_damping, 1.0 + np.array([450, 450, 350, 350,
                                                                  200, 200, 200]))
    np.testing.assert_allclose(model.dof_armature, 0.1)


def test_gravity_compensated_arm_holds_its_pose():
    """With gravity 9.81 and the servos holding Q_HOME the arm stays put (gravcomp):
    without compensation the 87 / 12 N m servos would sag by kp^-1 x the gravity torque."""
    model = mujoco.MjModel.from_xml_string(panda.standalone_xml(gravity=9.81))
    data = mujoco.MjData(model)
    data.qpos[:] = data.ctrl[:] = pk.Q_HOME
    for _ in range(500):
        mujoco.mj_step(model, data)
    assert np.abs(data.qpos - pk.Q_HOME).max() < 1e-9
    assert np.abs(data.qfrc_gravcomp).max() > 1.0  # the compensation is doing work


def test_default_base_reaches_the_box_without_singularity():
    """A 4 x 3 x 3 x 3 grid over the paper's TCP box (x 0..0.35, y +-0.2, z 0.10..0.15, psi
    +-1, tool down): the IK from Q_HOME converges to < 0.5 mm / 0.5 mrad, the solutions
    stay >= JOINT_MARGIN inside the joint ranges and the smallest singular value of the
    6x7 Jacobian >= SIGMA_MIN_BOUND (measured over a 6x5x3x5 grid: 0.112, 0.249 rad)."""
    axes = [np.linspace(*pk.BOX_X, 4), np.linspace(*pk.BOX_Y, 3), np.linspace(*pk.BOX_Z, 3),
            np.linspace(*pk.BOX_PSI, 3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 4)
    base, yaw = pk.DEFAULT_BASE, pk.DEFAULT_BASE_YAW
    q = pk.solve(np.broadcast_to(pk.Q_HOME, (len(g), 7)).copy(), g, base, yaw)
    e = pk.pose_error(q, g, base, yaw)
    assert np.linalg.norm(e[:, :3], axis=-1).max() < 5e-4
    assert np.linalg.norm(e[:, 3:], axis=-1).max() < 5e-4
    assert (q >= pk.Q_MIN + pk.JOINT_MARGIN).all() and (q <= pk.Q_MAX - pk.JOINT_MARGIN).all()
    s = np.linalg.svd(pk.grip_jacobian(q, base, yaw), compute_uv=False)[:, -1]
    assert s.min() >= pk.SIGMA_MIN_BOUND
    # the errors are true distances: MuJoCo puts the grip site at the targets
    model = mujoco.MjModel.from_xml_string(panda.standalone_xml(base, yaw))
    data = mujoco.MjData(model)
    for qi, ti in zip(q[::7], g[::7]):
        data.qpos[:] = qi
        mujoco.mj_kinematics(model, data)
        assert np.linalg.norm(data.site(panda.GRIP_BODY).xpos - ti[:3]) < 5e-4
        x_axis = data.site(panda.GRIP_BODY).xmat.reshape(3, 3)[:, 0]
        np.testing.assert_allclose(x_axis, [math.cos(ti[3]), math.sin(ti[3]), 0], atol=5e-4)


def test_box_problem_names_unreachable_and_singular_bases():
    assert pk.box_problem(pk.DEFAULT_BASE, pk.DEFAULT_BASE_YAW) is None
    assert "misses the TCP box" in pk.box_problem((-0.7, 0.0, 0.0), 0.0)
    assert pk.box_problem((-0.2, 0.0, 0.0), 0.0) is not None  # too close: joint limits
    assert pk.box_problem((-0.37, 0.0, 0.0), math.pi) is not None  # facing away
