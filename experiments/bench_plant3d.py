"""Throughput of the batched spatial ``jax`` plant (``env.plant.SpatialJaxPlant``), the
closed loop's 3D plant: trials vmapped, model intervals scanned, one compiled program,
beside the C MuJoCo plant (threads) on the same TCP commands.

Figures: cable physics steps per second (trials x intervals x steps per interval / wall
time, compile excluded) per batch size, and the jax plant's node deviation from the C
plant at the end (float32 vs float64). One JSON line per measurement on stdout, all of
them in ``--out``/bench_plant3d.json.

    python experiments/bench_plant3d.py --out DIR [--batches 1000,10000] [--intervals 50]
    python experiments/bench_plant3d.py --out DIR --quick     # tiny cable, for a CPU
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np


import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from hydra import compose, initialize_config_module  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from host import device_name  # noqa: E402  (experiments/host.py)

from dlo_jax.config import CableConfig, RepresentationConfig, SimConfig  # noqa: E402
from dlo_jax.env.plant import MujocoPlant, SpatialJaxPlant  # noqa: E402
from dlo_jax.sim import tracking  # noqa: E402

DT = 0.02


def lab_sim(quick: bool) -> tuple[SimConfig, RepresentationConfig]:
    """The lab_3d_platform scene (lab cable, gravity, 7 cm platform), or a tiny cable."""
    if quick:
        return (SimConfig(model="spatial", gravity=9.81, clamp_height=0.01,
                          cable=CableConfig(n_capsules=6, length=0.06, damping=0.01)),
                RepresentationConfig(n_nodes=2, stride=2, offset=1))
    with initialize_config_module(config_module="dlo_jax.conf", version_base=None):
        raw = OmegaConf.to_container(compose("config", ["+experiment=lab_3d_platform"]),
                                     resolve=True)
    return SimConfig.from_dict(raw["sim"]), RepresentationConfig(**raw["dataset"]["representation"])


def commands(B: int, S: int, sim: SimConfig, seed: int = 0) -> np.ndarray:
    """TCP states [B, S, 8] along the tracking law to random targets (x, y, z, psi),
    a new target every 10 intervals, as MPPI's would be; scaled to the cable's reach."""
    rng = np.random.default_rng(seed)
    s = sim.reach / 0.485
    lo, hi = np.array([0.07 * s, -0.15 * s, sim.tcp_height - 0.02 * s, -1.0]), \
        np.array([0.35 * s, 0.15 * s, sim.tcp_height + 0.07 * s, 1.0])
    tcp = np.tile([0.0, 0.0, sim.tcp_height, 0.0, 0, 0, 0, 0], (B, 1))
    out = np.empty((B, S, 8))
    for k in range(S):
        if k % 10 == 0:
            u = lo + (hi - lo) * rng.random((B, 4))
        tcp = tracking.tcp_next(tcp, u, DT, 0.1, 0.4, 1.5, move_z=True)
        out[:, k] = tcp
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--batches", default="1000,10000")
    ap.add_argument("--intervals", type=int, default=50)
    ap.add_argument("--c-trials", type=int, default=64)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    sim, rep = lab_sim(a.quick)
    batches = [4, 8] if a.quick else [int(b) for b in a.batches.split(",")]
    S = 5 if a.quick else a.intervals
    plant = SpatialJaxPlant(sim, rep, DT)
    R = plant.R
    res = {"device": device_name(), "jax": jax.__version__, "n_capsules": sim.cable.n_capsules,
           "intervals": S, "steps_per_interval": R, "runs": []}

    @jax.jit
    def run(tcps):  # [B, S, 8] -> final states, nodes [B, n, 3], ok [B]
        def one(seq):
            ps, _ = jax.lax.scan(lambda p, t: (plant.advance(p, t), None), plant.init(), seq)
            return plant.absolute_nodes(ps), ps.ok
        return jax.vmap(one)(tcps)

    for B in batches:
        cmd = jnp.asarray(commands(B, S, sim), jnp.float32)
        t0 = time.perf_counter()
        jax.block_until_ready(run(cmd))
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        nodes, ok = jax.block_until_ready(run(cmd))
        wall = time.perf_counter() - t0
        r = {"plant": "jax", "batch": B, "steps_per_s": B * S * R / wall, "wall_s": wall,
             "first_call_s": compile_s, "ok": int(np.asarray(ok).sum())}
        res["runs"].append(r)
        print(json.dumps(r), flush=True)
        (out / "bench_plant3d.json").write_text(json.dumps(res, indent=1))
    # the C plant on the first trials of the same commands, and the agreement
    Bc = min(a.c_trials, batches[0])
    seq = commands(batches[0], S, sim)[:Bc]
    c = MujocoPlant(dataclasses.replace(sim, backend="mujoco"), rep, DT)
    t0 = time.perf_counter()
    ps = c.advance(c.init(Bc), seq)
    wall = time.perf_counter() - t0
    nodes_j, _ = run(jnp.asarray(commands(batches[0], S, sim), jnp.float32))
    dev = np.linalg.norm(np.asarray(nodes_j)[:Bc] - c.absolute_nodes(ps), axis=-1)
    r = {"plant": "mujoco", "batch": Bc, "steps_per_s": Bc * S * R / wall, "wall_s": wall,
         "ok": int(ps.ok.sum()), "jax_vs_c_max_mm": float(1e3 * dev[ps.ok].max()),
         "jax_vs_c_mean_mm": float(1e3 * dev[ps.ok].mean())}
    res["runs"].append(r)
    print(json.dumps(r), flush=True)
    (out / "bench_plant3d.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
