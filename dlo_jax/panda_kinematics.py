"""The Franka Emika Panda's figures and its forward kinematics (numpy or JAX).

Sources (numbers only; our MJCF in ``dlo_jax.sim.panda`` is written from them with
primitive geoms, no file of the sources is copied):

* body offsets, joint ranges, inertials, joint armature / damping, actuator gains and
  force ranges: the MuJoCo Menagerie model ``franka_emika_panda/panda.xml`` (google-deepmind/
  mujoco_menagerie, commit 1b428b08bb26), itself from Franka's published URDF;
* the flange -> TCP offset 0.1034 m: Franka's ``franka_description``
  (``end_effectors/common/franka_hand.xacro``, default ``tcp_xyz="0 0 0.1034"``);
* the joint velocity limits 2.175 / 2.61 rad/s: Franka's datasheet (FCI docs, "Robot and
  interface specifications"), the same in MoveIt's ``panda_moveit_config/config/
  joint_limits.yaml``.

This module imports only ``dlo_jax.rotations`` of the project: the config's reachability rule for a base
placement (``dlo_jax.config``) needs the kinematics, and config sits below the simulator.

Frames: ``link0`` is the base, placed at ``base`` [m] turned by ``yaw`` [rad] about z.
Each link i = 1..7 sits at its parent's ``pos``/``quat`` offset and turns about its own z
by q_i (MuJoCo's body/joint convention). The flange is 0.107 m along link 7's z; the hand
is turned -pi/4 about it. The *grip frame* (the IK's frame, welded to the cable) is the
TCP between the fingertips, 0.1034 m along the hand's z, turned pi about the hand's x: its
z points up and its x along the fingers' closing gap, so at psi the grip frame is the
rotation psi about the world z, exactly the mocap TCP's orientation (``tcp_path.mocap_quat``).
"""
from __future__ import annotations

import functools
import math

import numpy as np

from dlo_jax.rotations import quat_to_mat, rot_z

_H = math.sqrt(0.5)
# (pos [m], quat (w, x, y, z)) of link i in link i-1, i = 1..7; the quats are +-pi/2 about x
LINK_OFFSETS = (
    ((0.0, 0.0, 0.333), (1.0, 0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (_H, -_H, 0.0, 0.0)),
    ((0.0, -0.316, 0.0), (_H, _H, 0.0, 0.0)),
    ((0.0825, 0.0, 0.0), (_H, _H, 0.0, 0.0)),
    ((-0.0825, 0.384, 0.0), (_H, -_H, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), (_H, _H, 0.0, 0.0)),
    ((0.088, 0.0, 0.0), (_H, _H, 0.0, 0.0)),
)
FLANGE_Z = 0.107  # [m] link 7 -> flange
HAND_YAW = -math.pi / 4  # the hand on the flange
TCP_Z = 0.1034  # [m] flange (hand) -> the fingertips' centre, Franka's default EE frame

# [rad] joint ranges (Menagerie; the same as Franka's datasheet)
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
# [rad/s] joint velocity limits (Franka datasheet)
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])

# Inertials per body (Menagerie): mass [kg], com [m], full inertia (ixx iyy izz ixy ixz iyz)
LINK_INERTIALS = (
    (0.629769, (-0.041018, -0.00014, 0.049974),
     (0.00315, 0.00388, 0.004285, 8.2904e-7, 0.00015, 8.2299e-6)),  # link0 (fixed)
    (4.970684, (0.003875, 0.002081, -0.04762),
     (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169)),
    (0.646926, (-0.003141, -0.02872, 0.003495),
     (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704)),
    (3.228604, (0.027518, 0.039252, -0.066502),
     (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805)),
    (3.587895, (-0.05317, 0.104419, 0.027454),
     (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641)),
    (1.225946, (-0.011953, 0.041065, -0.038437),
     (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229)),
    (1.666555, (0.060149, -0.014117, -0.010517),
     (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341)),
    (0.735522, (0.010517, -0.004252, 0.061597),
     (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741)),
)
HAND_INERTIAL = (0.73, (-0.01, 0.0, 0.03), (0.001, 0.0025, 0.0017))  # diaginertia
FINGER_MASS, FINGER_Z = 0.015, 0.0584  # each finger, its body on the hand's z
FINGER_DIAGINERTIA = (2.375e-6, 2.375e-6, 7.5e-7)

