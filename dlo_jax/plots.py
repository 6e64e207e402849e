"""PNG figures a person would rather look at than read: dataset coverage, training curves,
a sweep's hyperparameters against validation loss.

(The rollout figure lives in ``eval/open_loop.py``, the closed-loop ones in
``eval/report.py``.) Every function writes one file and returns its name.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dlo_jax.sweeps import ranked


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def dataset_coverage(ds, path: Path, n_shapes: int = 200, dpi: int = 110) -> str:
    """TCP targets (the last waypoint of each trajectory) and a sample of final shapes
    (``dpi``: the notebooks embed theirs smaller)."""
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
    fig.savefig(path, dpi=dpi)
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


def sweep_top_bottom(rows: list[dict], params: list[str], path: Path,
                     dpi: int = 110) -> str | None:
    """Each swept hyperparameter against best validation loss, the top and bottom 10 % of
    the runs marked (the paper's hyperparameter figure); ``rows`` as ``sweeps.collect``
    ranks them. None (no file) when no run has a finite loss or nothing was swept."""
    ok = [r for r in rows if ranked(r)]
    if not ok or not params:
        return None
    plt = _plt()
    n10 = max(1, len(ok) // 10)
    top, bottom = ok[:n10], ok[-n10:]
    fig, axes = plt.subplots(1, len(params), figsize=(3.2 * len(params), 3.2), squeeze=False)
    for ax, p in zip(axes[0], params):
        for group, color, label in ((ok, "0.75", "all"), (top, "C2", "top 10 %"),
                                    (bottom, "C3", "bottom 10 %")):
            xs = [r.get(p) for r in group]
            ys = [r["val_loss"] for r in group]
            ax.scatter([str(x) for x in xs], ys, s=14, color=color, label=label)
        ax.set_yscale("log")
        ax.set_xlabel(p)
    axes[0][0].set_ylabel("best validation loss")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return Path(path).name
