"""A Hydra multirun of ``+experiment=train`` as a ranked table (the paper's grid search).

``collect(root)`` reads every job's ``train.json`` (best validation loss),
``eval_model.json`` (e_shape at 1/50/150 steps) and ``.hydra/overrides.yaml`` (the swept
values) into rows ranked by validation loss; ``write`` puts them into
``sweep_results.csv`` and ``sweep_results.md``; ``dlo_jax.plots.sweep_top_bottom`` draws
each hyperparameter against validation loss. ``experiments/sweep_report.py`` is the
command line over these, ``notebooks/03_sweep_analysis.ipynb`` the notebook.
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path


def collect(root: Path) -> list[dict]:
    """One row per job of the multirun ``root``, best validation loss first; a job whose
    loss is missing or not finite ranks last (a diverged run is a result, not an error)."""
    rows = []
    for train_json in sorted(Path(root).glob("*/train.json")):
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
    rows.sort(key=lambda r: (not ranked(r), r["val_loss"] if ranked(r) else 0))
    return rows


def ranked(row: dict) -> bool:
    """Whether the row has a finite validation loss (the ones the ranking orders)."""
    return row["val_loss"] is not None and math.isfinite(row["val_loss"])


def _num(v: str):
    try:
        return int(v)
    except ValueError:
        try:
            return float(v)
        except ValueError:
            return v.strip("'\"")


def swept(rows: list[dict]) -> list[str]:
    """The hyperparameters the rows vary over (override keys), in first-seen order."""
    keys = dict.fromkeys(k for r in rows for k in r)
    return [k for k in keys if k not in ("job", "val_loss") and not k.startswith("e_shape")]


def markdown(rows: list[dict]) -> str:
    """The ranked table as Markdown (what ``sweep_results.md`` holds)."""
    keys = ["rank"] + list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for i, r in enumerate(rows, 1):
        lines.append("| " + " | ".join(str({"rank": i, **r}.get(k, "")) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def write(rows: list[dict], out: Path) -> list[str]:
    """``sweep_results.csv`` and ``.md`` into ``out``; returns the swept hyperparameters."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    keys = ["rank"] + list(dict.fromkeys(k for r in rows for k in r))
    with open(out / "sweep_results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for i, r in enumerate(rows, 1):
            w.writerow({"rank": i, **r})
    (out / "sweep_results.md").write_text(markdown(rows))
    return swept(rows)
