"""The ``jax`` backends' rollout (a step scanned over a trajectory, vmapped over a batch)
and the batched calls of any jitted simulator function."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax import sharding

CPU_MAX_BATCH = 32


def make_rollout(step, q0, w0, path, dt: float, record_every: int, n_samples: int):
    """-> jitted f(path inputs [B, ...], *extra [B, ...]) -> qpos [B, S, nq] for a physics
    step ``step(q, w, pose (x, y, z, psi), *extra) -> (q, w)`` from the rest state (q0, w0),
    the TCP following ``path`` (``tcp_path.make_path``): a scan over the S - 1 recorded
    intervals of a scan over their ``record_every`` steps, vmapped over trajectories.
    ``extra``: per-trajectory inputs of the step (a randomized cable's constants)."""
    def one(inputs, *extra):
        def substep(state, k):
            pose, _ = path((k + 1) * dt, inputs, jnp)
            return step(*state, pose, *extra), None

        def sample(state, s):
            state, _ = jax.lax.scan(substep, state, s * record_every + jnp.arange(record_every))
            return state, state[0].reshape(-1)

        q = jnp.asarray(q0, inputs.dtype)
        _, qs = jax.lax.scan(sample, (q, jnp.asarray(w0, inputs.dtype)), jnp.arange(n_samples - 1))
        return jnp.concatenate([q.reshape(1, -1), qs], 0)

    return jax.jit(jax.vmap(one))


def run_batched(fn, waypoints, max_batch: int, progress=None, extra=None) -> np.ndarray:
    """Calls a jitted ``fn(path inputs [b, ...](, extra [b, ...])) -> [b, S, nq]`` in
    equal-size batches (the inputs: waypoints [b, W+1, 4], or TCP knots [b, S, 4] for
    ``tracking``; ``extra``: per-trajectory inputs of the step, batched alike).

    The last batch is padded by repeating its last trajectory, so ``fn`` compiles once
    per call size; each batch is split over all local devices (``dlo_jax.sharding``).
    Waypoints take JAX's default float type (float32 unless x64 is on).
    """
    wp = np.asarray(waypoints, dtype=jnp.zeros(()).dtype)
    args = (wp,) if extra is None else (wp, np.asarray(extra, dtype=wp.dtype))
    B = len(wp)
    if jax.default_backend() == "cpu":
        # XLA's CPU backend (jaxlib 0.10.2) hangs at 0 % CPU on these long vmapped scans
        # from batch 64 on (50 capsules, 5 s; benchmarks/RESULTS.md): CPU calls stay at 32
        max_batch = min(max_batch, CPU_MAX_BATCH)
    batch = sharding.round_up(min(max_batch, B))
    out = []
    for i in range(0, B, batch):
        chunks = [a[i:i + batch] for a in args]
        pad = batch - len(chunks[0])
        if pad:
            chunks = [np.concatenate([c, np.repeat(c[-1:], pad, 0)]) for c in chunks]
        # float32 dots on the GPU default to TF32, with which the 50-capsule MJX chain
        # went non-finite on the GPU (benchmarks/RESULTS.md, Simulator); these models are
        # small, full precision is cheap
        with jax.default_matmul_precision("highest"):
            q = np.asarray(fn(*sharding.put_batch([jnp.asarray(c) for c in chunks])))
        out.append(q[:batch - pad])
        if progress is not None:
            progress(min(i + batch, B) / B)
    return np.concatenate(out, axis=0)
