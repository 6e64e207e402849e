"""MJCF for the clamped cable held by a TCP.

Frame (both models): the TCP starts at the origin, the cable lies straight along +x at
height ``tcp_height`` (spatial: inclined up to a clamp raised by ``clamp_height``);
capsule 0 is gripped (its centre is the TCP point), capsule ``n-1`` is the clamped one,
centred at ``(n-1) * L`` along the cable with ``L = length / n``.

The chain is rooted at the clamp: the clamped capsule is part of the fixed parent, so
the clamp is exact. The gripped capsule is tied to the mocap body ``tcp`` by a weld,
the only constraint of the model (docs/simulation.md, "The grip": why the weld is stiff).

* ``planar``: hinge joints about z with stiffness E*I/L and damping per joint.
* ``spatial``: MuJoCo's ``<composite type="cable">`` with ball joints and the
  ``mujoco.elasticity.cable`` plugin (bend = E, twist = G). MJX drops the plugin; the
  MJX backend computes the same torque in JAX (``dlo_jax.sim.elasticity``).

With ``sim.robot=panda`` the Panda (``dlo_jax.sim.panda``) stands in the scene after the
cable (so the cable's qpos come first, the arm's 7 after them) and the weld ties its grip
frame, not the mocap body, to the gripped capsule; the mocap ``tcp`` stays as the IK's
target (no constraint acts on it). The arm starts where its grip frame is the mocap's
start pose (the ``home`` keyframe holds that start; qpos0 cannot), so the weld's relative pose is
the one the mocap's would be: given explicitly, since qpos0 = 0 of the arm is elsewhere.
"""
from __future__ import annotations

import math

from dlo_jax.config import SimConfig
from dlo_jax import panda_kinematics
from dlo_jax.sim import panda

TCP_BODY = "tcp"


def segment_length(cfg: SimConfig) -> float:
    return cfg.cable.length / cfg.cable.n_capsules


def bending_stiffness(cfg: SimConfig) -> float:
    """Hinge stiffness E*I/L [Nm/rad] of one joint, I = pi r^4 / 4."""
    c = cfg.cable
    inertia = math.pi * c.radius**4 / 4.0
    return c.youngs_modulus * inertia / segment_length(cfg)


def _option(cfg: SimConfig) -> str:
    s = cfg.solver
    return (
        f'<option timestep="{cfg.timestep!r}" gravity="0 0 {-cfg.gravity!r}" integrator="{cfg.integrator}" '
        f'solver="{s.name}" iterations="{s.iterations}" ls_iterations="{s.ls_iterations}" '
        f'tolerance="{s.tolerance!r}" jacobian="{s.jacobian}">'
        '<flag contact="disable" autoreset="disable"/></option>'
    )


def _weld(cfg: SimConfig, body: str, anchor_x: float, relpose: tuple) -> str:
    """The grip. ``relpose`` (used with an arm): the weld point (``anchor`` on the gripped
    body) in the grip frame and the gripped body's orientation in it, at the start."""
    ref = " ".join(repr(float(v)) for v in cfg.grip_solref)
    imp = " ".join(repr(float(v)) for v in cfg.grip_solimp)
    if cfg.robot == "none":
        # relpose left at its default: the weld holds the relative pose of qpos0 (straight
        # cable, TCP at the origin), so it starts satisfied exactly.
        return (
            f'<equality><weld name="grip" body1="{TCP_BODY}" body2="{body}" '
            f'anchor="{anchor_x!r} 0 0" solref="{ref}" solimp="{imp}"/></equality>'
        )
    rel = " ".join(repr(float(v)) for v in relpose)
    return (
        f'<equality><weld name="grip" body1="{panda.GRIP_BODY}" body2="{body}" '
        f'anchor="{anchor_x!r} 0 0" relpose="{rel}" solref="{ref}" solimp="{imp}"/>'
        "</equality>"
    )


def arm_home(cfg: SimConfig):
    """The arm's joint positions [7] with the grip frame on the TCP's start pose."""
    return panda_kinematics.home_qpos(tuple(cfg.robot_base), float(cfg.robot_base_yaw),
                                      (0.0, 0.0, cfg.tcp_height, 0.0))


def _robot(cfg: SimConfig, cable_qpos0: list) -> tuple[str, str]:
    """(worldbody part, actuator and keyframe part) of the arm, empty without one."""
    if cfg.robot == "none":
        return "", ""
    home = [float(v) for v in arm_home(cfg)]
    q = " ".join(repr(v) for v in list(cable_qpos0) + home)
    key = (f'<keyframe><key name="home" qpos="{q}" '
           f'ctrl="{" ".join(repr(v) for v in home)}"/></keyframe>')
    return panda.body_xml(cfg.robot_base, cfg.robot_base_yaw), panda.actuator_xml() + key


