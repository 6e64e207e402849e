"""The Panda: our MJCF against Franka's published DH parameters, reach over the TCP box,
the JAX IK against mink, the arm holding the cable, datasets through the arm."""
from __future__ import annotations

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from dlo_jax import load_dataset
from dlo_jax import panda_kinematics as pk
from dlo_jax.config import (CableConfig, ConfigError, ControllerConfig, DatasetConfig,
                            RepresentationConfig, SimConfig)
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.data.generate import content_configs, dataset_dir, generate
from dlo_jax.eval import closed_loop, render
from dlo_jax.env.plant import ArmMujocoPlant, JaxArmPlant
from dlo_jax.sim import cable_xml, ik, panda, tcp_path, tracking
from dlo_jax.sim.arm_plant import ArmPlant
from dlo_jax.sim.model import arm_qpos_slice, build_model, capsule_centers, chain
from dlo_jax.stages.pipeline import parse
from tests.conftest import ROOT, TINY_OVERRIDES, run_cli
from tests.toys import DT, cfg, rigid_step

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
    the published ones (Menagerie panda.xml)."""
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
    np.testing.assert_allclose(model.actuator_biasprm[:, 2], [-450, -450, -350, -350,
                                                              -200, -200, -200])
    np.testing.assert_allclose(model.dof_damping, 1.0)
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


# ---------------------------------------------------------------------------------- IK


IK_STEPS = 1200  # every IK test runs [IK_STEPS, 2] targets: the jitted scan compiles once


@pytest.fixture(scope="module")
def panda_sim():

    return SimConfig(robot="panda", backend="mujoco", integrator="implicitfast")


@pytest.fixture(scope="module")
def jax_scan(panda_sim):

    return ik.make_jax_ik_scan(panda_sim)


def _tracking_targets(sim, n=2, duration=IK_STEPS * 1e-3):
    """Tracking-protocol TCP targets at every physics step [n, T, 4] (what the plant gets)."""
    ds = DatasetConfig(name="t", protocol="tracking", n_waypoints=4, move_time=duration / 4,
                       duration=duration, n_trajectories=n)
    return tcp_path.step_targets(ds, sim, tcp_path.sample_waypoints(ds, sim, range(n)),
                                 round(duration / sim.timestep))


def _start_q(sim):
    return pk.home_qpos(tuple(sim.robot_base), sim.robot_base_yaw, (0.0, 0.0, sim.tcp_height, 0.0))


def test_jax_ik_equals_mink_on_tracking_targets(panda_sim, jax_scan):
    """The JAX DLS IK (jitted, a batch of 2 in one scan; vmapped) and mink's QP on the same target
    sequences: TCP poses equal to <= 1 mm and 1 mrad (measured 4e-4 mm), and both on the
    target to < 0.1 mm (measured 0.003 mm: the posture task's pull)."""

    sim = panda_sim
    targets = _tracking_targets(sim)
    q0 = _start_q(sim)
    qj = np.asarray(jax_scan(
        np.broadcast_to(q0, (2, 7)).astype(np.float32),
        np.swapaxes(targets, 0, 1).astype(np.float32)), dtype=np.float64)  # [T, 2, 7]
    # the step itself under jax.vmap (one trajectory per lane) is the scan's first step
    q1 = jax.vmap(ik.make_jax_ik(sim))(np.broadcast_to(q0, (2, 7)).astype(np.float32),
                                       targets[:, 0].astype(np.float32))
    np.testing.assert_allclose(np.asarray(q1), qj[0], atol=1e-6)
    solver = ik.MinkIK(sim, q0)
    for b in range(2):
        solver.reset(q0)
        qm = np.stack([solver.step(t) for t in targets[b]])
        pm, Rm = pk.grip_pose(qm, sim.robot_base, sim.robot_base_yaw)
        pj, Rj = pk.grip_pose(qj[:, b], sim.robot_base, sim.robot_base_yaw)
        assert np.linalg.norm(pm - pj, axis=-1).max() < 1e-3
        assert np.linalg.norm(pk.rot_log(Rm @ np.swapaxes(Rj, -1, -2)), axis=-1).max() < 1e-3
        assert np.linalg.norm(pm - targets[b, :, :3], axis=-1).max() < 1e-4
        assert np.linalg.norm(pj - targets[b, :, :3], axis=-1).max() < 1e-4


def test_ik_limits_joint_speeds_and_ranges(panda_sim, jax_scan):
    """Targets jumping across the box saturate the joint speeds: both IKs keep every
    |dq| / dt <= the datasheet's limits and agree to < 1 cm along the way (measured
    7.5 mm, 1.6 mm mean: mink's error is the SE(3) log, ours the world-frame difference,
    which part at 0.3 m errors; a clipped instead of active-set JAX step was 389 mm off).
    A target yaw beyond joint 7's range stops both at 0.95 of the way per step, inside it."""

    sim = panda_sim
    jumps = np.array([[0.3, 0.15, 0.12, 0.8], [0.05, -0.2, 0.15, -1.0],
                      [0.35, -0.1, 0.1, 1.0], [0.0, 0.2, 0.15, -0.5]])
    # batch 0: the jumps; batch 1: a yaw 3.8 rad from the start, beyond joint 7's range
    targets = np.stack([np.repeat(jumps, IK_STEPS // 4, axis=0),
                        np.tile([0.1, 0.0, 0.15, -3.0], (IK_STEPS, 1))])
    q0 = _start_q(sim)
    qj = np.asarray(jax_scan(np.broadcast_to(q0, (2, 7)).astype(np.float32),
                             np.swapaxes(targets, 0, 1).astype(np.float32)), np.float64)
    solver = ik.MinkIK(sim, q0)
    qm = []
    for b in range(2):
        solver.reset(q0)
        qm.append(np.stack([solver.step(t) for t in targets[b]]))
    for q in (qm[0], qj[:, 0]):
        speed = np.abs(np.diff(np.vstack([q0, q]), axis=0)) / sim.timestep
        assert (speed <= pk.QD_MAX * (1 + 1e-4)).all()
        assert speed.max(0)[:4] == pytest.approx(pk.QD_MAX[:4], rel=1e-3)  # they do saturate
    pm, _ = pk.grip_pose(qm[0], sim.robot_base, sim.robot_base_yaw)
    pj, _ = pk.grip_pose(qj[:, 0], sim.robot_base, sim.robot_base_yaw)
    assert np.linalg.norm(pm - pj, axis=-1).max() < 1e-2
    for q in (qm[1], qj[:, 1]):
        assert (q >= pk.Q_MIN - 1e-6).all() and (q <= pk.Q_MAX + 1e-6).all()
        # the grip's yaw turns against joint 7 (the tool points down its -z): q7 -> max
        assert q[-1, 6] == pytest.approx(pk.Q_MAX[6], abs=1e-3)


# ------------------------------------------------------------------------------ config


ARM = {"robot": "panda", "integrator": "implicitfast"}


@pytest.mark.parametrize("override,key", [
    ({"robot": "ur5"}, "sim.robot"),
    ({**ARM, "backend": "mjx"}, "sim.backend"),
    ({**ARM, "robot_base": [-0.8, 0.0, 0.0]}, "sim.robot_base"),  # out of reach
    ({**ARM, "robot_base": [-0.2, 0.0, 0.0]}, "sim.robot_base"),  # too close
    ({**ARM, "robot_base_yaw": 3.0}, "sim.robot_base"),  # facing away
    ({**ARM, "robot_base": [0.0, 0.0]}, "sim.robot_base"),
    ({**ARM, "robot_ik_damping": 1.0}, "sim.robot_ik_damping"),
    ({**ARM, "robot_ik_posture": -1e-3}, "sim.robot_ik_posture"),
    ({**ARM, "tcp_height": 0.3}, "sim.tcp_height"),
    ({**ARM, "robot_servo": "pid"}, "sim.robot_servo"),
])
def test_bad_robot_configs_name_their_key(override, key):

    with pytest.raises(ConfigError, match=rf"^{key}="):
        SimConfig.from_dict(override)


def test_the_arm_chooses_the_integrator_it_needs():
    """The default Euler rings with the servos: from a config the arm gets implicitfast
    (a SimConfig built by hand with Euler is still refused)."""
    assert SimConfig.from_dict({"robot": "panda"}).integrator == "implicitfast"
    assert SimConfig.from_dict({"robot": "panda"}) == SimConfig.from_dict(ARM)
    assert SimConfig.from_dict({}).integrator == "Euler"
    with pytest.raises(ConfigError, match=r"^sim.integrator='Euler': sim.robot=panda needs"):
        SimConfig(robot="panda").validate()


def test_dataset_box_must_lie_in_the_checked_box():

    sim = SimConfig.from_dict(ARM)
    DatasetConfig.from_dict({}, sim)  # the paper's box is inside
    with pytest.raises(ConfigError, match=r"^dataset.psi_range="):
        DatasetConfig.from_dict({"psi_range": [-1.5, 1.5]}, sim)
    DatasetConfig.from_dict({"psi_range": [-1.5, 1.5]}, SimConfig())  # no arm: fine


def test_robot_keys_leave_existing_dataset_hashes_alone():
    """Without an arm the new keys are never hashed, whatever their values (the README's
    small dataset keeps its name); with one, the base placement is part of the hash."""

    small = DatasetConfig(name="small", n_trajectories=64, shard_size=16)
    assert dataset_dir(SimConfig(backend="mujoco"), small).name == "small-8bb0fbd202abf9ba"
    moved = SimConfig(backend="mujoco", robot_base=(-0.4, 0.1, 0.0), robot_base_yaw=0.1)
    assert dataset_dir(moved, small).name == "small-8bb0fbd202abf9ba"
    arm = content_configs(SimConfig(backend="mujoco", **ARM), small)["sim"]
    assert arm["robot"] == "panda" and arm["robot_base"] == list(pk.DEFAULT_BASE)
    # the jax arm plant's servo model is the closed loop's only: never hashed; and data
    # through the arm is C MuJoCo's whatever sim.backend (a control run on the jax plant
    # finds the dataset generated with sim.backend=mujoco)
    assert dataset_dir(SimConfig(backend="mujoco", robot_servo="ideal", **ARM), small) == \
        dataset_dir(SimConfig(backend="mujoco", **ARM), small) == \
        dataset_dir(SimConfig(backend="jax", **ARM), small)
    other = SimConfig(backend="mujoco", robot_base=(-0.36, 0.0, 0.0), **ARM)
    assert dataset_dir(other, small) != dataset_dir(SimConfig(backend="mujoco", **ARM),
                                                    small)


# ------------------------------------------------------------------------ arm + cable


@pytest.mark.parametrize("model,clamp_height", [("planar", 0.0), ("spatial", 0.0),
                                                ("spatial", 0.03)])
def test_scene_starts_with_the_grip_satisfied(model, clamp_height):
    """At the keyframe ``home`` the arm's grip frame is on the TCP's start pose and the
    weld (explicit relpose) has no residual, for both cable models and a raised clamp;
    the cable's joints are at their qpos0 (the straight start)."""

    sim = SimConfig(model=model, robot="panda", backend="mujoco", integrator="implicitfast",
                    clamp_height=clamp_height, cable=CableConfig(n_capsules=8))
    m = build_model(sim)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    assert d.nefc == 6 and np.abs(d.efc_pos).max() < 1e-12
    np.testing.assert_allclose(d.site(panda.GRIP_BODY).xpos, [0.0, 0.0, 0.15], atol=1e-12)
    arm = arm_qpos_slice(m)
    assert arm.start == m.nq - 7
    np.testing.assert_array_equal(d.qpos[:arm.start], m.qpos0[:arm.start])


@pytest.mark.parametrize("model,gravity,damping,max_err,mean_err", [
    ("planar", 0.0, 1.0, 0.035, 0.008),  # the paper cable; measured 25.2 / 4.7 mm
    ("spatial", 9.81, 6.4e-3, 0.02, 0.006),  # lab_cable's damping, sagging; 12.8 / 3.4 mm
])
def test_arm_holds_the_cable_along_a_tracking_path(model, gravity, damping, max_err, mean_err):
    """The Panda moves an 8-capsule cable along 1.2 s of tracking-protocol targets (the
    mocap TCP only shows them: the weld is on the arm's grip frame), then holds the last
    target 0.3 s. Everything stays finite, the gripped capsule stays on the grip frame
    (< 1 mm; measured 0.29 mm), the measured TCP follows the target within the stated
    bounds (the cable's damping loads the wrist up to its 12 N m limit in the fast turns)
    and settles on it (< 2 mm, 0.02 rad)."""

    sim = SimConfig(model=model, robot="panda", backend="mujoco", integrator="implicitfast",
                    gravity=gravity, cable=CableConfig(n_capsules=8, damping=damping))
    plant = ArmPlant(sim)
    weld = plant.model.eq("grip")
    assert plant.model.body(int(weld.obj1id[0])).name == panda.GRIP_BODY
    assert plant.model.body(cable_xml.TCP_BODY).mocapid[0] >= 0  # still there, unconstrained
    ch = chain(sim)
    path = _tracking_targets(sim, n=1, duration=1.2)[0]
    targets = np.vstack([path, np.repeat(path[-1:], 300, axis=0)])
    err, grip = [], []
    for k, t in enumerate(targets):
        plant.step(t)
        tcp = plant.tcp_pose()
        err.append(np.linalg.norm(tcp[:3] - t[:3]))
        if k % 10 == 0:
            grip.append(np.linalg.norm(capsule_centers(plant.qpos[:ch.nq], ch)[0] - tcp[:3]))
    assert np.isfinite(plant.qpos).all()
    err = np.array(err)
    assert max(grip) < 1e-3
    assert err.max() < max_err and err[:len(path)].mean() < mean_err
    assert err[-1] < 2e-3 and abs(plant.tcp_pose()[3] - targets[-1, 3]) < 0.02
    np.testing.assert_allclose(plant.data.mocap_pos[0], targets[-1, :3])


# ---------------------------------------------------------------------------- datasets


def test_dataset_through_the_arm(tmp_path):
    """2 tracking-protocol trajectories of a 10-capsule cable moved by the arm (C MuJoCo):
    the recorded TCP is the arm's measured grip frame: it starts on the start pose, lags
    the protocol's path (by more than the IK's 3 um: the servos and the cable's load) but
    stays near it, carries the gripped capsule (< 1 mm) and its velocity is the backward
    difference of the poses."""

    sim = SimConfig.from_dict({**ARM, "backend": "mujoco", "cable": {"n_capsules": 10}})
    ds = DatasetConfig.from_dict(dict(
        name="arm", protocol="tracking", n_waypoints=3, move_time=0.3, duration=1.0,
        n_trajectories=2, shard_size=1, y_range=[-0.15, 0.15], cache_dir=str(tmp_path),
        representation=dict(n_nodes=3, stride=3, offset=1)), sim)
    fig = generate(sim, ds, progress=False)
    assert fig["n_trajectories"] == 2 and fig["n_rejected"] == 0 and fig["backend"] == "mujoco"
    d = load_dataset(fig["dataset_dir"])
    assert d.capsule_pos.shape == (2, 51, 10, 3) and d.tcp_pose.shape == (2, 51, 4)
    np.testing.assert_allclose(d.tcp_pose[:, 0], [[0.0, 0.0, 0.15, 0.0]] * 2, atol=1e-6)
    prepare, path = tcp_path.make_path(ds, sim)
    t = np.arange(51) * ds.record_every * sim.timestep
    planned, _ = path(t, prepare(tcp_path.sample_waypoints(ds, sim, range(2))))
    lag = np.linalg.norm(d.tcp_pose[..., :3] - planned[..., :3], axis=-1)
    assert 1e-5 < lag.max() < 0.035
    assert np.linalg.norm(d.capsule_pos[:, :, 0] - d.tcp_pose[..., :3], axis=-1).max() < 1e-3
    vel = np.diff(d.tcp_pose.astype(np.float64), axis=1) / 0.02
    np.testing.assert_allclose(d.tcp_vel[:, 1:], vel, atol=2e-4)
    assert (d.tcp_vel[:, 0] == 0).all()


def test_cli_generates_through_the_arm(tmp_path):
    """The main command with sim.robot=panda (the refusals of other backends are config
    errors, tested above; the CLI turns every ConfigError into exit 2, tests/test_main.py)."""

    arm = ["sim.robot=panda", "sim.integrator=implicitfast"]
    run = tmp_path / "run"
    r = run_cli(["+experiment=generate", "dataset=small", *TINY_OVERRIDES, *arm,
                 "dataset.n_trajectories=2", "dataset.shard_size=2",
                 f"dataset.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={run}"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]

    fig = json.loads((run / "generate.json").read_text())
    assert fig["n_trajectories"] == 2 and fig["backend"] == "mujoco"
    man = json.loads((Path(fig["dataset_dir"]) / "manifest.json").read_text())
    assert man["config"]["sim"]["robot"] == "panda"


def test_control_stage_takes_the_arm_and_refuses_what_it_cannot_run():
    """stage=control parses with the arm on C MuJoCo; the camera models (they would see the
    commanded TCP, not the arm's), MJX, the failure modes, the spatial cable and the fitted
    law without the arm are refused naming their keys, before any work."""

    assert parse({"stage": "control", "sim": {**ARM, "backend": "mujoco"}})["sim"].robot == "panda"
    with pytest.raises(ConfigError, match=r"^eval.observation.kind='markers'"):
        parse({"stage": "control", "sim": {**ARM, "backend": "mujoco"},
               "eval": {"observation": {"kind": "markers"}}})
    with pytest.raises(ConfigError, match=r"^sim.backend="):
        parse({"stage": "control", "sim": {**ARM, "backend": "mjx"}})
    # the jax backend with the arm is the closed loop's one-way plant, not a data simulator
    assert parse({"stage": "control", "sim": {**ARM, "backend": "jax"}})["sim"].backend == "jax"
    with pytest.raises(ConfigError, match=r"^sim.backend='jax'"):
        parse({"stage": "generate", "sim": {**ARM, "backend": "jax"}})
    # the failure modes start the bare cable in a settled shape; both arm plants are
    # planar; the fitted TCP law belongs to the arm
    for raw, key in (({"sim": ARM, "eval": {"task": "wrong_start"}}, "eval.task"),
                     ({"sim": {**ARM, "model": "spatial", "backend": "jax"}}, "sim.model"),
                     ({"sim": {**ARM, "model": "spatial", "backend": "mujoco"}}, "sim.model"),
                     ({"controller": {"tcp_law": "panda"}}, "controller.tcp_law")):
        with pytest.raises(ConfigError, match=rf"^{key}="):
            parse({"stage": "control", **raw})


# 6 capsules over 0.3 m with lab_cable's damping: the paper cable's 1 N m s/rad per joint
# saturates the wrist's 12 N m on so few capsules (see the tracking test above)
LOOP_SIM = dict(ARM, backend="mujoco", cable=dict(n_capsules=6, length=0.3, damping=6.4e-3))


def test_closed_loop_through_the_arm_equals_an_independent_arm_run():
    """2 short closed-loop trials (MPPI on a toy rigid model, 8 control steps of 40 ms)
    with the arm as plant: finite and healthy; replaying the trials' actions through the
    ideal tracking law into a fresh ``ArmPlant`` (mocap targets moved linearly inside each
    20 ms interval) gives the same joint positions and measured TCP at every control step
    (< 1e-9; measured 5e-14), the controller saw the measured TCP (not the commanded
    one: they differ by the arm's lag, > 0.01 mm), and the measured TCP follows the
    commanded path within 5 mm at every physics step (measured 2.8 mm)."""

    sim = SimConfig.from_dict(LOOP_SIM)
    rep = RepresentationConfig(n_nodes=2, stride=2, offset=1)
    plant = ArmMujocoPlant(sim, rep, DT)
    c = cfg(n_samples=8, horizon=2, noise_window=8, noise_std=(0.05, 0.05, 0.0, 0.5))
    mp = make_mppi(c, rigid_step, {},
                   Scene(2, DT, sim.tcp_height, (sim.clamp_vertex_x, 0.0), sim.reach))
    start = plant.absolute_nodes(plant.init(1))
    tgt = np.concatenate([start + [0.0, 0.02], start + [0.01, -0.03]]).astype(np.float32)
    n_steps = 8
    tr = closed_loop.run_mujoco_batch(plant, mp, c, DT, n_steps, {},
                                      jax.random.split(jax.random.PRNGKey(0), 2), tgt)
    assert tr["ok"].all() and all(np.isfinite(v).all() for v in tr.values()
                                  if v.dtype.kind == "f")
    track = tracking.law(c, DT, np)
    n_sub, R = round(c.dt / DT), round(DT / sim.timestep)
    follow, lag = [], []
    for b in range(2):
        arm = ArmPlant(sim)
        cmd = np.array([0.0, 0.0, sim.tcp_height, 0, 0, 0, 0, 0])
        for i in range(n_steps):
            for _ in range(n_sub):
                new = track(cmd, tr["action"][b, i])
                for k in range(R):
                    p = cmd[:4] + (new[:4] - cmd[:4]) * (k + 1) / R
                    arm.step(p)
                    follow.append(np.linalg.norm(arm.tcp_pose()[:3] - p[:3]))
                cmd = new
            np.testing.assert_allclose(arm.qpos, tr["qpos"][b, i], atol=1e-9)
            np.testing.assert_allclose(arm.tcp_pose(), tr["tcp"][b, i], atol=1e-9)
            lag.append(np.linalg.norm(tr["tcp"][b, i, :2] - cmd[:2]))
    assert max(follow) < 5e-3 and max(lag) > 1e-5


def _law_targets(c, sim, actions):
    """The closed loop's mocap path [T, 4] for actions [S, 4] each held one control step."""
    track = tracking.law(c, DT, np)
    R, n_sub = round(DT / sim.timestep), round(c.dt / DT)
    cmd = np.array([0.0, 0.0, sim.tcp_height, 0, 0, 0, 0, 0])
    out, states = [], []
    for u in actions:
        for _ in range(n_sub):
            new = track(cmd, u)
            out += [cmd[:4] + (new[:4] - cmd[:4]) * (k + 1) / R for k in range(R)]
            states.append(new)
            cmd = new
    return np.array(out), np.array(states)


def test_one_way_jax_arm_plant_against_the_coupled_c_plant():
    """The batched JAX arm plant (JAX IK + servo model -> grip pose -> planar jax cable
    step; jit, vmap over 2 trials, scan over 16 intervals) on the same mocap paths as the
    coupled C MuJoCo plant (mink -> servos -> mj_step, the cable loading the arm): the
    measured TCP within 1 mm and 0.05 rad, every capsule centre within 6 mm (measured
    0.36 mm, 0.018 rad, 3.5 mm for these 6 capsules; 50 capsules: docs/robot.md), the plant
    healthy; its state is the scene's qpos (cable, then arm)."""

    sim = SimConfig.from_dict(dict(LOOP_SIM, backend="jax"))
    rep = RepresentationConfig(n_nodes=2, stride=2, offset=1)
    c = cfg()
    # sideways moves: pushing the straight cable towards the clamp would buckle it, to
    # either side on differences of a micrometre
    acts = np.array([[[0.002, 0.02, 0.15, -0.1], [0.004, 0.03, 0.15, -0.2]] * 2,
                     [[0.002, -0.02, 0.15, 0.1], [0.004, -0.03, 0.15, 0.2]] * 2])  # [2, 4, 4]
    paths, states = zip(*(_law_targets(c, sim, a) for a in acts))
    plant = JaxArmPlant(sim, rep, DT)

    @jax.jit
    def run(states):  # [2, S, 8] law states -> traces of one vmapped scan
        def one(seq):
            def body(ps, s):
                ps = plant.advance(ps, s)
                return ps, (ps.tcp, ps.theta, ps.ok)
            return jax.lax.scan(body, plant.init(), seq)[1]
        return jax.vmap(one)(states)

    tcp, qpos, ok = (np.asarray(x, np.float64) for x in run(jnp.asarray(np.stack(states),
                                                                     jnp.float32)))
    assert ok.all()
    c_plant, ch = ArmMujocoPlant(SimConfig.from_dict(LOOP_SIM), rep, DT), chain(sim)
    R = round(DT / sim.timestep)
    for b in range(2):
        _, m_tcp, m_qpos = c_plant.run_targets(c_plant.init(1).theta[0], paths[b])
        m_tcp, m_qpos = m_tcp[R - 1::R], m_qpos[R - 1::R]
        assert qpos.shape[-1] == c_plant.nq
        e_tcp = np.linalg.norm(tcp[b, :, :3] - m_tcp[:, :3], axis=-1)
        node = np.linalg.norm(capsule_centers(qpos[b, :, :ch.nq], ch)
                              - capsule_centers(m_qpos[:, :ch.nq], ch), axis=-1)
        assert e_tcp.max() < 1e-3 and np.abs(tcp[b, :, 3] - m_tcp[:, 3]).max() < 0.05
        assert node.max() < 6e-3


# ------------------------------------------------------------------ the fitted TCP law


def test_lagged_law_by_hand_and_the_config_key_selecting_it():
    """``tcp_next_lagged``: lag 1 is the ideal law; lag 0.5 moves half way from the old
    velocity to the law's (by hand: from rest towards u = p + (0.01, 0, 0, 0.02) with
    time constant 0.1 s, v_law = (0.1, 0, 0, 0.2), so v = (0.05, 0, 0, 0.1) and the pose
    advances by 20 ms x v). ``controller.tcp_law=panda`` selects PANDA_FIT for the
    prediction; it refuses law constants other than those it was fitted with."""

    tcp = np.array([0.1, 0.0, 0.15, 0.0, 0, 0, 0, 0])
    u = np.array([0.11, 0.0, 0.15, 0.02])
    ideal = tracking.tcp_next(tcp, u, 0.02, 0.1, 0.4, 1.5)
    np.testing.assert_allclose(tracking.tcp_next_lagged(tcp, u, 0.02, 0.1, 0.4, 1.5, 1.0), ideal)
    half = tracking.tcp_next_lagged(tcp, u, 0.02, 0.1, 0.4, 1.5, 0.5)
    np.testing.assert_allclose(half, [0.101, 0.0, 0.15, 0.002, 0.05, 0, 0, 0.1], atol=1e-12)
    c = ControllerConfig.from_dict({"tcp_law": "panda"})
    f = tracking.prediction_law(c, 0.02)
    p = tracking.PANDA_FIT
    np.testing.assert_allclose(f(tcp, u), tracking.tcp_next_lagged(
        tcp, u, 0.02, p["time_constant"], p["max_speed"], p["max_angular_speed"], p["lag"]))
    np.testing.assert_allclose(tracking.prediction_law(ControllerConfig(), 0.02)(tcp, u), ideal)
    for bad in ({"tcp_law": "ur5"}, {"tcp_law": "panda", "max_speed": 0.3}):
        with pytest.raises(ConfigError, match=r"^controller.tcp_law="):
            ControllerConfig.from_dict(bad)


# ---------------------------------------------------------------------------- video


def test_video_fallback_draws_the_arm(tmp_path):
    """The matplotlib fallback's arm: base, joints 1-7 and grip from above, where MuJoCo
    puts link0-7 and the grip site at the same qpos (< 1e-9 m); and a GIF of 2 frames
    with the arm is written."""

    sim = SimConfig.from_dict(dict(ARM, backend="mujoco", cable={"n_capsules": 6, "length": 0.3}))
    m = build_model(sim)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    d.qpos[arm_qpos_slice(m)] += 0.1
    mujoco.mj_kinematics(m, d)
    want = [d.body(f"panda_link{i}").xpos[:2] for i in range(8)] + [d.site(panda.GRIP_BODY).xpos[:2]]
    got = render.arm_links(d.qpos[arm_qpos_slice(m)].copy(), sim)
    np.testing.assert_allclose(got, want, atol=1e-9)
    q = np.stack([m.key_qpos[0], d.qpos.copy()])[None]  # [1, 2, nq]
    tcp = np.array([[[0.0, 0.0, 0.15, 0.0], [0.01, 0.0, 0.15, 0.0]]])
    names = render._matplotlib_gifs(sim, q, tcp, np.zeros((1, 2, 2)), 0.2, tmp_path, 1)
    assert names == ["trial_000.gif"] and (tmp_path / names[0]).stat().st_size > 1000
