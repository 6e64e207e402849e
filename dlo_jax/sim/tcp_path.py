"""TCP trajectories from random waypoint poses.

A pose is (x, y, z, psi). A trajectory starts at the rest pose (0, 0, h, 0).

* ``target`` (the paper's) and ``waypoints``: the TCP moves to waypoint 1 in ``move_time``
  along s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 (zero velocity and acceleration at both
  ends), then to waypoint 2, ..., and holds the last one until ``duration``.
* ``tracking``: each waypoint is a commanded target held for ``move_time`` (the last one
  until the end) and the TCP follows it through the controller's tracking law
  (``dlo_jax/sim/tracking.py``, constants ``dataset.track_*``) evaluated per sample
  interval and moved linearly inside it, exactly as the closed-loop plant moves it: data
  whose TCP motion (speed-limited, abrupt turns) is what MPPI commands. With
  ``sim.model=spatial`` the TCP follows the waypoints' z as well (``move_z``).

``make_path(ds, sim)`` -> (prepare, path): ``prepare(waypoints [B, W+1, 4])`` -> the path's
inputs (the waypoints, or for ``tracking`` the TCP poses at the sample times [B, S, 4]),
``path(t, inputs, xp)`` -> (pose, vel) [B, ..., 4]. Works on numpy and jax.numpy.
"""
from __future__ import annotations

import numpy as np

from dlo_jax.config import DatasetConfig, SimConfig, n_samples
from dlo_jax.sim.tracking import tcp_next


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


def tracking_knots(waypoints, ds: DatasetConfig, sim: SimConfig) -> np.ndarray:
    """``tracking``: [B, W+1, 4] waypoints -> TCP poses at the S sample times [B, S, 4]."""
    wp = np.asarray(waypoints, np.float64)
    B, S = len(wp), n_samples(ds, sim)
    delta = ds.record_every * sim.timestep
    out = np.empty((B, S, 4))
    state = np.concatenate([wp[:, 0], np.zeros((B, 4))], -1)
    out[:, 0] = wp[:, 0]
    for s in range(S - 1):  # the target commanded during interval s
        w = min(int(s * delta / ds.move_time + 1e-9) + 1, wp.shape[1] - 1)
        state = tcp_next(state, wp[:, w], delta, ds.track_time_constant, ds.track_max_speed,
                         ds.track_max_angular_speed, move_z=sim.model == "spatial")
        out[:, s + 1] = state[:, :4]
    return out


def knot_pose_and_velocity(t, knots, delta: float, xp=np):
    """Poses [B, S, 4] at t = 0, delta, ... joined linearly: pose and velocity at t, as
    ``pose_and_velocity`` (the velocity at a knot is that of the interval ending there)."""
    S = knots.shape[-2]
    t = xp.asarray(t)
    seg = xp.clip(xp.ceil(t / delta - 1e-6) - 1, 0, S - 2).astype(np.int32)
    frac = xp.clip(t / delta - seg, 0.0, 1.0)[..., None]
    a = xp.take(knots, seg, axis=-2)
    b = xp.take(knots, seg + 1, axis=-2)
    vel = xp.where((t > 0)[..., None], (b - a) / delta, 0.0)
    return a + (b - a) * frac, vel


def make_path(ds: DatasetConfig, sim: SimConfig):
    """-> (prepare, path) for the dataset's protocol (see the module docstring)."""
    if ds.protocol == "tracking":
        delta = ds.record_every * sim.timestep

        def prepare(waypoints):
            return tracking_knots(waypoints, ds, sim)

        def path(t, knots, xp=np):
            return knot_pose_and_velocity(t, knots, delta, xp)
    else:
        def prepare(waypoints):
            return np.asarray(waypoints)

        def path(t, wp, xp=np):
            return pose_and_velocity(t, wp, ds.move_time, xp)
    return prepare, path


def step_targets(ds: DatasetConfig, sim: SimConfig, waypoints, n_steps: int) -> np.ndarray:
    """The TCP poses [B, n_steps, 4] that physics steps 1..n_steps move to (t = k * dt)
    along the dataset protocol's path through ``waypoints [B, W+1, 4]``."""
    prepare, path = make_path(ds, sim)
    t = np.arange(1, n_steps + 1) * sim.timestep
    return path(t, np.asarray(prepare(waypoints), dtype=np.float64))[0]


def mocap_quat(psi, xp=np):
    """Rotation about z by psi as a MuJoCo quaternion [..., 4] (w, x, y, z)."""
    z = xp.zeros_like(psi)
    return xp.stack([xp.cos(psi / 2), z, z, xp.sin(psi / 2)], axis=-1)


def stress_waypoints(sim: SimConfig) -> dict[str, np.ndarray]:
    """Deliberately aggressive TCP paths for the agreement tests and benchmarks, by name:
    [W+1, 4] waypoints for the ``waypoints`` protocol (10 waypoints, 0.5 s each, 5 s):
    fast moves across the box, psi reversals in place, near-folding next to the clamp and
    moves along the workspace edge. Scaled to the cable's reach (paper cable: 0.485 m)."""
    L, h = sim.reach, sim.tcp_height
    s = L / 0.485

    def wp(rows):
        return np.array([[0.0, 0.0, h, 0.0]] + [[s * x, s * y, h, p] for x, y, p in rows])

    return {
        "fast_waypoints": wp([(0.3, 0.2, 0.8), (0.05, -0.2, -0.9), (0.35, -0.1, 0.5),
                              (0.1, 0.2, -1.0), (0.3, 0.0, 1.0), (0.05, 0.1, 0.0),
                              (0.2, -0.2, 0.9), (0.35, 0.2, -0.8), (0.1, -0.05, 0.3),
                              (0.25, 0.15, -0.6)]),
        "psi_reversals": wp([(0.2, 0.0, 1.0), (0.2, 0.0, -1.0)] * 5),
        "near_folding": wp([(0.42, 0.02, 1.0), (0.44, -0.02, -1.0), (0.43, 0.03, 1.0),
                            (0.45, 0.0, -1.0), (0.42, -0.03, 1.0)] * 2),
        "workspace_edge": wp([(0.35, 0.2, 1.0), (0.35, -0.2, -1.0), (0.05, -0.2, 1.0),
                              (0.05, 0.2, -1.0), (0.35, 0.2, -1.0)] * 2),
    }


def stress_dataset(sim: SimConfig, **kw) -> DatasetConfig:
    """The protocol that drives ``stress_waypoints``: 10 waypoints, 0.5 s each, 5 s."""
    L = sim.reach
    base = dict(name="stress", protocol="waypoints", n_waypoints=10, move_time=0.5,
                duration=5.0, x_range=(0.05 * L, 0.95 * L), y_range=(-0.05 * L, 0.05 * L))
    base.update(kw)
    return DatasetConfig(**base)