def planar_xml(cfg: SimConfig) -> str:
    """Hinge chain about z: exact for motion in the xy-plane, nv = n_capsules - 1."""
    c = cfg.cable
    n, seg = c.n_capsules, segment_length(cfg)
    half = seg / 2.0
    k = bending_stiffness(cfg)
    rest = c.rest_curvature * seg  # rest angle of each joint (0: straight)
    geom = (
        f'<geom type="capsule" fromto="{-half!r} 0 0 {half!r} 0 0" size="{c.radius!r}" '
        f'density="{c.density!r}"/>'
    )
    # body i has its origin at its capsule's centre; its hinge sits on the vertex it
    # shares with capsule i+1 (towards the clamp, its parent).
    body = f'<body name="c{n - 1}" pos="{(n - 1) * seg!r} 0 {cfg.tcp_height!r}">{geom}'
    close = "</body>"
    for i in range(n - 2, -1, -1):
        body += (
            f'<body name="c{i}" pos="{-seg!r} 0 0">'
            f'<joint name="j{i}" type="hinge" axis="0 0 1" pos="{half!r} 0 0" '
            f'stiffness="{k!r}" springref="{rest!r}" damping="{c.damping!r}" '
            f'armature="{c.armature!r}"/>{geom}'
        )
        close += "</body>"
    arm, actuators = _robot(cfg, [0.0] * (n - 1))
    return (
        '<mujoco model="dlo_planar">'
        '<compiler angle="radian" autolimits="true"/>'
        f"{_option(cfg)}"
        "<worldbody>"
        f'<body name="{TCP_BODY}" mocap="true" pos="0 0 {cfg.tcp_height!r}"/>'
        f"{body}{close}{arm}"
        "</worldbody>"
        f"{_weld(cfg, 'c0', 0.0, (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))}"
        f"{actuators}"
        "</mujoco>"
    )


def spatial_xml(cfg: SimConfig) -> str:
    """Ball-joint chain with the cable plugin (the C MuJoCo reference), nv = 3(n-1)."""
    c = cfg.cable
    n, seg = c.n_capsules, segment_length(cfg)
    cx, cz = cfg.cable_direction
    end = (n - 0.5) * seg  # the clamped capsule's outer end, along the start cable
    # The composite lays its vertices along its local +x from the parent's origin; the
    # parent is turned by pi about z (and tilted down by the clamp's height) so the cable
    # runs from the clamp towards the TCP. Its last body B_last is the gripped capsule,
    # with its origin at the capsule's inner vertex: the capsule centre is half a segment
    # further along the local x axis.
    q = clamp_quat(cfg)
    arm, actuators = _robot(cfg, [1.0, 0.0, 0.0, 0.0] * (n - 1))  # identity balls
    # the weld's point (the anchor on B_last: the gripped capsule's centre) sits at the
    # grip frame's origin; B_last is turned as the clamp body (the composite's bodies keep
    # their parent's frame in the straight start)
    relpose = (0.0, 0.0, 0.0) + tuple(q)
    return (
        '<mujoco model="dlo_spatial">'
        '<compiler angle="radian" autolimits="true"/>'
        '<extension><plugin plugin="mujoco.elasticity.cable"/></extension>'
        f"{_option(cfg)}"
        "<worldbody>"
        f'<body name="{TCP_BODY}" mocap="true" pos="0 0 {cfg.tcp_height!r}"/>'
        f'<body name="clamp" pos="{end * cx!r} 0 {cfg.tcp_height + end * cz!r}" '
        f'quat="{q[0]!r} {q[1]!r} {q[2]!r} {q[3]!r}">'
        f'<composite type="cable" prefix="c" curve="s" count="{n + 1} 1 1" '
        f'size="{c.length!r}" initial="none">'
        '<plugin plugin="mujoco.elasticity.cable">'
        f'<config key="twist" value="{c.shear_modulus!r}"/>'
        f'<config key="bend" value="{c.youngs_modulus!r}"/>'
        '<config key="vmax" value="0"/></plugin>'
        f'<joint kind="main" damping="{c.damping!r}" armature="{c.armature!r}"/>'
        f'<geom type="capsule" size="{c.radius!r}" density="{c.density!r}"/>'
        f"</composite></body>{arm}"
        "</worldbody>"
        f"{_weld(cfg, 'cB_last', seg / 2.0, relpose)}"
        f"{actuators}"
        "</mujoco>"
    )


def clamp_quat(cfg: SimConfig) -> tuple:
    """Orientation (w, x, y, z) of the clamp body: pi about z, then pitched about its y by
    the start cable's inclination, so its local +x points from the clamp to the TCP."""
    cx, cz = cfg.cable_direction
    b = math.atan2(cz, cx)
    return (0.0, -math.sin(b / 2), 0.0, math.cos(b / 2))  # q_z(pi) * q_y(b)


def cable_xml(cfg: SimConfig) -> str:
    return planar_xml(cfg) if cfg.model == "planar" else spatial_xml(cfg)
