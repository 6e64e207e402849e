"""A model told the cable (``model.condition``) against one that is not, on randomized data.

Trains the same biLSTM (same seed, epochs, data) twice on a ``dataset=randomized`` set,
unconditioned and conditioned on the planar cable's parameters, through the CLI
(``python -m dlo_jax.main +experiment=train ...``: the commands it prints are the ones
it runs), and collects each run's open-loop errors on the validation split, whose
trajectories are held out and so are their cables (``train.json``: e_shape / e_vel at
1 / 50 / 150 steps). Both runs share one generated dataset (the first run makes it).

    python experiments/bench_condition.py [--n 300] [--duration 4.0] [--epochs 8]
        [--hidden 64] [--layers 2] [--batch-size 256] [--lr 1e-3] [--cache DIR]
        [--out benchmarks/raw/NAME.json] [--extra OVERRIDE ...]

At the paper's size on a GPU: --n 10000 --duration 5 --epochs 50 --hidden 256 --layers 3
--batch-size 128 --lr 1e-4 --backend auto (each training resumes if the command is rerun).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


from host import cpu_model, device_name  # noqa: E402  (experiments/host.py)

from dlo_jax.data.store import versions  # noqa: E402

PLANAR_KEYS = "radius,bending_stiffness,damping,density,rest_curvature"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300, help="dataset.n_trajectories")
    ap.add_argument("--duration", type=float, default=4.0, help="dataset.duration [s]")
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--layers", type=int, default=2)
    ap.add_argument("--batch-size", type=int, default=256, help="train.batch_size")
    ap.add_argument("--lr", type=float, default=1e-3, help="train.lr")
    ap.add_argument("--rollouts", type=int, default=100, help="train.eval_rollouts")
    ap.add_argument("--backend", default="jax", help="sim.backend of the generation")
    ap.add_argument("--condition", default=PLANAR_KEYS)
    ap.add_argument("--cache", default="~/.cache/dlo_jax")
    ap.add_argument("--runs", default="outputs/bench_condition")
    ap.add_argument("--out", default=None, help="raw JSON (default: print only)")
    ap.add_argument("--extra", nargs="*", default=[], help="more CLI overrides for both runs")
    args = ap.parse_args()
    common = ["+experiment=train", "dataset=randomized", f"dataset.n_trajectories={args.n}",
              f"dataset.shard_size={min(100, args.n)}", f"dataset.duration={args.duration}",
              f"sim.backend={args.backend}", f"model.hidden={args.hidden}",
              f"model.layers={args.layers}", f"train.epochs={args.epochs}",
              f"train.batch_size={args.batch_size}", f"train.lr={args.lr:g}",
              f"train.eval_rollouts={args.rollouts}",
              f"dataset.cache_dir={args.cache}", *args.extra]
    out = {"host": f"{cpu_model()}, {os.cpu_count()} threads", "device": device_name(),
           "date": time.strftime("%Y-%m-%d %H:%M %Z"), "versions": versions(),
           "load_before": os.getloadavg(), "runs": {}}
    for name, cond in (("unconditioned", "[]"), ("conditioned", f"[{args.condition}]")):
        run_dir = Path(args.runs) / name
        cmd = [sys.executable, "-m", "dlo_jax.main", *common, f"model.condition={cond}",
               f"hydra.run.dir={run_dir}"]
        print("$", " ".join(cmd[1:]), flush=True)
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True)
        wall = time.perf_counter() - t0
        fig = json.loads((run_dir / "train.json").read_text())
        out["runs"][name] = {"command": "python " + " ".join(cmd[1:]), "wall_s": wall,
                             "condition": cond, **{k: fig.get(k) for k in (
                                 "val_loss", "final_val_loss", "final_train_loss",
                                 "samples_per_s", "n_train_trajectories",
                                 "n_val_trajectories", "n_parameters", "checkpoint_dir",
                                 "dataset_dir", "reused")},
                             "eval": fig["eval"]}
        print(json.dumps({name: out["runs"][name]["eval"]["e_shape_cm"]}), flush=True)
    out["load_after"] = os.getloadavg()
    text = json.dumps(out, indent=1)
    if args.out:
        Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
