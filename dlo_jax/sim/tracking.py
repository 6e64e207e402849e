"""The low-level TCP tracking law shared by the plant and the controller's prediction.

An action u = (x, y, z, psi) is a TCP target pose. Over each model interval Delta (20 ms)
the TCP moves with the constant velocity

    v = (u - p) / time_constant,  |v_xy| <= max_speed,  |v_psi| <= max_angular_speed

(planar: z stays at the TCP height; ``move_z`` (the spatial model): z follows its target
too and the speed limit is on |v_xyz|), so p' = p + Delta v. Because the law is
evaluated at the model's own rate, the TCP states the controller predicts are exactly the
ones the plant then produces; inside the interval the plant moves the mocap linearly.
Works on numpy and jax.numpy arrays ([..., 8] TCP states, [..., 4] actions).

With the Panda (``sim.robot=panda``) the law still makes the mocap target's path, and the
arm's measured TCP lags it (servos, the cable's load). ``controller.tcp_law=panda`` makes
the prediction use ``tcp_next_lagged`` with ``PANDA_FIT``: the same law with its constants
fitted to the arm's measured response and a first-order lag on the velocity the ideal
law lacks (v' = v + lag (v_law - v), lag = 1: the ideal law), fitted by
``experiments/fit_panda_law.py`` (docs/robot.md).
"""
from __future__ import annotations

import numpy as np

# the law's constants fitted to the arm (experiments/fit_panda_law.py; docs/robot.md)
PANDA_FIT = dict(time_constant=0.1083, max_speed=0.4048, max_angular_speed=1.5305, lag=0.8193)


def _law_velocity(pose, u, delta, time_constant, max_speed, max_angular_speed, xp,
                  move_z=False):
    v = (u - pose) / max(time_constant, delta)  # never overshoot within one interval
    vpsi = xp.clip(v[..., 3:4], -max_angular_speed, max_angular_speed)
    if move_z:
        vxyz = v[..., :3]
        n = xp.sqrt(xp.sum(vxyz * vxyz, -1, keepdims=True))
        return xp.concatenate([vxyz * xp.minimum(1.0, max_speed / xp.maximum(n, 1e-12)),
                               vpsi], -1)
    vxy = v[..., :2]
    n = xp.sqrt(xp.sum(vxy * vxy, -1, keepdims=True))
    vxy = vxy * xp.minimum(1.0, max_speed / xp.maximum(n, 1e-12))
    return xp.concatenate([vxy, xp.zeros_like(vpsi), vpsi], -1)


def tcp_next(tcp, u, delta: float, time_constant: float, max_speed: float,
             max_angular_speed: float, xp=np, move_z: bool = False):
    """S_TCP [..., 8] (x, y, z, psi, dx, dy, dz, dpsi) -> S_TCP one interval later."""
    pose = tcp[..., :4]
    v = _law_velocity(pose, u, delta, time_constant, max_speed, max_angular_speed, xp, move_z)
    return xp.concatenate([pose + delta * v, v], -1)


def tcp_next_lagged(tcp, u, delta: float, time_constant: float, max_speed: float,
                    max_angular_speed: float, lag: float, xp=np, move_z: bool = False):
    """``tcp_next`` whose velocity follows the law's with a first-order lag: per interval
    v' = v + lag (v_law - v) (lag in (0, 1], 1 = ``tcp_next``), p' = p + Delta v'."""
    pose, v = tcp[..., :4], tcp[..., 4:]
    v_law = _law_velocity(pose, u, delta, time_constant, max_speed, max_angular_speed, xp,
                          move_z)
    v = v + lag * (v_law - v)
    if not move_z:
        v = xp.concatenate([v[..., :2], xp.zeros_like(v[..., 2:3]), v[..., 3:]], -1)
    return xp.concatenate([pose + delta * v, v], -1)


def law(cfg, delta: float, xp=np, move_z: bool = False):
    """``tcp_next`` with the controller config's constants bound: the ideal law, what the
    plant's TCP (or the arm's mocap target) follows."""
    def f(tcp, u):
        return tcp_next(tcp, u, delta, cfg.time_constant, cfg.max_speed,
                        cfg.max_angular_speed, xp, move_z)
    return f


def prediction_law(cfg, delta: float, xp=np, move_z: bool = False):
    """The law the controller predicts the TCP with: ``law`` (``controller.tcp_law=ideal``)
    or the one fitted to the Panda's measured TCP (``panda``)."""
    if cfg.tcp_law == "ideal":
        return law(cfg, delta, xp, move_z)
    p = PANDA_FIT

    def f(tcp, u):
        return tcp_next_lagged(tcp, u, delta, p["time_constant"], p["max_speed"],
                               p["max_angular_speed"], p["lag"], xp, move_z)
    return f