ARMATURE = 0.1  # [kg m^2] per joint (Menagerie)
DAMPING = 1.0  # [N m s/rad] per joint (Menagerie)
# position servos tau = kp (q* - q) - kv qdot (Menagerie's gains) and torque limits [N m]
KP = np.array([4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0])
KV = np.array([450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0])
TORQUE_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])

# The default base: 0.37 m behind the TCP's start along -x, on the plane 0.15 m below the
# cable (a table), facing +x. Chosen by a grid search (docs/robot.md): over the box
# x 0..0.35, y +-0.2, z 0.10..0.15, psi +-1, tool down, it keeps the smallest singular
# value of the 6x7 Jacobian >= SIGMA_MIN_BOUND and every joint >= JOINT_MARGIN from its
# limits (the grid's figures: benchmarks/RESULTS.md, Panda through IK); from 0.45 m back the far
# corners are out of reach (the stretched arm's singularity), from 0.30 m on the near
# ones push the joints to their limits.
DEFAULT_BASE = (-0.37, 0.0, 0.0)
DEFAULT_BASE_YAW = 0.0
# A joint configuration near which the box's IK solutions lie (elbow up, wrist over the
# table, joint 7 centred); the IK's posture task pulls the redundant dof towards it.
Q_HOME = np.array([0.0, 0.3, 0.0, -2.2, 0.0, 2.5, math.pi / 4])

# The paper's TCP box in the scene's frame (the dataset's x_range widened to the
# controller's x_bounds lower edge 0; z 0.10-0.15 m) with the tool down, psi in [-1, 1]:
# a base placement must reach all of it.
BOX_X, BOX_Y, BOX_Z, BOX_PSI = (0.0, 0.35), (-0.2, 0.2), (0.10, 0.15), (-1.0, 1.0)
SIGMA_MIN_BOUND = 0.08  # smallest singular value of the grip frame's 6x7 Jacobian
JOINT_MARGIN = 0.1  # [rad] distance of the box's IK solutions from the joint limits
REACH_TOL = 5e-4  # [m] the IK converges to this over the box


_LINK_R = np.stack([quat_to_mat(np.array(q)) for _, q in LINK_OFFSETS])  # [7, 3, 3]
_LINK_P = np.array([p for p, _ in LINK_OFFSETS])  # [7, 3]
# grip frame in link 7: flange, hand yaw, TCP offset, pi about x
_R_GRIP = rot_z(np.array(HAND_YAW)) @ np.diag([1.0, -1.0, -1.0])
_P_GRIP = np.array([0.0, 0.0, FLANGE_Z + TCP_Z])


def base_frame(base, yaw, xp=np):
    """(position [3], rotation [3, 3]) of link0 in the world."""
    return xp.asarray(base, dtype=float), rot_z(xp.asarray(float(yaw)), xp)


def joint_frames(q, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, xp=np):
    """World frames of links 1..7 at joint positions q [..., 7].

    Returns (p [..., 7, 3], R [..., 7, 3, 3]); joint i turns about R[..., i, :, 2] at p[..., i].
    """
    p, R = base_frame(base, yaw, xp)
    p = xp.broadcast_to(p, q.shape[:-1] + (3,))
    R = xp.broadcast_to(R, q.shape[:-1] + (3, 3))
    ps, Rs = [], []
    for i in range(7):
        p = p + xp.einsum("...ij,j->...i", R, xp.asarray(_LINK_P[i]))
        R = R @ xp.asarray(_LINK_R[i]) @ rot_z(q[..., i], xp)
        ps.append(p)
        Rs.append(R)
    return xp.stack(ps, -2), xp.stack(Rs, -3)


def flange_pose(q, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, xp=np):
    """Flange (link 8) position [..., 3] and rotation [..., 3, 3]."""
    p, R = joint_frames(q, base, yaw, xp)
    return p[..., 6, :] + FLANGE_Z * R[..., 6, :, 2], R[..., 6, :, :]


def grip_pose(q, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, xp=np):
    """Grip frame position [..., 3] and rotation [..., 3, 3] (see the module docstring)."""
    p, R = joint_frames(q, base, yaw, xp)
    R7 = R[..., 6, :, :]
    return (p[..., 6, :] + xp.einsum("...ij,j->...i", R7, xp.asarray(_P_GRIP)),
            R7 @ xp.asarray(_R_GRIP))


