"""Compiled cable models and the chain's forward kinematics (numpy or JAX).

``capsule_centers(qpos)`` maps joint positions to capsule centres with the same code for
both backends, so recorded positions never depend on where a sensor was evaluated.
Capsules are indexed from the TCP: 0 is gripped, n-1 is clamped.
"""
from __future__ import annotations

import copy
import dataclasses
import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from dlo_jax.config import SimConfig
from dlo_jax.sim import cable_xml, panda


@functools.lru_cache(maxsize=16)
def _compile(xml: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(xml)


NODE_DIMS = {"planar": 2, "spatial": 3}


def node_dim(sim_model: str) -> int:
    """Coordinates per node of the model state for ``sim.model``: 2 (xy, the cable in the
    TCP's plane) or 3 (xyz: gravity sag, a raised clamp, the TCP moving in z)."""
    return NODE_DIMS[sim_model]


def grip_body_name(cfg: SimConfig) -> str:
    return "c0" if cfg.model == "planar" else "cB_last"


def build_model(cfg: SimConfig) -> mujoco.MjModel:
    """The compiled model (a fresh copy: callers may change it).

    The grip weld's regulariser is scaled by ``body_invweight0`` of the gripped body,
    which MuJoCo derives from the joint structure: the hinge chain would get a 2-8x
    different (softer) grip than the ball chain. Both models take the ball chain's
    value, so the same physical grip is simulated and the models agree.

    With ``sim.robot=panda`` the keyframe ``home`` (id 0) holds the arm where its grip
    frame is the TCP's start pose (``mj_resetDataKeyframe(m, d, 0)``: the weld starts
    satisfied); qpos0 cannot: MuJoCo measures hinge angles from it.
    """
    m = copy.copy(_compile(cable_xml.cable_xml(cfg)))  # callers may edit their copy
    ref = _compile(cable_xml.spatial_xml(cable_only(cfg)))
    m.body_invweight0[m.body(grip_body_name(cfg)).id] = ref.body_invweight0[
        ref.body("cB_last").id]
    return m


def cable_only(cfg: SimConfig) -> SimConfig:
    """The config of the same scene without an arm (the cable's own figures)."""
    return dataclasses.replace(cfg, robot="none")


def arm_qpos_slice(m: mujoco.MjModel) -> slice:
    """Where the arm's joints sit in the scene's qpos (after the cable's)."""
    a = m.jnt_qposadr[m.joint(panda.JOINTS[0]).id]
    return slice(int(a), int(a) + 7)


@dataclass(frozen=True)
class Chain:
    """Constants of the chain's kinematics, read off the compiled model."""

    model: str
    n: int  # capsules
    seg: float  # capsule length
    height: float
    clamp_center: tuple  # world position of capsule n-1's centre
    nq: int
    nv: int
    base_quat: tuple = (0.0, 0.0, 0.0, 1.0)  # the clamp body's orientation (spatial)
    direction: tuple = (1.0, 0.0, 0.0)  # unit vector TCP -> clamp along the start cable


def chain(cfg: SimConfig) -> Chain:
    """The cable's chain (an arm in the scene adds joints after the cable's: callers
    slice qpos[..., :nq])."""
    m = _compile(cable_xml.cable_xml(cable_only(cfg)))
    n = cfg.cable.n_capsules
    seg = cable_xml.segment_length(cfg)
    cx, cz = cfg.cable_direction
    r = (n - 1) * seg
    return Chain(cfg.model, n, seg, cfg.tcp_height, (r * cx, 0.0, cfg.tcp_height + r * cz),
                 m.nq, m.nv, cable_xml.clamp_quat(cfg), (cx, 0.0, cz))


def _quat_mul(xp, a, b):
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return xp.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def _quat_conj(xp, q):
    """Conjugates (inverses, for unit quaternions) [..., 4]."""
    return q * xp.asarray([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def _rotate(xp, q, v):
    """Rotates vectors v [..., 3] by unit quaternions q [..., 4]."""
    w, u = q[..., :1], q[..., 1:]
    t = 2.0 * xp.cross(u, v)
    return v + w * t + xp.cross(u, t)


def world_quats(qpos, xp=np, base_quat=(0.0, 0.0, 0.0, 1.0)):
    """World orientation of each moving capsule of a ball chain, clamp first.

    qpos: [..., 4 * (n-1)] ball quaternions in chain order (from the clamp); base_quat:
    the clamp body's orientation (pi about z, see cable_xml.spatial_xml; ``Chain``).
    Returns [..., n-1, 4]. Sequential product along the chain (associative, so JAX
    callers can scan it).
    """
    q = qpos.reshape(qpos.shape[:-1] + (-1, 4))
    base = xp.asarray(base_quat, dtype=q.dtype)
    if xp is np:
        out = [None] * q.shape[-2]
        cur = np.broadcast_to(base, q.shape[:-2] + (4,))
        for i in range(q.shape[-2]):
            cur = _quat_mul(np, cur, q[..., i, :])
            out[i] = cur
        return np.stack(out, axis=-2)
    import jax

    qs = xp.moveaxis(q, -2, 0)
    qs = qs.at[0].set(_quat_mul(xp, xp.broadcast_to(base, qs[0].shape), qs[0]))
    out = jax.lax.associative_scan(lambda a, b: _quat_mul(xp, a, b), qs, axis=0)
    return xp.moveaxis(out, 0, -2)


def capsule_centers(qpos, ch: Chain, xp=np):
    """Capsule centres [..., n, 3] from joint positions [..., nq]; index 0 = gripped."""
    seg = ch.seg
    clamp = xp.asarray(ch.clamp_center, dtype=qpos.dtype)
    if ch.model == "planar":
        # joints are ordered from the clamp: capsule n-2 first
        phi = xp.cumsum(qpos, axis=-1)  # [..., n-1], capsule n-2 .. 0
        u = xp.stack([xp.cos(phi), xp.sin(phi), xp.zeros_like(phi)], axis=-1)
        u_clamp = xp.broadcast_to(xp.asarray([1.0, 0.0, 0.0], dtype=qpos.dtype), u[..., :1, :].shape)
        u_all = xp.concatenate([u_clamp, u], axis=-2)  # [..., n, 3], capsule n-1 .. 0
        # centre_k = centre_{k+1} - L/2 (u_{k+1} + u_k), walking from the clamp
        steps = 0.5 * seg * (u_all[..., :-1, :] + u_all[..., 1:, :])
        centers = clamp - xp.concatenate(
            [xp.zeros_like(u_all[..., :1, :]), xp.cumsum(steps, axis=-2)], axis=-2)
        return xp.flip(centers, axis=-2)
    # spatial: body origins sit on the vertices, capsules run along local +x
    R = world_quats(qpos, xp, ch.base_quat)  # [..., n-1, 4], bodies 1..n-1 of the composite
    ex = xp.broadcast_to(xp.asarray([1.0, 0.0, 0.0], dtype=qpos.dtype), R.shape[:-1] + (3,))
    axes = _rotate(xp, R, ex)  # [..., n-1, 3] unit capsule axes
    first_vertex = clamp - 0.5 * seg * xp.asarray(ch.direction, dtype=qpos.dtype)
    # origin of body k+1 = vertex k+1 = first_vertex + seg * sum of axes of bodies 1..k
    vertices = first_vertex + seg * xp.concatenate(
        [xp.zeros_like(axes[..., :1, :]), xp.cumsum(axes[..., :-1, :], axis=-2)], axis=-2)
    centers = vertices + 0.5 * seg * axes
    centers = xp.concatenate([xp.broadcast_to(clamp, centers[..., :1, :].shape), centers], axis=-2)
    return xp.flip(centers, axis=-2)


def grip_angle(qpos, ch: Chain, xp=np):
    """World angle about z of the gripped capsule's axis (TCP -> clamp direction)."""
    if ch.model == "planar":
        return xp.sum(qpos, axis=-1)
    R = world_quats(qpos, xp, ch.base_quat)[..., -1, :]
    ex = xp.broadcast_to(xp.asarray([-1.0, 0.0, 0.0], dtype=qpos.dtype), R.shape[:-1] + (3,))
    a = _rotate(xp, R, ex)
    return xp.arctan2(a[..., 1], a[..., 0])
