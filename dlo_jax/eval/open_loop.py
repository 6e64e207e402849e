"""Open-loop rollout evaluation on held-out trajectories (paper, "Model Evaluation").

From a sample (trajectory i, time t0) of the validation split the model rolls out
``horizon`` steps driven by the recorded TCP states. At each step k:

    e_shape(k) = mean over rollouts and nodes of |x_true - x_pred|        [cm]
    e_vel(k)   = 100 * sum_r |v_true - v_pred|_F / sum_r |v_true|_F       [%]

(|.|_F over the nodes of one rollout; the ratio of sums stays finite when the cable is
at rest, where the paper's per-sample ratio is undefined.)
"""
from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax.config import ConfigError
from dlo_jax.model.dynamics import ModelState

REPORT_STEPS = (1, 50, 150)


def rollout_starts(n_traj: int, T: int, n: int, horizon: int, seed: int):
    if T - 1 < horizon:
        raise ConfigError(f"train.eval_horizon={horizon}: trajectories have only {T - 1} steps")
    rng = np.random.default_rng([seed, 3])
    return rng.integers(0, n_traj, n), rng.integers(0, T - horizon, n)


def errors(pos_true, pos_pred, vel_true, vel_pred):
    """[R, H, n, D] each (D = 2 or 3) -> (e_shape_cm [H], e_vel_pct [H])."""
    e_shape = 100.0 * np.linalg.norm(pos_true - pos_pred, axis=-1).mean(axis=(0, 2))
    num = np.linalg.norm((vel_true - vel_pred).reshape(*vel_true.shape[:2], -1), axis=-1).sum(0)
    den = np.linalg.norm(vel_true.reshape(*vel_true.shape[:2], -1), axis=-1).sum(0)
    return e_shape, 100.0 * num / np.maximum(den, 1e-12)


def evaluate(params, rollout, state: dict, n_rollouts: int, horizon: int, seed: int):
    """state: val-split arrays pos/vel [N, T, n, 2], tcp [N, T, 8], and for a conditioned
    model cond [N, P] (each trajectory's cable values: a rollout is told its own).
    Returns (metrics, traces)."""
    N, T = state["pos"].shape[:2]
    ii, t0 = rollout_starts(N, T, n_rollouts, horizon, seed)
    idx = t0[:, None] + np.arange(1, horizon + 1)[None]  # [R, H]
    cond = jnp.asarray(state["cond"][ii], jnp.float32) if "cond" in state else None
    s0 = ModelState(jnp.asarray(state["pos"][ii, t0]), jnp.asarray(state["vel"][ii, t0]),
                    jnp.asarray(state["tcp"][ii, t0]), cond)
    tcp_traj = jnp.asarray(np.swapaxes(state["tcp"][ii[:, None], idx], 0, 1))  # [H, R, 8]
    pred = jax.jit(rollout)(params, s0, tcp_traj)
    pos_pred = np.swapaxes(np.asarray(pred.pos), 0, 1)  # [R, H, n, 2]
    vel_pred = np.swapaxes(np.asarray(pred.vel), 0, 1)
    pos_true = state["pos"][ii[:, None], idx]
    vel_true = state["vel"][ii[:, None], idx]
    e_shape, e_vel = errors(pos_true, pos_pred, vel_true, vel_pred)
    steps = [k for k in REPORT_STEPS if k <= horizon]
    if horizon not in steps:
        steps.append(horizon)
    metrics = {
        "e_shape_cm": {str(k): float(e_shape[k - 1]) for k in steps},
        "e_vel_pct": {str(k): float(e_vel[k - 1]) for k in steps},
        "n_rollouts": int(n_rollouts),
        "horizon": int(horizon),
        "e_shape_cm_mean_over_horizon": float(e_shape.mean()),
        "e_vel_pct_mean_over_horizon": float(e_vel.mean()),
        "finite": bool(np.isfinite(pos_pred).all()),
    }
    traces = {"e_shape_cm": e_shape, "e_vel_pct": e_vel, "pos_true": pos_true,
              "pos_pred": pos_pred, "tcp": state["tcp"][ii[:, None], idx]}
    return metrics, traces


def plot(traces: dict, path: Path, n_show: int = 3, dpi: int = 110) -> None:
    """Prediction vs truth at steps 1, 50, 150 of a few rollouts, and error vs horizon
    (``dpi``: the notebooks embed theirs smaller)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    H = traces["pos_true"].shape[1]
    steps = [k for k in REPORT_STEPS if k <= H]
    fig, axes = plt.subplots(1, len(steps) + 1, figsize=(4 * (len(steps) + 1), 3.6))
    for ax, k in zip(axes, steps):
        for r in range(min(n_show, len(traces["pos_true"]))):
            tcp = traces["tcp"][r, k - 1, :2]
            for arr, style, label in ((traces["pos_true"], "-", "true"),
                                      (traces["pos_pred"], "--", "model")):
                xy = np.concatenate([tcp[None], arr[r, k - 1, :, :2] + tcp], 0)  # 3D: top view
                ax.plot(xy[:, 0], xy[:, 1], style, color=f"C{r}", alpha=0.9 if style == "--" else 0.5,
                        label=label if r == 0 else None)
        ax.set_title(f"step {k} ({k * 20} ms)")
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    axes[0].legend(loc="best", fontsize=8)
    ax = axes[-1]
    ax.plot(np.arange(1, H + 1), traces["e_shape_cm"], label="e_shape [cm]")
    ax2 = ax.twinx()
    ax2.plot(np.arange(1, H + 1), traces["e_vel_pct"], color="C3", label="e_vel [%]")
    ax.set_xlabel("rollout step")
    ax.set_ylabel("e_shape [cm]")
    ax2.set_ylabel("e_vel [%]", color="C3")
    ax.set_title("error vs horizon")
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def write(metrics: dict, traces: dict, run_dir: Path) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "eval_model.json").write_text(json.dumps(metrics, indent=1))
    np.savez_compressed(run_dir / "eval_model_curves.npz", e_shape_cm=traces["e_shape_cm"],
                        e_vel_pct=traces["e_vel_pct"])
    plot(traces, run_dir / "eval_model.png")