def grip_jacobian(q, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, xp=np):
    """Geometric Jacobian of the grip frame in world coordinates [..., 6, 7]: rows 0-2 the
    linear velocity [m/rad], rows 3-5 the angular velocity (MuJoCo's mj_jacSite)."""
    p, R = joint_frames(q, base, yaw, xp)
    axes = R[..., :, :, 2]  # [..., 7, 3]
    tip = p[..., 6, :] + xp.einsum("...ij,j->...i", R[..., 6, :, :], xp.asarray(_P_GRIP))
    lin = xp.cross(axes, tip[..., None, :] - p)  # [..., 7, 3]
    return xp.concatenate([xp.swapaxes(lin, -1, -2), xp.swapaxes(axes, -1, -2)], -2)


def tcp_pose(q, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, xp=np):
    """The measured TCP (x, y, z, psi) [..., 4] of the grip frame at q [..., 7]: psi is the
    yaw of its x axis (the gripped capsule's direction towards the clamp)."""
    p, R = grip_pose(q, base, yaw, xp)
    return xp.concatenate([p, xp.arctan2(R[..., 1, 0], R[..., 0, 0])[..., None]], -1)


def target_rotation(psi, xp=np):
    """The tool-down grip orientation at yaw psi [...] -> [..., 3, 3] (rotation about z)."""
    return rot_z(psi, xp)


def rot_log(R, xp=np):
    """Rotation vectors [..., 3] of rotation matrices [..., 3, 3] (angles < pi)."""
    c = xp.clip((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0, -1.0, 1.0)
    a = xp.arccos(c)
    v = xp.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                  R[..., 1, 0] - R[..., 0, 1]], -1)
    s = xp.sin(a)
    # a / (2 sin a) -> 1/2 at a = 0 (series; the branch is never differentiated at 0)
    k = xp.where(a < 1e-6, 0.5 + a * a / 12.0, a / (2.0 * xp.where(a < 1e-6, 1.0, s)))
    return k[..., None] * v


def pose_error(q, target, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, xp=np):
    """World-frame error [..., 6] (position [m], rotation vector [rad]) from the grip
    frame at q [..., 7] to target (x, y, z, psi) [..., 4] with the tool down."""
    p, R = grip_pose(q, base, yaw, xp)
    Rt = target_rotation(target[..., 3], xp)
    return xp.concatenate([target[..., :3] - p, rot_log(Rt @ xp.swapaxes(R, -1, -2), xp)], -1)


def dls_step(q, target, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, dt: float = 0.001,
             damping: float = 1e-4, posture_cost: float = 1e-3, q_home=Q_HOME,
             limit_gain: float = 0.95, speed_limits: bool = True, passes: int = 8, xp=np):
    """One damped-least-squares differential IK step: q [..., 7] -> q + dq.

    dq minimises |J dq - e|^2 + posture_cost^2 |dq - (q_home - q)|^2 + damping |dq|^2
    (e = ``pose_error``, unit weights on m and rad: the same objective as mink's FrameTask
    + PostureTask with these costs and its LM ``damping``) subject to the joint ranges
    (each joint may close ``limit_gain`` of its distance to a limit per step, mink's
    ConfigurationLimit) and, if ``speed_limits``, |dq| <= QD_MAX dt: the box-constrained QP
    mink solves, here by ``passes`` rounds of a primal active set (clamp the joints that
    leave the box, release those the objective pulls back inside, re-solve the free
    ones): exact once the active set settles, which it does in a few rounds.
    """
    J = grip_jacobian(q, base, yaw, xp)
    e = pose_error(q, target, base, yaw, xp)
    lo = limit_gain * (xp.asarray(Q_MIN) - q)
    hi = limit_gain * (xp.asarray(Q_MAX) - q)
    if speed_limits:
        lo = xp.maximum(lo, -xp.asarray(QD_MAX) * dt)
        hi = xp.minimum(hi, xp.asarray(QD_MAX) * dt)
    w2 = posture_cost**2
    H = xp.swapaxes(J, -1, -2) @ J + (w2 + damping) * xp.eye(7)
    g = xp.einsum("...ki,...k->...i", J, e) + w2 * (xp.asarray(q_home) - q)
    eye = xp.eye(7)
    at_lo = xp.zeros(q.shape, dtype=bool)
    at_hi = xp.zeros(q.shape, dtype=bool)
    for _ in range(passes):
        # primal active set on the box: the clamped joints' rows and columns become the
        # identity with their bound as solution, the free ones solve the rest
        fixed = at_lo | at_hi
        free = ~fixed
        bound = xp.where(at_lo, lo, xp.where(at_hi, hi, 0.0))
        Hm = xp.where(free[..., :, None] & free[..., None, :], H, 0.0) + \
            xp.where(fixed[..., :, None], eye, 0.0)
        gm = xp.where(free, g - xp.einsum("...ij,...j->...i", H, bound), bound)
        dq = xp.linalg.solve(Hm, gm[..., None])[..., 0]
        # KKT: a clamped joint stays clamped while the objective pushes it outwards
        push = g - xp.einsum("...ij,...j->...i", H, dq)  # -gradient of the objective
        at_lo = (at_lo & (push < 0)) | (free & (dq < lo))
        at_hi = (at_hi & (push > 0)) | (free & (dq > hi))
    return q + xp.clip(dq, lo, hi)


