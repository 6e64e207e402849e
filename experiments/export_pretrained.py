"""Export a trained model directory as the package's shipped pretrained model.

    python experiments/export_pretrained.py --train-json RUN/train.json --out DIR [--dtype bfloat16]

Loads the best checkpoint, evaluates it on the validation split of its dataset with the
stored (e.g. bfloat16) weights and with the float32 ones (same rollouts), and writes
``<name>.npz`` + ``<name>.card.json`` into DIR (copy them to ``dlo_jax/pretrained/``).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


import jax  # noqa: E402

from dlo_jax.data.store import load_dataset  # noqa: E402
from dlo_jax.eval import open_loop as evaluate  # noqa: E402
from dlo_jax.model.pretrained import DEFAULT_NAME, export, round_weights  # noqa: E402
from dlo_jax.model.train import load_model, split_by_trajectory  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--train-json", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--name", default=DEFAULT_NAME)
    ap.add_argument("--dtype", default="bfloat16")
    args = ap.parse_args()
    figures = json.loads(Path(args.train_json).read_text())
    model = load_model(figures["checkpoint_dir"])
    meta = model.meta
    dataset = load_dataset(meta["dataset_dir"])
    state = dataset.model_state()
    t = meta["train"]
    _, va = split_by_trajectory(state["pos"].shape[0], t["val_fraction"], t["seed"])
    val = {k: v[va] for k, v in state.items()}
    metrics = {}
    for dtype in ("float32", args.dtype):
        params = {**model.params, "net": round_weights(model.params["net"], dtype)}
        metrics[dtype], _ = evaluate.evaluate(params, model.rollout, val, 100, 150, t["seed"])
    d = jax.devices()[0]
    card = {
        "data": {**dataset.manifest["config"], "hash": meta["dataset_hash"]},
        "training_wall_s": figures.get("train_seconds_this_run"),
        "metrics": metrics[args.dtype],
        "metrics_float32": metrics["float32"],
        "train": {k: figures.get(k) for k in ("epochs", "val_loss", "samples_per_s",
                                               "train_seconds_this_run", "n_parameters",
                                               "n_train_trajectories", "n_val_trajectories")},
        "device": getattr(d, "device_kind", str(d)),
        "date": time.strftime("%Y-%m-%d"),
        "jax": jax.__version__,
    }
    path = export(model, card, args.out, args.name, args.dtype)
    print(json.dumps({"written": str(path), "bytes": path.stat().st_size,
                      "metrics": {k: {m: v[m] for m in ("e_shape_cm", "e_vel_pct")}
                                  for k, v in metrics.items()}}))


if __name__ == "__main__":
    main()
