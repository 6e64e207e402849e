"""Our MJCF of the Franka Emika Panda with its hand, generated from the published figures.

The numbers are in ``dlo_jax.panda_kinematics`` with their sources (the MuJoCo
Menagerie's ``franka_emika_panda/panda.xml`` and Franka's datasheet). The geometry is
primitive (capsules along the links, boxes for the hand and fingers), visual only: the
cable scene has contacts disabled, so shapes never act; inertias come from the explicit
``<inertial>`` of each body, never from the geoms.

Differences from the Menagerie model, and why:

* the fingers are fixed (no slide joints, no tendon): the grip is the weld to the cable's
  capsule 0, as the mocap TCP's is without a robot;
* none in the servos (tau = kp (ctrl - q) - kv qdot, limited to 87 / 12 N m, as the
  Menagerie's), but the scene must integrate them with ``implicitfast`` (SimConfig
  checks): Euler takes an actuator's kv explicitly, and kv / armature = 2000-4500 1/s
  rings at the 1 ms step (benchmarks/RESULTS.md, Panda through IK, has a step response
  under both). Moving kv into the joint damping (implicit under Euler) instead would leave it
  out of the torque limit, capping the joints at 87 / 450 = 0.19 rad/s;
* ``gravcomp="1"`` on every moving body: the arm is gravity compensated (as Franka's
  controller does), so the scene's gravity (0 in planar mode) never loads the servos;
* a massless body ``panda_grip`` at the TCP, turned pi about the hand's x (z up): the IK's
  frame and the weld's body (see ``panda_kinematics``).
"""
from __future__ import annotations

import math

import numpy as np

from dlo_jax import panda_kinematics as pk

PREFIX = "panda_"
GRIP_BODY = PREFIX + "grip"
JOINTS = tuple(f"{PREFIX}joint{i}" for i in range(1, 8))
LINK_RADIUS = 0.055  # [m] visual capsules


def _f(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(v))


def _inertial(mass, com, inertia) -> str:
    key = "fullinertia" if len(inertia) == 6 else "diaginertia"
    return f'<inertial mass="{mass!r}" pos="{_f(com)}" {key}="{_f(inertia)}"/>'


def _link_geom(to) -> str:
    """A capsule from the body's origin to its child's (a sphere if they coincide)."""
    to = np.asarray(to, float)
    if np.linalg.norm(to) < 1e-9:
        return f'<geom type="sphere" size="{LINK_RADIUS!r}" rgba="0.9 0.9 0.9 1"/>'
    return (f'<geom type="capsule" fromto="0 0 0 {_f(to)}" size="{LINK_RADIUS!r}" '
            'rgba="0.9 0.9 0.9 1"/>')


def base_quat(yaw: float) -> tuple:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def body_xml(base=pk.DEFAULT_BASE, yaw: float = pk.DEFAULT_BASE_YAW) -> str:
    """The arm's body tree for a ``<worldbody>``: link0 at ``base`` turned ``yaw``."""
    joint_defaults = f'armature="{pk.ARMATURE!r}" axis="0 0 1"'
    xml = (f'<body name="{PREFIX}link0" pos="{_f(base)}" quat="{_f(base_quat(yaw))}">'
           f"{_inertial(*pk.LINK_INERTIALS[0])}{_link_geom(pk.LINK_OFFSETS[0][0])}")
    for i in range(7):
        pos, quat = pk.LINK_OFFSETS[i]
        child = pk.LINK_OFFSETS[i + 1][0] if i < 6 else (0.0, 0.0, pk.FLANGE_Z)
        damping = float(pk.DAMPING)
        xml += (f'<body name="{PREFIX}link{i + 1}" pos="{_f(pos)}" quat="{_f(quat)}" '
                f'gravcomp="1">{_inertial(*pk.LINK_INERTIALS[i + 1])}'
                f'<joint name="{JOINTS[i]}" {joint_defaults} damping="{damping!r}" '
                f'range="{_f([pk.Q_MIN[i], pk.Q_MAX[i]])}"/>{_link_geom(child)}')
    hy = pk.HAND_YAW
    half_gap = 0.006  # [m] fingers closed on the 1 cm cable (visual)
    fingers = "".join(
        f'<body name="{PREFIX}{side}_finger" pos="0 {s * half_gap!r} {pk.FINGER_Z!r}" '
        f'gravcomp="1"><inertial mass="{pk.FINGER_MASS!r}" pos="0 0 0" '
        f'diaginertia="{_f(pk.FINGER_DIAGINERTIA)}"/>'
        f'<geom type="box" size="0.01 0.004 0.027" pos="0 {s * 0.004!r} 0.027" '
        'rgba="0.3 0.3 0.3 1"/></body>'
        for side, s in (("left", 1.0), ("right", -1.0)))
    xml += (f'<body name="{PREFIX}hand" pos="0 0 {pk.FLANGE_Z!r}" '
            f'quat="{_f(base_quat(hy))}" gravcomp="1">{_inertial(*pk.HAND_INERTIAL)}'
            '<geom type="box" size="0.03 0.1 0.03" pos="0 0 0.03" rgba="0.95 0.95 0.95 1"/>'
            f"{fingers}"
            f'<body name="{GRIP_BODY}" pos="0 0 {pk.TCP_Z!r}" quat="0 1 0 0">'
            f'<site name="{GRIP_BODY}" size="0.005"/></body>'
            "</body>")
    return xml + "</body>" * 8


def actuator_xml() -> str:
    """Position servos tau = kp (ctrl - q) - kv qdot on the seven joints, torque-limited."""
    return "<actuator>" + "".join(
        f'<position name="{PREFIX}act{i + 1}" joint="{JOINTS[i]}" kp="{_f(pk.KP[i])}" '
        f'kv="{_f(pk.KV[i])}" '
        f'ctrlrange="{_f([pk.Q_MIN[i], pk.Q_MAX[i]])}" '
        f'forcerange="{_f([-pk.TORQUE_MAX[i], pk.TORQUE_MAX[i]])}"/>'
        for i in range(7)) + "</actuator>"


def standalone_xml(base=pk.DEFAULT_BASE, yaw: float = pk.DEFAULT_BASE_YAW,
                   timestep: float = 0.001, gravity: float = 9.81) -> str:
    """The arm alone (the IK's model on the C MuJoCo path, and the tests')."""
    return (
        '<mujoco model="panda_dlo_jax"><compiler angle="radian" autolimits="true"/>'
        f'<option timestep="{timestep!r}" gravity="0 0 {-gravity!r}" integrator="implicitfast">'
        '<flag contact="disable"/></option>'
        f"<worldbody>{body_xml(base, yaw)}</worldbody>{actuator_xml()}</mujoco>"
    )
