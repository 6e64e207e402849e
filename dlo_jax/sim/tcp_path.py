"""TCP trajectories: random waypoint poses joined by minimum-jerk segments.

A pose is (x, y, z, psi). A trajectory starts at the rest pose (0, 0, h, 0), moves to
waypoint 1 in ``move_time`` along s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity
and acceleration at both ends), then to waypoint 2, ..., and holds the last one until
``duration``. The paper's protocol is one waypoint. Works on numpy and jax.numpy.
"""
from __future__ import annotations

import numpy as np

from dlo_jax.config import DatasetConfig, SimConfig


def sample_waypoints(ds: DatasetConfig, sim: SimConfig, traj_ids) -> np.ndarray:
    """[B, W+1, 4] poses, row 0 the rest pose. Trajectory i depends on (seed, id) only."""
    out = np.zeros((len(traj_ids), ds.n_waypoints + 1, 4))
    out[:, 0, 2] = sim.tcp_height
    lo = np.array([ds.x_range[0], ds.y_range[0], ds.z_range[0], ds.psi_range[0]])
    hi = np.array([ds.x_range[1], ds.y_range[1], ds.z_range[1], ds.psi_range[1]])
    for row, tid in enumerate(traj_ids):
        rng = np.random.default_rng([ds.seed, int(tid)])
        out[row, 1:] = lo + (hi - lo) * rng.random((ds.n_waypoints, 4))
    return out


def pose_and_velocity(t, waypoints, move_time: float, xp=np):
    """TCP pose and velocity at times t.

    t: [...] seconds (broadcast against the batch); waypoints: [B, W+1, 4].
    Returns (pose, vel), each [B, ..., 4] for t of shape [...] (or [B, 4] for scalar t).
    """
    n_seg = waypoints.shape[-2] - 1
    t = xp.asarray(t)
    seg = xp.clip(xp.floor(t / move_time), 0, n_seg - 1).astype(np.int32)
    tau = xp.clip(t / move_time - seg, 0.0, 1.0)
    s = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / move_time
    moving = (t < n_seg * move_time) & (t >= 0)
    ds = xp.where(moving, ds, 0.0)
    a = xp.take(waypoints, seg, axis=-2)  # [B, ..., 4]
    b = xp.take(waypoints, seg + 1, axis=-2)
    s = s[..., None]
    ds = ds[..., None]
    return a + (b - a) * s, (b - a) * ds


def mocap_quat(psi, xp=np):
    """Rotation about z by psi as a MuJoCo quaternion [..., 4] (w, x, y, z)."""
    z = xp.zeros_like(psi)
    return xp.stack([xp.cos(psi / 2), z, z, xp.sin(psi / 2)], axis=-1)
