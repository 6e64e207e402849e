"""Collects a Hydra multirun of ``+experiment=train`` into a ranked table and a plot.

    python experiments/sweep_report.py multirun/2026-12-13/10-00-00 [--out DIR]

Reads every job's ``train.json`` (best validation loss), ``eval_model.json`` and
``.hydra/overrides.yaml`` (the swept values), writes ``sweep_results.csv`` and
``sweep_results.md`` ranked by validation loss, and ``sweep_top_bottom.png``: each swept
hyperparameter against validation loss, the top and bottom 10 % of runs highlighted (the
paper's hyperparameter figure).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path


def collect(root: Path) -> list[dict]:
    rows = []
    for train_json in sorted(root.glob("*/train.json")):
        job = train_json.parent
        fig = json.loads(train_json.read_text())
        row = {"job": job.name, "val_loss": fig.get("val_loss")}
        ov = job / ".hydra" / "overrides.yaml"
        if ov.exists():
            for line in ov.read_text().splitlines():
                line = line.strip().lstrip("- ").strip()
                if "=" in line and not line.startswith("+experiment"):
                    k, v = line.split("=", 1)
                    row[k] = _num(v)
        ev = job / "eval_model.json"
        if ev.exists():
            e = json.loads(ev.read_text())
            for k, v in e.get("e_shape_cm", {}).items():
                row[f"e_shape_cm@{k}"] = v
        rows.append(row)
    rows.sort(key=lambda r: (r["val_loss"] is None or not math.isfinite(r["val_loss"]),
                             r["val_loss"] if r["val_loss"] is not None else 0))
    return rows


def _num(v: str):
    try:
        return int(v)
    except ValueError:
        try:
            return float(v)
        except ValueError:
            return v.strip("'\"")


def write(rows: list[dict], out: Path) -> list[str]:
    out.mkdir(parents=True, exist_ok=True)
    keys = ["rank"] + list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "sweep_results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for i, r in enumerate(rows, 1):
            w.writerow({"rank": i, **r})
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for i, r in enumerate(rows, 1):
        lines.append("| " + " | ".join(str({"rank": i, **r}.get(k, "")) for k in keys) + " |")
    (out / "sweep_results.md").write_text("\n".join(lines) + "\n")
    return [k for k in keys if k not in ("rank", "job", "val_loss") and not k.startswith("e_shape")]


def plot(rows: list[dict], params: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r["val_loss"] is not None and math.isfinite(r["val_loss"])]
    if not ok or not params:
        return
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
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("multirun_dir")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    root = Path(a.multirun_dir)
    rows = collect(root)
    if not rows:
        raise SystemExit(f"{root}: no */train.json here; is it a multirun of +experiment=train?")
    out = Path(a.out) if a.out else root
    params = write(rows, out)
    plot(rows, params, out / "sweep_top_bottom.png")
    print((out / "sweep_results.md").read_text())


if __name__ == "__main__":
    main()
