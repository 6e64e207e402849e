"""The FLOP side of a benchmark: matmul FLOPs counted from a jaxpr, the rate this device
achieves on matmuls of exactly those shapes, and the card's published peak.

The count walks the jaxpr (scan bodies times their length, the costlier branch of a cond,
nested jit/custom-derivative calls) and counts only ``dot_general`` (2 x M x K x N per
batch element): the models' elementwise work is small beside their matmuls, so the bound
it gives is a lower bound on the time, never an upper one.

    counts = dot_counts(jax.make_jaxpr(fn)(*args))     # {MatmulShape: times per call}
    bound = matmul_bound(counts)                        # seconds, measured on this device
"""
from __future__ import annotations

import dataclasses
import time
from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

# Dense (no sparsity) peak FLOP/s per device_kind, from NVIDIA's H100/H200 datasheets (SXM).
PEAK_FLOPS = {
    "NVIDIA H100 80GB HBM3": {"float32": 67e12, "tf32": 494.5e12, "bfloat16": 989.5e12},
    "NVIDIA H200": {"float32": 67e12, "tf32": 494.5e12, "bfloat16": 989.5e12},
}


@dataclasses.dataclass(frozen=True, order=True)
class MatmulShape:
    """One ``dot_general`` as a batched matmul [B, M, K] @ [B, K, N] in ``dtype``."""
    b: int
    m: int
    k: int
    n: int
    dtype: str

    @property
    def flops(self) -> float:
        return 2.0 * self.b * self.m * self.k * self.n


def _sub_jaxprs(eqn):
    """(jaxpr, multiplicity) pairs of an equation's inner programs."""
    p = eqn.params
    name = eqn.primitive.name
    if name == "scan":
        return [(p["jaxpr"].jaxpr, int(p["length"]))]
    if name == "while":
        raise ValueError("a while loop has no static trip count: use lax.scan or fori_loop "
                         "with static bounds in the benchmarked function")
    if name == "cond":
        return [("max", [b.jaxpr for b in p["branches"]])]
    out = []
    for v in p.values():
        if hasattr(v, "eqns"):  # a Jaxpr
            out.append((v, 1))
        elif hasattr(getattr(v, "jaxpr", None), "eqns"):  # a ClosedJaxpr
            out.append((v.jaxpr, 1))
    return out


def _dot_shape(eqn) -> MatmulShape:
    lhs, rhs = (v.aval for v in eqn.invars[:2])
    (lc, rc), (lb, rb) = eqn.params["dimension_numbers"]
    b = int(np.prod([lhs.shape[i] for i in lb]))
    k = int(np.prod([lhs.shape[i] for i in lc]))
    m = int(np.prod([d for i, d in enumerate(lhs.shape) if i not in lc and i not in lb]))
    n = int(np.prod([d for i, d in enumerate(rhs.shape) if i not in rc and i not in rb]))
    return MatmulShape(b, m, k, n, str(lhs.dtype))


def dot_counts(jaxpr) -> Counter:
    """{MatmulShape: how many times one evaluation of ``jaxpr`` runs it}."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    total: Counter = Counter()
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            total[_dot_shape(eqn)] += 1
            continue
        for sub, mult in _sub_jaxprs(eqn):
            if sub == "max":  # the costlier branch of a cond
                branches = [dot_counts(b) for b in mult]
                total += max(branches, key=lambda c: sum(s.flops * v for s, v in c.items()))
                continue
            for s, v in dot_counts(sub).items():
                total[s] += v * mult
    return total


def total_flops(counts: Counter) -> float:
    return float(sum(s.flops * v for s, v in counts.items()))


UNROLL = 50  # repetitions per loop iteration: a GPU ``while`` iteration costs a round trip


def matmul_seconds(shape: MatmulShape, reps: int = 5, inner: int = 0) -> float:
    """Median seconds of one [B, M, K] @ [B, K, N] on the default device, timed as ``inner``
    dependent repetitions inside one jitted loop so that dispatch is not counted. The loop
    runs ``UNROLL`` repetitions per iteration: on a GPU each iteration of a ``while`` loop
    waits for the host, which timed the loop instead of the matmul."""
    dt = jnp.dtype(shape.dtype)
    if not inner:  # ~50 MFLOP per timed call at least, at most 2000 repetitions
        inner = int(min(2000, max(4, 5e7 / shape.flops)))
    inner = -(-inner // UNROLL) * UNROLL if inner > UNROLL else inner
    a = jax.random.normal(jax.random.PRNGKey(0), (shape.b, shape.m, shape.k), dt)
    w = jax.random.normal(jax.random.PRNGKey(1), (shape.b, shape.k, shape.n), dt) * 1e-3

    @jax.jit
    def loop(a, w):
        def body(_, acc):  # acc feeds the next product: no repetition can be skipped
            return acc + jnp.einsum("bmk,bkn->bmn", a + acc[..., :1], w)
        return lax.fori_loop(0, inner, body, jnp.zeros((shape.b, shape.m, shape.n), dt),
                             unroll=min(inner, UNROLL))

    jax.block_until_ready(loop(a, w))
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(loop(a, w))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) / inner


def matmul_bound(counts: Counter) -> dict:
    """The time the counted matmuls alone take on this device, each shape timed on its own:
    ``{"seconds", "flops", "flops_per_s", "shapes": [...]}``."""
    rows, secs = [], 0.0
    for s, v in sorted(counts.items(), key=lambda kv: -kv[0].flops * kv[1]):
        t = matmul_seconds(s)
        secs += v * t
        rows.append({"shape": [s.b, s.m, s.k, s.n], "dtype": s.dtype, "count": v,
                     "flops_per_s": s.flops / t})
    fl = total_flops(counts)
    return {"seconds": secs, "flops": fl, "flops_per_s": fl / secs if secs else float("nan"),
            "shapes": rows}


def peak_flops(device, dtype: str):
    """The card's dense peak for ``dtype``, None if the card is not in the table. A float32
    dot runs on the tensor cores as TF32 unless ``jax_default_matmul_precision`` asks for
    more, so float32 is held against the TF32 peak then."""
    table = PEAK_FLOPS.get(getattr(device, "device_kind", ""), {})
    if dtype == "float32" and jax.config.jax_default_matmul_precision in (None, "tensorfloat32"):
        return table.get("tf32")
    return table.get(dtype)


def figures(bound: dict, seconds: float, dtype: str, per: int = 1, unit: str = "call") -> dict:
    """A row's FLOP side: ``bound`` (``matmul_bound`` of one call) against the measured
    ``seconds`` of one call of ``per`` ``unit``s: FLOPs per unit, the FLOP/s achieved, the
    matmuls-alone time and ``x_bound`` = measured / that, the card's peak and ``x_peak``."""
    flops, t, tb = bound["flops"] / per, seconds / per, bound["seconds"] / per
    achieved = flops / t
    peak = peak_flops(jax.devices()[0], dtype)
    return {f"gflop_per_{unit}": flops / 1e9, "achieved_tflop_s": achieved / 1e12,
            ("bound_ms" if unit == "call" else f"bound_ms_per_{unit}"): 1e3 * tb,
            "bound_tflop_s": bound["flops_per_s"] / 1e12, "x_bound": t / tb,
            "peak_tflop_s": peak / 1e12 if peak else None,
            "x_peak": peak / achieved if peak else None, "matmuls": bound["shapes"]}
