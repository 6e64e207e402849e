"""Dynamics-model benchmark: training throughput and step / rollout latency.

Training throughput is measured on synthetic data of the paper's shapes (trajectories of
251 samples x 10 nodes; the rate does not depend on the values): samples/s over timed
jitted chunks after a warm-up chunk, and the implied time of one paper epoch (8,000
trajectories x 250 samples). Latency: one model step and a 150-step rollout for batches
of 1, 200, 1024, 4096 (the controller's workload), median of repeats.

    python experiments/bench_model.py --out DIR [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


import flax.linen as nn  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402

from dlo_jax.config import ModelConfig, TrainConfig  # noqa: E402
from dlo_jax.model.dynamics import ModelState, make_dynamics  # noqa: E402
from dlo_jax.model.networks import BiLSTM  # noqa: E402
from dlo_jax.model.train import Trainer  # noqa: E402
from dlo_jax.model.train import make_optimizer as _package_optimizer  # noqa: E402
from experiments import roofline  # noqa: E402


def synthetic(n_traj, T=251, n=10, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.normal(0, 0.1, (n_traj, T, n, 2)).astype(np.float32)
    vel = rng.normal(0, 0.1, (n_traj, T, n, 2)).astype(np.float32)
    tcp = rng.normal(0, 0.1, (n_traj, T, 8)).astype(np.float32)
    return {"pos": pos, "vel": vel, "tcp": tcp}


class FlaxBiLSTM(nn.Module):
    """Reference: flax's own Bidirectional(RNN(OptimizedLSTMCell)) stack, for comparison."""
    hidden: int
    layers: int

    @nn.compact
    def __call__(self, x):
        for i in range(self.layers):
            x = nn.Bidirectional(nn.RNN(nn.OptimizedLSTMCell(self.hidden)),
                                 nn.RNN(nn.OptimizedLSTMCell(self.hidden)))(x)
        return nn.Dense(2)(x)


VARIANTS = {  # label -> network built instead of the package's for that kind
    "bilstm_flax": lambda cfg, n, dtype="float32", node_major=False, dim=2: FlaxBiLSTM(
        cfg.hidden, cfg.layers),
    # autodiff through the node loop instead of the hand-written backward pass
    "bilstm_autodiff": lambda cfg, n, dtype="float32", node_major=False, dim=2: BiLSTM(
        cfg.hidden, cfg.layers, dtype, manual_vjp=False, dim=dim),
    # the node-major layout (the controller's) trained through autodiff, and through its
    # hand-written backward (no transposes or reversed copies between the layers)
    "bilstm_node_major": lambda cfg, n, dtype="float32", node_major=False, dim=2: BiLSTM(
        cfg.hidden, cfg.layers, dtype, manual_vjp=False, node_major=True, dim=dim),
    "bilstm_node_major_vjp": lambda cfg, n, dtype="float32", node_major=False, dim=2: BiLSTM(
        cfg.hidden, cfg.layers, dtype, node_major=True, dim=dim),
    "bilstm_bf16_node_major_vjp": lambda cfg, n, dtype="float32", node_major=False, dim=2:
        BiLSTM(cfg.hidden, cfg.layers, "bfloat16", node_major=True, dim=dim),
    # bfloat16 arithmetic in training too (float32 weights and optimizer)
    "bilstm_bf16": lambda cfg, n, dtype="float32", node_major=False, dim=2: BiLSTM(
        cfg.hidden, cfg.layers, "bfloat16", dim=dim),
}


# label -> optimizer instead of the package's (the package's network)
OPTIMIZERS = {
    # the same AdamW on one flat vector of all parameters: a few big elementwise kernels
    # per step instead of a few per parameter leaf
    "bilstm_flat_adamw": lambda cfg: optax.flatten(_package_optimizer(cfg)),
}


def use_network(label):
    """Swaps in the network of a ``VARIANTS`` label (or the optimizer of an ``OPTIMIZERS``
    one); other labels are the package's kinds."""
    import dlo_jax.model.dynamics as dyn
    import dlo_jax.model.train as train_mod
    from dlo_jax.model.networks import make_network

    dyn.make_network = VARIANTS.get(label, make_network)
    train_mod.make_optimizer = OPTIMIZERS.get(label, _package_optimizer)
    return "bilstm" if label in VARIANTS or label in OPTIMIZERS else label


