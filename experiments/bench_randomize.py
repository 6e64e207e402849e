"""Generation throughput with and without domain randomization (``dataset.randomize``).

Generates the same trajectories (the paper protocol, 50 capsules, 5 s) four ways: C
MuJoCo and the planar ``jax`` step, each with the cable of ``sim`` and with the cables of
``dataset=randomized``, into a temporary cache. Reports trajectories/s and physics
steps/s (the simulation only, as the manifest counts it; the jax step's compilation is
excluded by a warm-up call on the same batch size), the per-trajectory cost of building
the randomized cables (MuJoCo compiles, over all cores), and the rejections by reason.

    python experiments/bench_randomize.py [--n 16] [--backends mujoco,jax] [--batch 16]
        [--repeat 3]
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import yaml


from host import cpu_model, device_name  # noqa: E402  (experiments/host.py)

from dlo_jax.config import DatasetConfig, RandomizeConfig, SimConfig  # noqa: E402
from dlo_jax.data.generate import generate  # noqa: E402
from dlo_jax.sim import randomize, tcp_path  # noqa: E402
from dlo_jax.sim.backends import make_simulator  # noqa: E402
from dlo_jax.sim.planar_jax import planar_params  # noqa: E402

PRESET = Path(__file__).resolve().parents[1] / "dlo_jax" / "conf" / "dataset" / "randomized.yaml"


def preset_ranges() -> RandomizeConfig:
    raw = yaml.safe_load(PRESET.read_text())["randomize"]
    return RandomizeConfig(**{k: tuple(v) for k, v in raw.items()})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=16, help="trajectories per run")
    ap.add_argument("--backends", default="mujoco,jax")
    ap.add_argument("--batch", type=int, default=16, help="sim.mjx_batch (jax)")
    ap.add_argument("--threads", type=int, default=0, help="sim.n_threads (C; 0 = all cores)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="alternate off / on this often (a shared host's load drifts)")
    args = ap.parse_args()
    print(json.dumps({"host": f"{cpu_model()}, {os.cpu_count()} threads", "device": device_name(),
                      "load": os.getloadavg()}))
    ranges = preset_ranges()
    for backend in args.backends.split(","):
        sim = SimConfig(backend=backend, mjx_batch=args.batch, n_threads=args.threads)
        for rand in (RandomizeConfig(), ranges) * args.repeat:
            with tempfile.TemporaryDirectory() as tmp:
                ds = DatasetConfig(name="bench", n_trajectories=args.n, shard_size=args.n,
                                   randomize=rand, cache_dir=tmp)
                ds.validate(sim)
                simulator = make_simulator(sim, ds)
                build_s = 0.0
                if backend == "jax":  # compile on this batch size, outside the timing
                    wp = tcp_path.sample_waypoints(ds, sim, range(args.n))
                    kw = {}
                    if rand.enabled:
                        kw["sims"] = randomize.trajectory_sims(
                            sim, ds, randomize.draw_params(ds, range(args.n)))
                    simulator.simulate(wp, **kw)
                if rand.enabled:  # the cables' host-side cost (compiles), measured alone
                    t0 = time.perf_counter()
                    params = randomize.draw_params(ds, range(args.n))
                    sims = randomize.trajectory_sims(sim, ds, params)
                    if backend == "mujoco":
                        simulator._models(sims)
                    else:
                        with ThreadPoolExecutor(os.cpu_count()) as pool:  # as simulate does
                            list(pool.map(planar_params, sims))
                    build_s = (time.perf_counter() - t0) / args.n
                fig = generate(sim, ds, simulator=simulator, progress=False)
                print(json.dumps({
                    "backend": backend, "randomized": rand.enabled, "n": args.n,
                    "traj_per_s": round(args.n / fig["sim_seconds"], 3),
                    "steps_per_s": round(fig["steps_per_second"]),
                    "cable_build_ms_per_traj": round(1e3 * build_s, 2),
                    "rejected": fig["rejected"]}), flush=True)


if __name__ == "__main__":
    main()
