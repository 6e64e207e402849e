"""Closed-loop results as files: control.json, traces.npz, trials.csv and PNG figures."""
from __future__ import annotations

from pathlib import Path

import numpy as np

PAPER = {"u_shape": {"success_rate": 0.93, "mean_time_s": 7.26},
         "random_goals": {"success_rate": 0.205, "mean_time_s": 13.3}}


def write(summary: dict, traces: dict, targets: np.ndarray, run_dir: Path, dt: float,
          tol: float, extra: dict, n_qpos: int = 4) -> dict:
    """Joint positions are large ([B, T, nq]): kept for the first ``n_qpos`` trials only."""
    run_dir.mkdir(parents=True, exist_ok=True)
    per = summary["per_trial"]
    arrays = {k: np.asarray(v) for k, v in traces.items()}
    if "qpos" in arrays:
        arrays["qpos"] = arrays["qpos"][:n_qpos]
    np.savez_compressed(run_dir / "traces.npz", targets=targets, dt=dt, **arrays)
    with open(run_dir / "trials.csv", "w") as f:
        f.write("trial,success,held,held_s,time_s,reason,final_max_err_cm,end_max_err_cm,"
                "nonfinite_events\n")
        for i in range(summary["n_trials"]):
            f.write(f"{i},{int(per['success'][i])},{int(per['held'][i])},{per['held_s'][i]:.2f},"
                    f"{per['time_s'][i]:.2f},"
                    f"{per['reason'][i]},{100 * per['final_max_err_m'][i]:.3f},"
                    f"{100 * per['end_max_err_m'][i]:.3f},{int(per['nonfinite_events'][i])}\n")
    figures = {k: v for k, v in summary.items() if k != "per_trial"} | extra
    try:
        plot(traces, targets, per, run_dir, dt, tol)
        figures["plots"] = ["control_errors.png", "control_times.png", "control_final.png"]
    except ImportError:  # matplotlib is a dependency; a stripped install still gets the JSON
        pass
    return figures


def plot(traces, targets, per, run_dir: Path, dt: float, tol: float, n_show: int = 4) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = 100 * np.asarray(traces["err"]).max(-1)  # [B, T+1] cm
    t = np.arange(err.shape[1]) * dt
    fig, ax = plt.subplots(figsize=(7, 4))
    for i in range(len(err)):
        ax.plot(t, err[i], lw=0.6, alpha=0.5, color="C0" if per["success"][i] else "C3")
    ax.axhline(100 * tol, color="k", ls="--", lw=1, label=f"tolerance {100 * tol:g} cm")
    ax.set(xlabel="time [s]", ylabel="max node error [cm]", yscale="log",
           title="closed loop: blue = success, red = failure")
    ax.legend()
    fig.tight_layout()
    fig.savefig(run_dir / "control_errors.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ts = per["time_s"][per["success"]]
    ax.hist(ts, bins=30, range=(0, t[-1]), color="C0")
    ax.set(xlabel="time to success [s]", ylabel="trials",
           title=f"{int(per['success'].sum())}/{len(per['success'])} succeeded")
    fig.tight_layout()
    fig.savefig(run_dir / "control_times.png", dpi=120)
    plt.close(fig)

    final = np.asarray(traces["final_nodes"])
    k = min(n_show, len(final))
    fig, axes = plt.subplots(1, k, figsize=(3.2 * k, 3.2), squeeze=False)
    for j, ax in enumerate(axes[0]):
        ax.plot(targets[j, :, 0], targets[j, :, 1], "o", mfc="none", color="C3", label="target")
        ax.plot(final[j, :, 0], final[j, :, 1], ".-", color="C0", label="cable (end)")
        ax.set_aspect("equal")
        label = ("held success" if per["held"][j] else
                 "success, not held" if per["success"][j] else per["reason"][j])
        ax.set_title(f"trial {j}: {label}, end {100 * per['end_max_err_m'][j]:.1f} cm",
                     fontsize=9)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(run_dir / "control_final.png", dpi=120)
    plt.close(fig)


def print_table(task: str, figures: dict) -> None:
    print(format_table(task, figures))


def format_table(task: str, figures: dict) -> str:
    """The closed-loop figures beside the paper's, as the console shows them."""
    paper = PAPER.get(task, {})
    rows = [("success rate", figures["success_rate"], paper.get("success_rate")),
            ("held success rate", figures["held_success_rate"], None),
            ("mean time to success [s]", figures["mean_time_s"], paper.get("mean_time_s"))]
    lines = [f"\n{task}: {figures['n_success']}/{figures['n_trials']} trials succeeded",
             f"{'':28s} {'dlo_jax':>10s} {'paper':>10s}"]
    for name, ours, ref in rows:
        o = "-" if ours is None else f"{ours:.3g}"
        r = "-" if ref is None else f"{ref:.3g}"
        lines.append(f"{name:28s} {o:>10s} {r:>10s}")
    return "\n".join(lines)

