"""Closed-loop results as files: control.json, traces.npz, trials.csv and PNG figures."""
from __future__ import annotations

from pathlib import Path

import numpy as np

PAPER = {"u_shape": {"success_rate": 0.93, "mean_time_s": 7.26},
         "random_goals": {"success_rate": 0.205, "mean_time_s": 13.3}}
# The paper's lab (section 5): the U shape, 20 trials each, failure = not within 2 cm in 90 s
PAPER_LAB = {
    "lab_2d_cable": {"success_rate": 0.85, "mean_time_s": 15.7, "min_time_s": 2.1,
                     "max_time_s": 45.2, "n_trials": 20, "time_limit_s": 90.0},
    "lab_3d_platform": {"success_rate": 0.50, "mean_time_s": 28.3, "min_time_s": 10.4,
                        "max_time_s": 80.5, "n_trials": 20, "time_limit_s": 90.0},
    "lab_wire": {"success_rate": 0.60, "mean_time_s": 25.4, "min_time_s": 8.2,
                 "max_time_s": 65.3, "n_trials": 20, "time_limit_s": 90.0},
}
LAB_TABLE = "lab_table.md"


def paper_figures(task: str, scenario: str = "none") -> dict | None:
    """The paper's figures for this run: its lab scenario's for the U shape there, else
    its simulation's for the task (None for the failure modes: it gives no rates)."""
    if scenario != "none":
        return PAPER_LAB[scenario] if task == "u_shape" else None
    return PAPER.get(task)


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate k / n (95 % for z = 1.96)."""
    p = k / n
    d = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return max(0.0, float(centre - half)), min(1.0, float(centre + half))


def lab_table(scenario: str, figures: dict, time_limit_s: float) -> str:
    """Markdown: this run's figures (``control.json``'s) beside the paper's lab numbers of
    ``scenario``, held and first-crossing success with their 95 % Wilson intervals."""
    ref = PAPER_LAB[scenario]
    task = figures["task"]
    n, k, kh = figures["n_trials"], figures["n_success"], figures["n_held_success"]
    kp = round(ref["success_rate"] * ref["n_trials"])

    def num(v, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v)

    def rate(r, lo_hi):
        return f"{100 * r:.0f} % ({100 * lo_hi[0]:.0f}-{100 * lo_hi[1]:.0f} %)"

    ctrl = figures.get("controller", {}).get("name", "?")
    obs = figures.get("observation", {}).get("kind", "?")
    head = (f"# {scenario}: task {task}, controller {ctrl}, observation {obs}\n\n"
            + ("" if task == "u_shape" else
               f"The paper gives no rate for the task {task} in its lab; its column is its "
               "lab U-shape result in this scenario.\n\n"))
    rows = [("trials", str(n), str(ref["n_trials"])),
            ("time limit [s]", num(time_limit_s, "{:g}"), num(ref["time_limit_s"], "{:g}")),
            # held first: reached and kept is what a user wants; the paper counts the
            # first crossing only
            ("held success rate (95 % Wilson interval)",
             rate(kh / n, wilson_interval(kh, n)), "-"),
            ("first-crossing success rate (95 % Wilson interval)",
             rate(k / n, wilson_interval(k, n)),
             rate(ref["success_rate"], wilson_interval(kp, ref["n_trials"]))),
            ("mean time to success [s]", num(figures["mean_time_s"]), num(ref["mean_time_s"])),
            ("fastest success [s]", num(figures["min_time_s"]), num(ref["min_time_s"])),
            ("slowest success [s]", num(figures["max_time_s"]), num(ref["max_time_s"]))]
    lines = ["| | dlo_jax (simulated) | paper (lab) |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows]
    return head + "\n".join(lines) + "\n"


def write_lab_table(scenario: str, figures: dict, time_limit_s: float, run_dir: Path) -> str:
    """``lab_table`` as ``run_dir/lab_table.md``; -> its file name."""
    (Path(run_dir) / LAB_TABLE).write_text(lab_table(scenario, figures, time_limit_s))
    return LAB_TABLE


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
        c = "C0" if per["held"][i] else "C1" if per["success"][i] else "C3"
        ax.plot(t, err[i], lw=0.6, alpha=0.5, color=c)
    ax.axhline(100 * tol, color="k", ls="--", lw=1, label=f"tolerance {100 * tol:g} cm")
    ax.set(xlabel="time [s]", ylabel="max node error [cm]", yscale="log",
           title="closed loop: blue = held, orange = reached not held, red = failed")
    ax.legend()
    fig.tight_layout()
    fig.savefig(run_dir / "control_errors.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    ts = per["time_s"][per["success"]]
    ax.hist(ts, bins=30, range=(0, t[-1]), color="C0")
    ax.set(xlabel="time to success [s]", ylabel="trials",
           title=f"{int(per['held'].sum())}/{len(per['held'])} held, "
                 f"{int(per['success'].sum())} reached (first crossing)")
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


def headline(task: str, figures: dict) -> str:
    """The one line a user reads first: trials that reached the shape and held it to the
    end of their judged window, then those that only crossed the tolerance once."""
    n = figures["n_trials"]
    scenario = figures.get("scenario", "none")
    if scenario not in (None, "none"):  # the lab scenario the user ran, then its task
        task = f"{scenario} ({task})"
    return (f"{task}: {figures['n_held_success']}/{n} held, {figures['n_success']}/{n} reached"
            f" (held = within the tolerance from the first crossing {held_window(figures)})")


def held_window(figures: dict) -> str:
    """Where held success was judged to: the trial's end, or the early stop's hold."""
    hold = (figures.get("early_stop") or {}).get("hold_s")
    return ("to the trial's end" if hold is None else
            f"for {hold:g} s (eval.early_stop_hold_s) or to the trial's end")


def format_table(task: str, figures: dict) -> str:
    """The closed-loop figures beside the paper's, as the console shows them."""
    paper = (figures["paper"] if "paper" in figures else PAPER.get(task)) or {}
    rows = [("held success rate", figures["held_success_rate"], None),
            ("first-crossing success rate", figures["success_rate"], paper.get("success_rate")),
            ("mean time to success [s]", figures["mean_time_s"], paper.get("mean_time_s"))]
    lines = [f"\n{headline(task, figures)}",
             f"{'':28s} {'dlo_jax':>10s} {'paper':>10s}"]
    for name, ours, ref in rows:
        o = "-" if ours is None else f"{ours:.3g}"
        r = "-" if ref is None else f"{ref:.3g}"
        lines.append(f"{name:28s} {o:>10s} {r:>10s}")
    return "\n".join(lines)