def median_time(f, reps):
    jax.block_until_ready(f())
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def train_roofline(tr: Trainer, carry, idx, steps_per_s: float, dtype: str) -> dict:
    """The training step's matmul FLOPs (forward and backward, counted from the chunk's
    jaxpr) against the measured ``steps_per_s`` (``roofline.figures``, per step)."""
    counts = roofline.dot_counts(jax.make_jaxpr(tr._chunk_fn)(carry, tr.data, tr.norm, idx))
    return roofline.figures(roofline.matmul_bound(counts), len(idx) / steps_per_s, dtype,
                            per=len(idx), unit="step")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "bench_out"))
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--kinds", default="bilstm,bilstm_autodiff,bilstm_flax,mlp",
                    help=f"package kinds (bilstm, mlp) or variants: {', '.join(VARIANTS)}")
    ap.add_argument("--latency", default="all",
                    help="labels whose step / rollout latency is timed too (all | none | a,b)")
    ap.add_argument("--no-roofline", action="store_true",
                    help="skip the training step's FLOP count and per-shape matmul timing")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    d = jax.devices()[0]
    res = {"device": getattr(d, "device_kind", str(d)), "date": time.strftime("%Y-%m-%d"),
           "jax": jax.__version__, "train": [], "latency": []}

    def save():
        (out / "bench_model.json").write_text(json.dumps(res, indent=1))

    q = args.quick
    for label in args.kinds.split(","):
        kind = use_network(label)
        cfg = ModelConfig(kind=kind) if not q else ModelConfig(kind=kind, hidden=16, layers=1)
        if kind == "mlp" and not q:
            cfg = ModelConfig(kind="mlp", hidden=512, layers=3)
        tcfg = TrainConfig(steps_per_call=20 if q else 200)
        st = synthetic(100 if q else 2000)
        tr = Trainer(cfg, tcfg, st, 0.02)
        carry = tr.init()
        batches = tr.epoch_batches(0)
        spc = tcfg.steps_per_call
        t0 = time.perf_counter()
        carry, _ = tr._chunk(carry, batches[:spc])
        jax.block_until_ready(carry)
        compile_s = time.perf_counter() - t0
        n_chunks = max(1, min(5, len(batches) // spc - 1))
        t0 = time.perf_counter()
        for c in range(1, n_chunks + 1):
            carry, _ = tr._chunk(carry, batches[c * spc:(c + 1) * spc])
        jax.block_until_ready(carry)
        el = time.perf_counter() - t0
        rate = n_chunks * spc * tcfg.batch_size / el
        paper_epoch = 8000 * 250
        row = {"kind": label, "model": cfg.__dict__, "batch_size": tcfg.batch_size,
               "compile_and_first_chunk_s": compile_s, "samples_per_s": rate,
               "paper_epoch_s": paper_epoch / rate,
               "paper_50_epochs_min": 50 * paper_epoch / rate / 60}
        if not args.no_roofline:
            row |= train_roofline(tr, carry, batches[:spc], rate / tcfg.batch_size,
                                  "bfloat16" if "bf16" in label else tcfg.compute_dtype)
        res["train"].append(row)
        save()
        print(json.dumps({k: v for k, v in res["train"][-1].items() if k != "matmuls"}),
              flush=True)
        if args.latency != "all" and label not in args.latency.split(","):
            continue
        velocity, step, rollout = make_dynamics(cfg, 10, 0.02)
        params = {"net": carry[0], "norm": tr.norm}
        jstep = jax.jit(step)
        jroll = jax.jit(rollout)
        for B in ([1, 8] if q else [1, 200, 1024, 4096]):
            s0 = ModelState(jnp.zeros((B, 10, 2)), jnp.zeros((B, 10, 2)), jnp.zeros((B, 8)))
            tcp1 = jnp.zeros((B, 8))
            H = 10 if q else 150
            tcps = jnp.zeros((H, B, 8))
            one = median_time(lambda: jstep(params, s0, tcp1).pos, 5 if q else 50)
            roll = median_time(lambda: jroll(params, s0, tcps).pos, 3 if q else 10)
            res["latency"].append({"kind": label, "batch": B, "step_ms": 1e3 * one,
                                   f"rollout_{H}_ms": 1e3 * roll})
            save()
            print(json.dumps(res["latency"][-1]), flush=True)


if __name__ == "__main__":
    main()
