"""Collects a Hydra multirun of ``+experiment=train`` into a ranked table and a plot.

    python experiments/sweep_report.py multirun/2026-12-13/10-00-00 [--out DIR]

Reads every job's ``train.json`` (best validation loss), ``eval_model.json`` and
``.hydra/overrides.yaml`` (the swept values), writes ``sweep_results.csv`` and
``sweep_results.md`` ranked by validation loss, and ``sweep_top_bottom.png``: each swept
hyperparameter against validation loss, the top and bottom 10 % of runs highlighted (the
paper's hyperparameter figure). The logic is ``dlo_jax.sweeps`` and
``dlo_jax.plots.sweep_top_bottom`` (shared with notebooks/03_sweep_analysis.ipynb).
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dlo_jax import plots, sweeps


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("multirun_dir")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    root = Path(a.multirun_dir)
    rows = sweeps.collect(root)
    if not rows:
        raise SystemExit(f"{root}: no */train.json here; is it a multirun of +experiment=train?")
    out = Path(a.out) if a.out else root
    params = sweeps.write(rows, out)
    plots.sweep_top_bottom(rows, params, out / "sweep_top_bottom.png")
    print((out / "sweep_results.md").read_text())


if __name__ == "__main__":
    main()
