"""One evaluation driver: a task's trials on a plant under an MPPI controller, in batches,
with a progress bar and the early stop, for either kind of plant.

    run = evaluate(plant, mppi, ctrl, task, params, keys, batch=1000)
    run.traces        # {"err": [B, T, n], "nodes": ..., "tcp": [B, T, 4], ...}

``plant.kind`` (``env.make_plant``) picks the loop: ``"jax"`` runs plant and controller as
one compiled scan per batch (``closed_loop.make_jax_batch``; every batch padded to one
shape, spread over the local devices), ``"mujoco"`` steps the trials host-side
(``closed_loop.run_mujoco_batch``). A trial held ``task.hold_s`` within
``task.success_tol`` stops early (``hold_s`` >= ``max_time``: never).
"""
from __future__ import annotations

import logging
import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from dlo_jax import sharding
from dlo_jax.control.mppi import MPPI
from dlo_jax.env.registry import Task
from dlo_jax.eval import closed_loop

log = logging.getLogger(__name__)


class Evaluation(NamedTuple):
    traces: dict  # [B, ...] per trial, concatenated over the batches
    wall_s: float  # [s] the trials (compiles included)
    rows_per_call: list  # jax plant: each batch's rows per call (the early stop shrinks them)
    stop_tol: float | None  # the early stop's tolerance (None: off)


class _Progress:
    """A bar over the trials; without a terminal (no bar) a log line each quarter."""

    def __init__(self, n: int, desc: str):
        self.n_trials, self.t0, self.quarter = n, time.perf_counter(), 1
        self.bar = tqdm(total=n, unit="trial", desc=desc, disable=None)

    def at(self, n: float) -> None:
        bar = self.bar
        bar.n = n
        bar.refresh()
        if bar.disable and bar.n >= self.quarter * self.n_trials / 4:
            log.info("control: %d %% of the trials simulated, %.0f s",
                     100 * bar.n / self.n_trials, time.perf_counter() - self.t0)
            self.quarter = int(4 * bar.n / self.n_trials) + 1


def _pad(x, B: int):
    """``x [b, ...]`` repeated in its last row up to ``B`` rows (one compiled shape)."""
    pad = B - len(x)
    return jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]) if pad else jnp.asarray(x)


def evaluate(plant, mppi: MPPI, ctrl, task: Task, params, keys, *, batch: int = 1000,
             observer=None, obs_keys=None, cond=None, observe=None,
             desc: str | None = None) -> Evaluation:
    """The trials of ``task`` (one per row of ``task.targets``), MPPI noise ``keys [B, 2]``;
    ``observer``/``obs_keys [B, 2]``: the camera and its stream (None: exact state);
    ``cond``: a conditioned model's cable values; ``observe``: plant state -> the
    controller's state (a jax plant; ``env.oracle``'s for the simulator as the model)."""
    n_trials = len(task.targets)
    dt = plant.sample_dt
    n_steps = int(round(task.max_time / ctrl.dt))
    hold_steps = int(round(task.hold_s / ctrl.dt))
    stop_tol = task.success_tol if task.hold_s < task.max_time else None
    B = sharding.round_up(min(batch, n_trials))  # trials split over all local devices
    jax_plant = plant.kind == "jax"
    if observer is not None and obs_keys is None:
        raise ValueError("evaluate: an observer needs obs_keys [B, 2], its noise stream")
    if jax_plant:
        run = closed_loop.make_jax_batch(plant, mppi, ctrl, dt, n_steps, observe,
                                         observer=observer, cond=cond)
        # on every local device (weights restored by Orbax sit on device 0 only)
        params = sharding.put_replicated(params)
    elif observe is not None:
        raise ValueError("evaluate: observe needs a jax plant (sim.backend=jax)")
    parts, rows_per_call = [], []
    prog = _Progress(n_trials, desc or f"{task.name} ({plant.kind} plant)")
    for a in range(0, n_trials, B):
        sl = slice(a, min(a + B, n_trials))
        k, g = keys[sl], task.targets[sl]
        k_obs = obs_keys[sl] if obs_keys is not None else None

        def tick(frac, _base=a, _k=len(g)):
            prog.at(_base + frac * _k)

        if jax_plant:
            args = (_pad(k, B), _pad(g, B))
            if observer is not None:
                args += (_pad(k_obs, B),)
            tr = run(params, *sharding.put_batch(args), progress=tick, stop_tol=stop_tol,
                     hold_steps=hold_steps)
            rows_per_call.append(tr.pop("chunk_rows").tolist())
            tr = {key: v[:len(g)] for key, v in tr.items()}
        else:
            tr = closed_loop.run_mujoco_batch(plant, mppi, ctrl, dt, n_steps, params, k, g,
                                              tick, stop_tol=stop_tol, hold_steps=hold_steps,
                                              observer=observer, obs_keys=k_obs, cond=cond)
        parts.append(tr)
        prog.at(sl.stop)
    prog.bar.close()
    traces = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    return Evaluation(traces, time.perf_counter() - prog.t0, rows_per_call, stop_tol)

