"""Domain randomization: each trajectory's cable parameters, drawn from ``dataset.randomize``.

Trajectory i's draws depend only on (seed, i), through a generator of their own (the
waypoints' is keyed by (seed, i) alone), so a resumed or sharded run draws what one
uninterrupted run draws. ``params [B, P]`` holds the draws of the keys with a range, in
``RANDOMIZE_KEYS`` order (``param_names``); ``trajectory_sims`` turns them into the
``SimConfig`` each trajectory is simulated with (``config.randomized_sim``).
"""
from __future__ import annotations

import math

import numpy as np

from dlo_jax.config import RANDOMIZE_KEYS, DatasetConfig, SimConfig, randomized_sim

# appended to (seed, id): a stream apart from the waypoints' generator
PARAM_STREAM = 1


def param_names(ds: DatasetConfig) -> list[str]:
    return ds.randomize.drawn()


def draw_params(ds: DatasetConfig, traj_ids) -> np.ndarray:
    """[B, P] float64 draws of the randomized keys for trajectories ``traj_ids``.

    Every trajectory draws one uniform number per key of ``RANDOMIZE_KEYS`` (randomized or
    not), so the draws of a key do not depend on which other keys are randomized."""
    r = ds.randomize
    names = param_names(ds)
    order = list(RANDOMIZE_KEYS)
    out = np.empty((len(traj_ids), len(names)))
    for row, tid in enumerate(traj_ids):
        u = np.random.default_rng([ds.seed, int(tid), PARAM_STREAM]).random(len(order))
        for j, k in enumerate(names):
            lo, hi = getattr(r, k)
            x = u[order.index(k)]
            if lo == hi:
                v = lo
            elif RANDOMIZE_KEYS[k][1]:
                v = math.exp(math.log(lo) + x * (math.log(hi) - math.log(lo)))
            else:
                v = lo + x * (hi - lo)
            out[row, j] = min(max(v, lo), hi)  # exp(log(hi)) may round past hi
    return out


def trajectory_sims(sim: SimConfig, ds: DatasetConfig, params: np.ndarray) -> list[SimConfig]:
    """The ``SimConfig`` of each trajectory [B] from its draws ``params [B, P]``."""
    names = param_names(ds)
    return [randomized_sim(sim, dict(zip(names, map(float, row)))) for row in params]
