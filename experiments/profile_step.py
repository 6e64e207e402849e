"""Where the milliseconds of a training step or an MPPI step go: a device trace, summed.

Traces ``--calls`` jitted calls after a warm-up call with ``jax.profiler`` and reads the
trace back (``jax.profiler.ProfileData``, no TensorBoard needed). Per step it reports the
wall time on the host, the time the device was busy (the union of its kernels' intervals),
the idle rest (launch gaps, host round-trips), the number of kernels, and the kernels
grouped by kind (gemm, fusion, copy, other) and by name, largest first.

    python experiments/profile_step.py --what train --out DIR [--dtype bfloat16]
    python experiments/profile_step.py --what mppi --K 1024 --H 8 --out DIR [--dtype bfloat16]

``train``: the paper config (3 x 256 biLSTM, batch 128) on synthetic data of the paper's
shapes, ``train.steps_per_call`` minibatches per call. ``mppi``: one ``command`` of the
biLSTM in the node-major layout. On a CPU there is no device plane: the XLA CPU client's
thunks stand in for kernels (indicative only).
"""
from __future__ import annotations

import argparse
import gzip
import json
import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path


import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax.profiler import ProfileData  # noqa: E402

from dlo_jax.config import ControllerConfig, ModelConfig, TrainConfig  # noqa: E402
from dlo_jax.control.mppi import make_mppi  # noqa: E402
from dlo_jax.env.scene import Scene
from dlo_jax.model.dynamics import ModelState, init_params, make_dynamics  # noqa: E402
from dlo_jax.model.train import Trainer, fit_normalizer  # noqa: E402
from experiments.bench_model import VARIANTS, synthetic, use_network  # noqa: E402
from experiments.host import device_name  # noqa: E402

# host-side bookkeeping events of the CPU client, not work
_CPU_SKIP = ("ThreadpoolListener", "ThunkExecutor", "end: ")


def kernel_kind(name: str) -> str:
    """gemm | copy | fusion | other, from a kernel's (or CPU thunk's) name."""
    n = name.lower()
    if any(s in n for s in ("gemm", "cutlass", "xmma", "nvjet", "cublas", "dot", "matmul")):
        return "gemm"
    if any(s in n for s in ("memcpy", "memset", "copy")):
        return "copy"
    if "fusion" in n or n.startswith(("loop_", "input_", "triton")):
        return "fusion"
    return "other"


def device_events(pd: ProfileData):
    """[(name, start_ns, duration_ns)] of the kernels on the device's streams; on a CPU,
    the XLA client's thunk events. Second value: 'device' or 'cpu'."""
    evs = []
    for plane in pd.planes:
        if plane.name.startswith("/device:"):
            for line in plane.lines:
                if line.name.startswith("Stream"):
                    evs += [(e.name, e.start_ns, e.duration_ns) for e in line.events]
    if evs:
        return evs, "device"
    for plane in pd.planes:
        if plane.name == "/host:CPU":
            for line in plane.lines:
                if line.name.startswith("tf_XLAPjRtCpuClient"):
                    evs += leaves([(e.name, e.start_ns, e.duration_ns) for e in line.events
                                   if e.duration_ns > 0 and not e.name.startswith(_CPU_SKIP)])
    return evs, "cpu"


def leaves(evs):
    """The events of one line that enclose no other (a CPU while thunk encloses its body's
    thunks: counting both would count the body twice)."""
    evs = sorted(evs, key=lambda e: (e[1], -e[2]))
    return [e for i, e in enumerate(evs)
            if not (i + 1 < len(evs) and evs[i + 1][1] < e[1] + e[2])]


def busy_ns(evs) -> float:
    """The union of the events' intervals [ns]: overlapping kernels count once."""
    total, end = 0.0, -np.inf
    for _, s, d in sorted(evs, key=lambda e: e[1]):
        if s + d <= end:
            continue
        total += s + d - max(s, end)
        end = s + d
    return total


def summarize(evs, steps: int, wall_s: float, top: int = 400) -> dict:
    """Per-step figures of the traced events (``steps`` steps in ``wall_s`` seconds)."""
    by_name = defaultdict(lambda: [0, 0.0])
    by_kind = defaultdict(lambda: [0, 0.0])
    for name, _, d in evs:
        for table, key in ((by_name, name), (by_kind, kernel_kind(name))):
            table[key][0] += 1
            table[key][1] += d
    busy = busy_ns(evs) / steps * 1e-3
    wall = wall_s / steps * 1e6
    summed = sum(d for _, _, d in evs) or 1.0

    def rows(table, n):
        out = [{"name": k[:120], "per_step": c / steps, "us_per_step": t / steps * 1e-3,
                "mean_us": t / c * 1e-3, "share": t / summed}
               for k, (c, t) in sorted(table.items(), key=lambda kv: -kv[1][1])]
        return out[:n]

    return {"steps": steps, "wall_us_per_step": wall, "busy_us_per_step": busy,
            "idle_fraction": max(0.0, 1.0 - busy / wall) if wall else None,
            "kernels_per_step": len(evs) / steps,
            "mean_kernel_us": summed / max(len(evs), 1) * 1e-3,
            "by_kind": rows(by_kind, 10), "top_kernels": rows(by_name, top)}


def trace(fn, calls: int, log_dir: Path):
    """Runs ``fn`` (blocking) ``calls`` times under the profiler -> (ProfileData, wall s)."""
    jax.profiler.start_trace(str(log_dir))
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    wall = time.perf_counter() - t0
    jax.profiler.stop_trace()
    files = sorted(log_dir.glob("**/*.xplane.pb"), key=os.path.getmtime)
    if not files:
        raise RuntimeError(f"the profiler wrote no .xplane.pb under {log_dir}")
    return ProfileData.from_file(str(files[-1])), wall


