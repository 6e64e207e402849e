"""Target shapes for closed-loop trials, simulated so that they are reachable.

* U-shape: the equilibrium of the cable after the TCP moves, as in the paper's data
  (minimum-jerk, ``move_time``), from the rest pose to ``eval.u_shape_pose`` = (x, y, psi)
  and holds it until the end of ``dataset.duration``; the default (0.3, 0, 1 rad) brings
  the TCP 0.19 m towards the clamp, so the 0.5 m cable buckles into a U bulging to +y.
* random goals: final shapes of trajectories of the paper protocol (one target, reached
  along a minimum-jerk path; the dataset's own ``move_time`` if its protocol is
  ``target``, else the paper's 2 s) in the dataset's box, drawn with their own seed
  (``eval.goal_seed``) and ids from 10^6 on, so none of them is in a training set (held
  out by construction), every one was reached by the simulator, and models trained on
  other protocols are judged on the same goals.
Both return absolute node positions [B, n, 2] and the TCP poses [B, 4] that made them.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from dlo_jax.config import DatasetConfig, EvalConfig, SimConfig
from dlo_jax.sim import tcp_path
from dlo_jax.sim.backends import make_simulator
from dlo_jax.sim.model import capsule_centers, chain

HELD_OUT_ID0 = 1_000_000


def _final_nodes(sim: SimConfig, ds: DatasetConfig, waypoints: np.ndarray):
    qpos = make_simulator(sim, dataclasses.replace(ds, n_trajectories=len(waypoints))).simulate(waypoints)
    c = capsule_centers(np.asarray(qpos[:, -1], np.float64), chain(sim))
    idx = np.asarray(ds.representation.node_indices())
    return c[:, idx, :2].astype(np.float32)


def u_shape(sim: SimConfig, ds: DatasetConfig, ev: EvalConfig):
    x, y, psi = ev.u_shape_pose
    wp = np.array([[[0.0, 0.0, sim.tcp_height, 0.0], [x, y, sim.tcp_height, psi]]])
    ds1 = dataclasses.replace(ds, protocol="target", n_waypoints=1)
    return _final_nodes(sim, ds1, wp), wp[:, -1]


def random_goals(sim: SimConfig, ds: DatasetConfig, ev: EvalConfig, n: int):
    ds1 = dataclasses.replace(ds, seed=ev.goal_seed)
    if ds.protocol != "target":
        ds1 = dataclasses.replace(ds1, protocol="target", n_waypoints=1,
                                  move_time=DatasetConfig.move_time)
    wp = tcp_path.sample_waypoints(ds1, sim, HELD_OUT_ID0 + np.arange(n))
    return _final_nodes(sim, ds1, wp), wp[:, -1]


def check_target(target: np.ndarray, n_nodes: int, sim: SimConfig, what: str = "target") -> None:
    """A clear error for a target the cable cannot take: shape, finiteness, reach."""
    from dlo_jax.config import ConfigError

    t = np.asarray(target)
    if t.ndim != 3 or t.shape[1:] != (n_nodes, 2):
        raise ConfigError(f"{what}: shape {list(t.shape)}, expected [trials, {n_nodes}, 2] "
                          f"(the model's {n_nodes} nodes, xy)")
    if not np.isfinite(t).all():
        raise ConfigError(f"{what}: holds non-finite node positions")
    clamp = np.array([sim.clamp_vertex_x, 0.0])
    far = np.linalg.norm(t - clamp, axis=-1).max()
    if far > sim.reach:
        raise ConfigError(f"{what}: a node {far:.3f} m from the clamp; the cable reaches "
                          f"{sim.reach:.3f} m")
