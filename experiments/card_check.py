"""Check a shipped (or candidate) model's card on this machine before shipping it.

    python experiments/card_check.py --name mlp_lab_cable [--dir DIR] [--n-traj 40] [--seed 12345]

The card's metrics were measured where the model was trained (its validation split). Here
the card's own data config simulates ``--n-traj`` fresh trajectories (dataset seed
``--seed``, so none is a training trajectory; the sim backend of this machine), and the
model's open-loop rollouts on them (100 random starts, as the card's) give
e_shape / e_vel at 1 / 50 / 150 steps beside the card's. Writes ``card_check_<name>_<device>_<date>.json``
(``--out``, default benchmarks/raw) and prints one line per horizon.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path


import jax  # noqa: E402
import numpy as np  # noqa: E402

from dlo_jax.config import DatasetConfig, SimConfig  # noqa: E402
from dlo_jax.config.base import _from_dict  # noqa: E402
from dlo_jax.data.generate import generate  # noqa: E402
from dlo_jax.data.store import load_dataset  # noqa: E402
from dlo_jax.eval import open_loop  # noqa: E402
from dlo_jax.model.pretrained import PRETRAINED_DIR, load_pretrained  # noqa: E402
from host import device_name  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--name", required=True, help="the model's name (<name>.npz + .card.json)")
    ap.add_argument("--dir", default=str(PRETRAINED_DIR), help="where the model lies")
    ap.add_argument("--n-traj", type=int, default=40)
    ap.add_argument("--seed", type=int, default=12345, help="the fresh trajectories' dataset seed")
    ap.add_argument("--horizon", type=int, default=150)
    ap.add_argument("--cache", default="/tmp/card_check_cache")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "benchmarks" / "raw"))
    args = ap.parse_args()
    card_path = Path(args.dir) / f"{args.name}.card.json"
    if not card_path.is_file():
        sys.exit(f"card_check: no card {card_path}")
    card = json.loads(card_path.read_text())
    data = card["data"]
    # the card records what was simulated, not how (content_configs zeroes the batching)
    how = {k: getattr(SimConfig(), k) for k in ("n_threads", "mjx_batch")}
    sim = _from_dict(SimConfig, {**data["sim"], **how}, "card.data.sim")
    if sim.backend == "jax" and jax.default_backend() == "cpu" and sim.model == "spatial":
        sim = dataclasses.replace(sim, backend="mujoco")  # the same physics, faster here
    ds = _from_dict(DatasetConfig, {**data["dataset"], "seed": args.seed,
                                    "n_trajectories": args.n_traj,
                                    "shard_size": min(args.n_traj, 20),
                                    "cache_dir": args.cache}, "card.data.dataset")
    t0 = time.perf_counter()
    figures = generate(sim, ds)
    gen_s = time.perf_counter() - t0
    model = load_pretrained(args.name, args.dir)
    state = load_dataset(figures["dataset_dir"]).model_state()
    n = state["pos"].shape[0]
    metrics, _ = open_loop.evaluate(model.params, model.rollout, state, 100, args.horizon, 0)
    row = {"name": args.name, "date": time.strftime("%Y-%m-%d"), "jax": jax.__version__,
           "device": device_name(),
           "data": {"dataset_seed": args.seed, "n_trajectories": args.n_traj,
                    "n_kept": int(n), "backend": sim.backend, "generate_wall_s": gen_s},
           "fresh": metrics, "card": card["metrics"], "card_device": card.get("device")}
    for h in ("1", "50", str(args.horizon)):
        print(f"{args.name} {h:>4} steps: e_shape {metrics['e_shape_cm'][h]:.4f} cm "
              f"(card {card['metrics']['e_shape_cm'].get(h, float('nan')):.4f}), e_vel "
              f"{metrics['e_vel_pct'][h]:.2f} % (card {card['metrics']['e_vel_pct'].get(h, float('nan')):.2f})")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dev = "cpu" if jax.default_backend() == "cpu" else jax.default_backend()
    path = out / f"card_check_{args.name}_{dev}_{row['date']}.json"
    path.write_text(json.dumps(row, indent=1, default=lambda o: np.asarray(o).tolist()))
    print(json.dumps({"written": str(path)}))


if __name__ == "__main__":
    main()
