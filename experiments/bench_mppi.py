"""MPPI step latency: one jitted ``command`` for K x H, paper-config biLSTM (and MLP).

Latency does not depend on the weights, so the networks are freshly initialised. Both
control intervals are timed: dt = 0.02 s (paper_exp: one model step per control step)
and dt = 0.2 s (paper_sim: ten).

Each row also carries the step's matmul FLOPs (counted from its jaxpr), the achieved
FLOP/s, and two references measured or known for this device (``roofline.py``): the time
the same matmuls take when each shape is timed alone (``bound_ms``, ``x_bound`` = step /
bound) and, on a known card, the dense peak (``x_peak`` = peak / achieved).

    python experiments/bench_mppi.py --out DIR [--K 20,200,1024,4096] [--H 5,8] [--dt 0.02,0.2]
"""
from __future__ import annotations

import argparse
import itertools
import json
import os
import time
from pathlib import Path

import numpy as np


import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from dlo_jax.config import ControllerConfig, ModelConfig  # noqa: E402
from dlo_jax.control.mppi import make_mppi  # noqa: E402
from dlo_jax.env.scene import Scene
import dlo_jax.model.dynamics as dyn  # noqa: E402
from dlo_jax.model.dynamics import ModelState, init_params, make_dynamics  # noqa: E402
from dlo_jax.model.train import fit_normalizer  # noqa: E402
from experiments import pallas_cell, roofline  # noqa: E402
from experiments.host import device_name  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "bench_out"))
    ap.add_argument("--K", default="20,200,1024,4096")
    ap.add_argument("--H", default="5,8")
    ap.add_argument("--dt", default="0.02,0.2")
    ap.add_argument("--kinds", default="bilstm")
    ap.add_argument("--dtypes", default="float32", help="controller.model_dtype values")
    ap.add_argument("--impls", default="batch_major",
                    help="biLSTM layouts: batch_major (training's), node_major (inference), "
                    "pallas (node_major with fused Pallas cells: experiments/pallas_cell.py)")
    ap.add_argument("--unroll", default="1", help="make_mppi unroll values of the horizon scan")
    ap.add_argument("--reps", type=int, default=20)
    ap.add_argument("--no-roofline", action="store_true",
                    help="skip the FLOP count and the per-shape matmul timing")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"device": device_name(), "date": time.strftime("%Y-%m-%d"),
           "jax": jax.__version__, "rows": []}
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100, 10, 2)).astype(np.float32)
    norm = fit_normalizer(x, x, rng.normal(size=(100, 8)).astype(np.float32))
    n = 10
    bounds = {}  # the per-shape timings, shared by rows with the same matmuls
    package_network = dyn.make_network
    for kind in args.kinds.split(","):
        mcfg = ModelConfig(kind=kind) if kind == "bilstm" else ModelConfig(kind="mlp", hidden=512)
        params = init_params(mcfg, n, norm, jax.random.PRNGKey(0))
        obs = ModelState(jnp.zeros((n, 2)) + jnp.arange(n)[:, None] * 0.05, jnp.zeros((n, 2)),
                         jnp.zeros((8,)).at[2].set(0.15))
        target = obs.pos + 0.05
        impls = args.impls.split(",") if kind == "bilstm" else ["batch_major"]
        for impl, unroll, dtype, dt, H, K in itertools.product(
                impls, (int(v) for v in args.unroll.split(",")),
                args.dtypes.split(","), (float(v) for v in args.dt.split(",")),
                (int(v) for v in args.H.split(",")), (int(v) for v in args.K.split(","))):
            if impl == "pallas":  # the node-major layer with fused Pallas cells
                dyn.make_network = pallas_cell.make_network(jax.default_backend() == "cpu")
            _, step, _ = make_dynamics(mcfg, n, 0.02, dtype, node_major=impl == "node_major")
            dyn.make_network = package_network
            c = ControllerConfig(n_samples=K, horizon=H, dt=dt, model_dtype=dtype)
            mp = make_mppi(c, step, params, Scene(n, 0.02, 0.15), unroll=unroll)
            cmd = jax.jit(mp.command)
            st = mp.init(jax.random.PRNGKey(1))
            t0 = time.perf_counter()
            u, st, _ = cmd(st, obs, target, params)
            jax.block_until_ready(u)
            compile_s = time.perf_counter() - t0
            ts = []
            for _ in range(args.reps):
                t0 = time.perf_counter()
                u, st, _ = cmd(st, obs, target, params)
                jax.block_until_ready(u)
                ts.append(time.perf_counter() - t0)
            row = {"kind": kind, "impl": impl, "unroll": unroll, "model_dtype": dtype,
                   "K": K, "H": H, "dt": dt,
                   "model_steps_per_call": H * round(dt / 0.02),
                   "step_ms_median": 1e3 * float(np.median(ts)),
                   "step_ms_p90": 1e3 * float(np.percentile(ts, 90)),
                   "compile_s": compile_s}
            if not args.no_roofline:
                counts = roofline.dot_counts(jax.make_jaxpr(mp.command)(st, obs, target, params))
                key = frozenset(counts.items())
                if key not in bounds:  # setdefault would time the matmuls again every row
                    bounds[key] = roofline.matmul_bound(counts)
                row |= roofline.figures(bounds[key], row["step_ms_median"] * 1e-3, dtype)
            res["rows"].append(row)
            (out / "bench_mppi.json").write_text(json.dumps(res, indent=1))
            print(json.dumps({k: v for k, v in row.items() if k != "matmuls"}), flush=True)


if __name__ == "__main__":
    main()
