"""Closed-loop success of controller variants side by side, with the learned model or the
simulator itself (``--model oracle``) as MPPI's predictor; the plant is the ``jax`` backend.

    python experiments/tune_controller.py --model oracle --trials 8 \
        --variants '[{"name": "paper"}, {"name": "small", "noise_std": [0.05, 0.05, 0, 0.3]}]'

Each variant is a dict of ``controller`` overrides on top of ``--preset`` (plus an optional
``name``). Writes ``tune_<task>_<model>.json`` under ``--out`` (one row per variant:
success rate, times, final errors, wall time) and prints a table as it goes.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from dlo_jax.config import (ControllerConfig, DatasetConfig, EvalConfig, SimConfig,  # noqa: E402
                            controller_preset, to_dict)
from dlo_jax.eval import closed_loop, targets  # noqa: E402
from dlo_jax.control.mppi import make_mppi  # noqa: E402
from dlo_jax.stages.control import controller_step  # noqa: E402
from dlo_jax.eval.plant import JaxPlant  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "tune_out"))
    ap.add_argument("--model", default="pretrained", help="oracle | pretrained (the paper-data model) | "
                    "pretrained:NAME (a shipped model, e.g. bilstm_tracking) | checkpoint dir")
    ap.add_argument("--task", default="u_shape", choices=("u_shape", "random_goals"))
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--max-time", type=float, default=30.0)
    ap.add_argument("--preset", default="paper_sim")
    ap.add_argument("--variants", default='[{"name": "preset"}]',
                    help="JSON list of controller overrides, or @file.json")
    ap.add_argument("--seed", type=int, default=0, help="the MPPI noise (controller.seed)")
    args = ap.parse_args()
    variants = json.loads(Path(args.variants[1:]).read_text() if args.variants.startswith("@")
                          else args.variants)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    sim, ds = SimConfig(), DatasetConfig()
    ev = EvalConfig(task=args.task, n_trials=args.trials, max_time=args.max_time)
    n, sample_dt = ds.representation.n_nodes, ds.record_every * sim.timestep
    plant = JaxPlant(sim, ds.representation, sample_dt)
    if args.task == "u_shape":
        targets.check_u_pose(ev, controller_preset(args.preset), sim)
        tgt, _ = targets.u_shape(sim, ds, ev)
        tgt = np.repeat(tgt, args.trials, 0)
    else:
        tgt, _ = targets.random_goals(sim, ds, ev, args.trials)
    observe, m = None, None
    if args.model == "oracle":
        from dlo_jax.eval.oracle import make_oracle

        step, observe = make_oracle(plant)
        params = jnp.zeros(())
    else:
        if args.model.split(":")[0] == "pretrained":
            from dlo_jax.model.pretrained import DEFAULT_NAME, load_pretrained

            m = load_pretrained(args.model.partition(":")[2] or DEFAULT_NAME)
        else:
            from dlo_jax.model.train import load_model

            m = load_model(args.model)
        step, params = m.step, m.params
    d = jax.devices()[0]
    res = {"device": getattr(d, "device_kind", str(d)), "date": time.strftime("%Y-%m-%d"),
           "jax": jax.__version__, "model": args.model, "task": args.task,
           "trials": args.trials, "preset": args.preset, "rows": []}
    base = to_dict(controller_preset(args.preset))  # its defaults resolved as Hydra does
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.trials)
    print(f"{'variant':28s} {'success':>8s} {'mean t':>7s} {'final max err':>13s} {'wall':>7s}")
    for v in variants:
        v = dict(v)
        name = v.pop("name", json.dumps(v))
        cfg = ControllerConfig.from_dict({**base, **v})
        vstep = step if m is None else controller_step(m, cfg)  # in controller.model_dtype
        mppi = make_mppi(cfg, vstep, params, n, sample_dt, sim.tcp_height,
                         (sim.clamp_vertex_x, 0.0), ds.reach_margin * sim.reach)
        n_steps = int(round(args.max_time / cfg.dt))
        run = closed_loop.make_jax_batch(plant, mppi, cfg, sample_dt, n_steps, observe)
        t0 = time.perf_counter()
        tr = jax.tree_util.tree_map(np.asarray, run(params, keys, jnp.asarray(tgt)))
        wall = time.perf_counter() - t0
        s = closed_loop.summarize(tr, cfg.dt, ev.success_tol)
        row = {"name": name, "controller": to_dict(cfg), "wall_s_incl_compile": wall,
               **{k: s[k] for k in s if k != "per_trial"},
               "final_max_err_cm": (100 * s["per_trial"]["final_max_err_m"]).round(2).tolist()}
        res["rows"].append(row)
        mt = f"{s['mean_time_s']:.2f}" if s["mean_time_s"] is not None else "-"
        print(f"{name:28s} {100 * s['success_rate']:7.1f}% {mt:>7s} "
              f"{s['final_max_err_cm_mean']:10.1f} cm {wall:6.1f}s", flush=True)
        (out / f"tune_{args.task}_{Path(args.model).name.replace(':', '_')}.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
