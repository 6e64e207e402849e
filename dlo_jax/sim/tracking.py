"""The low-level TCP tracking law shared by the plant and the controller's prediction.

An action u = (x, y, z, psi) is a TCP target pose. Over each model interval Delta (20 ms)
the TCP moves with the constant velocity

    v = (u - p) / time_constant,  |v_xy| <= max_speed,  |v_psi| <= max_angular_speed

(planar: z stays at the TCP height; ``move_z`` (the spatial model): z follows its target
too and the speed limit is on |v_xyz|), so p' = p + Delta v. Because the law is
evaluated at the model's own rate, the TCP states the controller predicts are exactly the
ones the plant then produces; inside the interval the plant moves the mocap linearly.
Works on numpy and jax.numpy arrays ([..., 8] TCP states, [..., 4] actions).
"""
from __future__ import annotations

import numpy as np


def tcp_next(tcp, u, delta: float, time_constant: float, max_speed: float,
             max_angular_speed: float, xp=np, move_z: bool = False):
    """S_TCP [..., 8] (x, y, z, psi, dx, dy, dz, dpsi) -> S_TCP one interval later."""
    pose = tcp[..., :4]
    v = (u - pose) / max(time_constant, delta)  # never overshoot within one interval
    if move_z:
        vxyz = v[..., :3]
        n = xp.sqrt(xp.sum(vxyz * vxyz, -1, keepdims=True))
        vxyz = vxyz * xp.minimum(1.0, max_speed / xp.maximum(n, 1e-12))
        vpsi = xp.clip(v[..., 3:4], -max_angular_speed, max_angular_speed)
        v = xp.concatenate([vxyz, vpsi], -1)
        return xp.concatenate([pose + delta * v, v], -1)
    vxy = v[..., :2]
    n = xp.sqrt(xp.sum(vxy * vxy, -1, keepdims=True))
    vxy = vxy * xp.minimum(1.0, max_speed / xp.maximum(n, 1e-12))
    vpsi = xp.clip(v[..., 3:4], -max_angular_speed, max_angular_speed)
    v = xp.concatenate([vxy, xp.zeros_like(vpsi), vpsi], -1)
    return xp.concatenate([pose + delta * v, v], -1)


def law(cfg, delta: float, xp=np, move_z: bool = False):
    """``tcp_next`` with the controller config's constants bound."""
    def f(tcp, u):
        return tcp_next(tcp, u, delta, cfg.time_constant, cfg.max_speed,
                        cfg.max_angular_speed, xp, move_z)
    return f