def model_config(args) -> ModelConfig:
    """The paper's biLSTM or the 3 x 512 MLP (``--quick``: 16 units, one biLSTM layer)."""
    if args.model == "mlp":
        return ModelConfig(kind="mlp", hidden=16 if args.quick else 512, layers=3)
    return ModelConfig(hidden=16, layers=1) if args.quick else ModelConfig()


def train_step(args):
    """-> (fn running one call of ``steps_per_call`` minibatches, minibatches per call,
    the compiled call)."""
    spc = args.steps_per_call
    tcfg = TrainConfig(steps_per_call=spc, compute_dtype=args.dtype)
    tr = Trainer(model_config(args), tcfg, synthetic(40 if args.quick else 2000), 0.02)
    state = {"carry": tr.init()}
    batches = tr.epoch_batches(0)[:spc]
    if len(batches) < spc:
        raise SystemExit(f"--steps-per-call {spc}: the synthetic data hold {len(batches)}")
    compiled = tr._chunk_fn.lower(state["carry"], tr.data, tr.norm, batches).compile()

    def fn():
        state["carry"], loss = compiled(state["carry"], tr.data, tr.norm, batches)
        jax.block_until_ready(loss)

    return fn, spc, compiled


def mppi_step(args):
    """-> (fn running one MPPI command, 1, the compiled command)."""
    n, cfg = 10, model_config(args)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(100, n, 2)).astype(np.float32)
    norm = fit_normalizer(x, x, rng.normal(size=(100, 8)).astype(np.float32))
    params = init_params(cfg, n, norm, jax.random.PRNGKey(0))
    _, step, _ = make_dynamics(cfg, n, 0.02, args.dtype, node_major=True)
    c = ControllerConfig(n_samples=args.K, horizon=args.H, dt=0.02, model_dtype=args.dtype)
    mp = make_mppi(c, step, params, Scene(n, 0.02, 0.15))
    obs = ModelState(jnp.zeros((n, 2)) + jnp.arange(n)[:, None] * 0.05, jnp.zeros((n, 2)),
                     jnp.zeros((8,)).at[2].set(0.15))
    state = {"st": mp.init(jax.random.PRNGKey(1))}
    target = obs.pos + 0.05
    compiled = jax.jit(mp.command).lower(state["st"], obs, target, params).compile()

    def fn():
        u, state["st"], _ = compiled(state["st"], obs, target, params)
        jax.block_until_ready(u)

    return fn, 1, compiled


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--what", choices=("train", "mppi"), required=True)
    ap.add_argument("--out", default=os.environ.get("OUT", "bench_out"))
    ap.add_argument("--model", choices=("bilstm", "mlp"), default="bilstm")
    ap.add_argument("--dtype", default="float32", help="float32 | bfloat16 arithmetic")
    ap.add_argument("--steps-per-call", type=int, default=200)
    ap.add_argument("--K", type=int, default=1024)
    ap.add_argument("--H", type=int, default=8)
    ap.add_argument("--calls", type=int, default=3)
    ap.add_argument("--variant", choices=sorted(VARIANTS), default=None,
                    help="train: an experiments/bench_model.py variant of the biLSTM")
    ap.add_argument("--hlo", action="store_true",
                    help="also write the optimized HLO (gzip): the kernels' names are its fusions")
    ap.add_argument("--quick", action="store_true", help="a tiny model (a smoke test)")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.variant:  # a bench_model variant's network stands in for the package's
        use_network(args.variant)
    t0 = time.perf_counter()
    fn, steps_per_call, compiled = (train_step if args.what == "train" else mppi_step)(args)
    compile_s = time.perf_counter() - t0  # with the setup (synthetic data, weights)
    fn()  # warm-up
    with tempfile.TemporaryDirectory() as tmp:
        pd, wall = trace(fn, args.calls, Path(tmp))
    evs, source = device_events(pd)
    if not evs:
        raise SystemExit("the trace holds no kernel events")
    res = {"what": args.what, "model": args.variant or args.model, "dtype": args.dtype,
           "device": device_name(), "date": time.strftime("%Y-%m-%d"), "jax": jax.__version__,
           "events_from": source, "compile_s": compile_s, "calls": args.calls,
           **({"batch_size": 128, "steps_per_call": steps_per_call} if args.what == "train"
              else {"K": args.K, "H": args.H})}
    res |= summarize(evs, args.calls * steps_per_call, wall)
    name = f"profile_{args.what}_{args.variant or args.model}_{args.dtype}.json"
    (out / name).write_text(json.dumps(res, indent=1))
    if args.hlo:  # the optimized program: which ops each kernel name of the trace fused
        with gzip.open(out / name.replace(".json", "_hlo.txt.gz"), "wt") as f:
            f.write(compiled.as_text())
    brief = {k: v for k, v in res.items() if k not in ("top_kernels", "by_kind")}
    print(json.dumps(brief), flush=True)
    for r in res["by_kind"]:
        print(f"  {r['name']:8s} {r['per_step']:7.1f}/step {r['us_per_step']:9.1f} us/step "
              f"mean {r['mean_us']:7.2f} us  {100 * r['share']:5.1f} %")
    for r in res["top_kernels"][:12]:
        print(f"  {r['us_per_step']:9.1f} us/step {r['per_step']:6.1f}x {r['mean_us']:7.2f} us  "
              f"{r['name'][:90]}")


if __name__ == "__main__":
    main()