def solve(q0, target, base=DEFAULT_BASE, yaw=DEFAULT_BASE_YAW, iters: int = 300, xp=np,
          **kw):
    """Iterated ``dls_step``: the pose IK from q0 [..., 7]. Each iteration moves a joint at
    most QD_MAX x 0.05 s (0.11-0.13 rad): full Gauss-Newton steps from far away overshoot."""
    q = q0
    for _ in range(iters):
        q = dls_step(q, target, base, yaw, dt=0.05, xp=xp, **kw)
    return q


def box_poses(n: int = 2) -> np.ndarray:
    """The TCP box as a grid [n^4, 4] of (x, y, z, psi), n points per axis (2: corners)."""
    axes = [np.linspace(*r, n) for r in (BOX_X, BOX_Y, BOX_Z, BOX_PSI)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 4)


@functools.lru_cache(maxsize=32)
def box_figures(base: tuple, yaw: float, n: int = 2) -> dict:
    """IK over ``box_poses(n)`` from Q_HOME: the worst position error [m], rotation error
    [rad], smallest singular value of the 6x7 Jacobian and smallest joint-limit margin [rad]."""
    g = box_poses(n)
    q = solve(np.broadcast_to(Q_HOME, (len(g), 7)).copy(), g, base, yaw)
    e = pose_error(q, g, base, yaw)
    s = np.linalg.svd(grip_jacobian(q, base, yaw), compute_uv=False)[:, -1]
    margin = np.minimum(q - Q_MIN, Q_MAX - q)
    return {"pos_error": float(np.linalg.norm(e[:, :3], axis=-1).max()),
            "rot_error": float(np.linalg.norm(e[:, 3:], axis=-1).max()),
            "sigma_min": float(s.min()), "joint_margin": float(margin.min()),
            "n_poses": len(g)}


def box_problem(base, yaw) -> str | None:
    """Why the box is not reachable from this base placement, or None if it is."""
    f = box_figures(tuple(float(v) for v in base), float(yaw))
    if not (f["pos_error"] <= REACH_TOL and f["rot_error"] <= REACH_TOL):
        return (f"the tool-down IK misses the TCP box (x {BOX_X}, y {BOX_Y}, z {BOX_Z}, psi "
                f"{BOX_PSI}) by {1e3 * f['pos_error']:.1f} mm / {f['rot_error']:.3f} rad")
    if f["sigma_min"] < SIGMA_MIN_BOUND:
        return (f"the arm comes near a singularity over the TCP box (smallest singular value "
                f"{f['sigma_min']:.3f} < {SIGMA_MIN_BOUND})")
    if f["joint_margin"] < JOINT_MARGIN:
        return (f"the box's IK solutions come within {f['joint_margin']:.3f} rad of a joint "
                f"limit (< {JOINT_MARGIN})")
    return None


@functools.lru_cache(maxsize=32)
def home_qpos(base: tuple, yaw: float, start: tuple) -> np.ndarray:
    """The joint positions [7] that put the grip frame exactly at ``start`` (x, y, z, psi):
    the posture-biased solve, then plain Gauss-Newton to machine precision (the scene's
    weld starts satisfied)."""
    t = np.asarray(start, float)
    q = solve(Q_HOME.copy(), t, base, yaw)
    # no posture pull, a tiny damping: J^T J alone is singular (7 joints, 6 rows)
    q = solve(q, t, base, yaw, iters=30, posture_cost=0.0, damping=1e-9)
    q.setflags(write=False)
    return q
