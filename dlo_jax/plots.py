"""PNG figures a person would rather look at than read: dataset coverage, training curves.

(The rollout figure lives in ``model/evaluate.py``, the closed-loop ones in
``control/report.py``.) Every function writes one file and returns its name.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def dataset_coverage(ds, path: Path, n_shapes: int = 200) -> str:
    """TCP targets (the last waypoint of each trajectory) and a sample of final shapes."""
    plt = _plt()
    wp = np.asarray(ds.waypoints)[:, -1]  # [N, 4]
    fin = np.asarray(ds.capsule_pos[:, -1, :, :2])  # [N, n_capsules, 2]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    sc = a.scatter(wp[:, 0], wp[:, 1], c=wp[:, 3], s=4, cmap="coolwarm")
    fig.colorbar(sc, ax=a, label="psi [rad]")
    a.set(xlabel="x [m]", ylabel="y [m]", title=f"TCP targets ({len(wp)} trajectories)")
    a.set_aspect("equal")
    for s in fin[np.linspace(0, len(fin) - 1, min(n_shapes, len(fin))).astype(int)]:
        b.plot(s[:, 0], s[:, 1], lw=0.5, alpha=0.4, color="C0")
    b.set(xlabel="x [m]", ylabel="y [m]", title="final cable shapes (sample)")
    b.set_aspect("equal")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def training_curves(metrics_jsonl: Path, path: Path) -> str | None:
    """Train and validation loss per epoch from ``metrics.jsonl``."""
    if not metrics_jsonl.exists():
        return None
    rows = [json.loads(line) for line in metrics_jsonl.read_text().splitlines() if line.strip()]
    if not rows:
        return None
    plt = _plt()
    ep = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(ep, [r["train_loss"] for r in rows], "o-", label="train")
    ax.plot(ep, [r["val_loss"] for r in rows], "s-", label="validation")
    ax.set(xlabel="epoch", ylabel="loss (normalised MSE)", yscale="log", title="training")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name
