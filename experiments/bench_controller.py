"""``ShapeController.step`` latency, as a robot loop sees it: input checks, host -> device,
the compiled MPPI step, device -> host (the returned pose is a numpy array, so every call
waits for its result). Shipped models x controller presets; the controller is reset to
the U target and fed the straight cable at rest with the TCP at its start, plus 0.1 mm of
camera noise (the step's cost does not depend on the values; the noise buffer's redraw
every L / H calls is included).

    python experiments/bench_controller.py --out DIR [--models bilstm_tracking,mlp_tracking]
        [--presets paper_sim,paper_exp,tuned] [--calls 200] [--warmup 5] [--no-results-md]

Writes ``DIR/bench_controller.json`` and appends one row per (model, preset) to the
"Controller API" table of ``benchmarks/RESULTS.md`` (device, date, versions).
"""
from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

import jax  # noqa: E402

import dlo_jax  # noqa: E402
from host import device_name  # noqa: E402  (experiments/host.py)

from dlo_jax.config import EvalConfig, RepresentationConfig, SimConfig  # noqa: E402
from dlo_jax.env import targets  # noqa: E402
from dlo_jax.sim.model import build_model, capsule_centers, chain  # noqa: E402

SECTION = "## Controller API (`experiments/bench_controller.py`)"
TABLE_HEAD = ("| date | device | model | preset (K, H, dt) | calls | median | p90 | p99 | max "
              "| compile | load | versions |\n|---|---|---|---|---|---|---|---|---|---|---|---|")


def versions() -> dict:
    v = {"python": platform.python_version(), "jax": jax.__version__, "dlo_jax": dlo_jax.__version__}
    for pkg in ("jaxlib", "flax", "numpy"):
        try:
            v[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    try:
        v["git"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                  capture_output=True, text=True).stdout.strip() or None
    except OSError:
        v["git"] = None
    return v


def bench_one(model: str, preset: str, target, start, sim, calls: int, warmup: int) -> dict:
    load0 = os.getloadavg()[0]  # other processes on the host skew a CPU figure: say so
    t0 = time.perf_counter()
    ctrl = dlo_jax.ShapeController(model, preset, sim=sim)
    build_s = time.perf_counter() - t0
    ctrl.reset(target)
    tcp = np.array([0.0, 0.0, sim.tcp_height, 0.0])
    rng = np.random.default_rng(0)
    ts = []
    for k in range(warmup + calls):
        obs = start + 1e-4 * rng.normal(size=start.shape)  # camera noise, 0.1 mm
        t1 = time.perf_counter()
        ctrl.step(obs, tcp, k * ctrl.dt)  # the cable held straight at rest: a TCP that
        # jumped to each command under it would make velocities no model has seen
        ts.append(time.perf_counter() - t1)
    ts = 1e3 * np.asarray(ts[warmup:])
    c = ctrl.config
    return {"model": model, "preset": preset, "K": c.n_samples, "H": c.horizon, "dt": c.dt,
            "model_steps_per_call": c.horizon * round(c.dt / ctrl.model_dt),
            "calls": calls, "warmup": warmup,
            "step_ms_median": float(np.median(ts)), "step_ms_p90": float(np.percentile(ts, 90)),
            "step_ms_p99": float(np.percentile(ts, 99)), "step_ms_max": float(ts.max()),
            "step_ms_mean": float(ts.mean()), "compile_s": ctrl.compile_s, "build_s": build_s,
            "load_avg_1min": [load0, os.getloadavg()[0]],
            "within_dt": bool(np.percentile(ts, 99) <= 1e3 * c.dt),
            "within_camera_25ms": bool(np.percentile(ts, 99) <= 25.0)}


def md_row(res: dict, r: dict) -> str:
    v = res["versions"]
    la = r.get("load_avg_1min")
    load = f"{la[0]:.1f} / {la[1]:.1f}" if la else "?"
    ver = f"jax {v['jax']}, dlo_jax {v['dlo_jax']} ({v.get('git') or '?'})"
    return (f"| {res['date']} | {res['device']} | `{r['model']}` | `{r['preset']}` "
            f"({r['K']}, {r['H']}, {r['dt']:g} s) | {r['calls']} | {r['step_ms_median']:.1f} ms "
            f"| {r['step_ms_p90']:.1f} ms | {r['step_ms_p99']:.1f} ms | {r['step_ms_max']:.1f} ms "
            f"| {r['compile_s']:.1f} s | {load} | {ver} |")


def append_rows(path: Path, rows: list[str]) -> None:
    """Rows go at the end of the section's table (the section is created at the end of
    the file the first time)."""
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    lines = text.splitlines()
    if SECTION not in lines:
        lines += ["", SECTION, "", "`ShapeController.step` wall time per call (median / p90 / p99 / "
                  "max over `calls` after warm-up; input checks and both transfers included); "
                  "compile = the ahead-of-time compilation in the constructor; load = the host's 1-min "
                  "load average before / after the row (on a shared CPU other processes slow it). "
                  "Raw JSON under "
                  "`raw/bench_controller_*.json`.", "", *TABLE_HEAD.splitlines()]
        end = len(lines)
    else:
        i = lines.index(SECTION)
        j = next(k for k in range(i, len(lines)) if lines[k].startswith("|"))
        end = j
        while end < len(lines) and lines[end].startswith("|"):
            end += 1
    lines[end:end] = rows
    path.write_text("\n".join(lines) + "\n")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "bench_out"))
    ap.add_argument("--models", default="bilstm_tracking,mlp_tracking")
    ap.add_argument("--presets", default="paper_sim,paper_exp,tuned")
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--results-md", default=str(ROOT / "benchmarks" / "RESULTS.md"))
    ap.add_argument("--no-results-md", action="store_true")
    args = ap.parse_args()
    if args.calls < 1 or args.warmup < 0:
        ap.error("--calls must be >= 1 and --warmup >= 0")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    sim, rep = SimConfig(), RepresentationConfig()
    idx = np.asarray(rep.node_indices())
    start = capsule_centers(build_model(sim).qpos0.copy(), chain(sim))[idx, :2]
    target = targets.u_shape_equilibrium(sim, EvalConfig(), rep).nodes[0]
    res = {"device": device_name(), "date": time.strftime("%Y-%m-%d"), "versions": versions(),
           "rows": []}
    for model in args.models.split(","):
        for preset in args.presets.split(","):
            r = bench_one(model, preset, target, start, sim, args.calls, args.warmup)
            res["rows"].append(r)
            (out / "bench_controller.json").write_text(json.dumps(res, indent=1))
            print(json.dumps(r), flush=True)
            if not args.no_results_md:  # row by row: a run cut short keeps what it measured
                append_rows(Path(args.results_md), [md_row(res, r)])


if __name__ == "__main__":
    main()
