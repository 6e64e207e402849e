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
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np


import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from dlo_jax.config import (ControllerConfig, DatasetConfig, EvalConfig, SimConfig,  # noqa: E402
                            controller_preset, to_dict)
from dlo_jax.control.mppi import make_mppi  # noqa: E402
from dlo_jax.env import make_plant, make_task  # noqa: E402
from dlo_jax.env.oracle import make_oracle  # noqa: E402
from dlo_jax.env.scene import Scene  # noqa: E402
from dlo_jax.eval import closed_loop  # noqa: E402
from dlo_jax.eval.driver import evaluate  # noqa: E402
from dlo_jax.model.dynamics import inference_step  # noqa: E402
from dlo_jax.model.pretrained import DEFAULT_NAME, load_pretrained  # noqa: E402
from dlo_jax.model.train import load_model  # noqa: E402
from dlo_jax.stages.control import controller_step  # noqa: E402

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
    ap.add_argument("--pose-model", default="mlp_tracking",
                    help="with --model oracle: the shipped model whose equilibrium condition "
                    "gives controller.pose_prior_weight its pose (the oracle has none)")
    ap.add_argument("--start", default="straight", choices=("straight", "target"),
                    help="target: every trial starts at rest in the U target, the TCP on "
                    "eval.u_shape_pose (u_shape only): does the controller keep it?")
    ap.add_argument("--plant-sim", default="{}",
                    help="JSON of sim overrides for the plant and its targets only, e.g. "
                    "'{\"cable\": {\"youngs_modulus\": 3e6}}': a cable the model was not "
                    "trained on (model error the controller must tolerate; with --model "
                    "oracle the model is that plant, so there is none). sim.timestep is "
                    "refused: it sets the model step")
    ap.add_argument("--series", action="store_true",
                    help="also write series_<task>_<variant>.npz: each trial's max node error "
                    "[B, T] and TCP command [B, T, 4] per control step")
    args = ap.parse_args()
    variants = json.loads(Path(args.variants[1:]).read_text() if args.variants.startswith("@")
                          else args.variants)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    sim, ds = SimConfig(), DatasetConfig()
    plant_over = json.loads(args.plant_sim)
    if "timestep" in plant_over:
        raise SystemExit("--plant-sim: timestep sets the model's step, not only the plant's")
    if plant_over:  # the real cable differs from the model's: targets are its equilibria
        base_sim = to_dict(sim)
        for k, v in plant_over.items():
            base_sim[k] = {**base_sim[k], **v} if isinstance(v, dict) else v
        sim = SimConfig.from_dict(base_sim)
    # whole trials (no early stop): "held" is judged to each trial's end
    ev = EvalConfig(task=args.task, n_trials=args.trials, max_time=args.max_time,
                    early_stop_hold_s=args.max_time)
    if args.start == "target" and args.task != "u_shape":
        raise SystemExit("--start target: only with --task u_shape")
    task = make_task(sim, ds, ev, controller_preset(args.preset), args.trials)
    if args.start == "target":  # the plants start at rest in the U, the TCP on its pose
        u = task.equilibrium
        task = dataclasses.replace(task, start=(u.qpos, u.pose[0]))
    scene = Scene.from_config(sim, ds)
    plant = make_plant(dataclasses.replace(sim, backend="jax"), ds.representation,
                       scene.sample_dt, task.start)
    observe, m = None, None
    if args.model == "oracle":
        step, observe = make_oracle(plant)
        params = jnp.zeros(())
    else:
        if args.model.split(":")[0] == "pretrained":
            m = load_pretrained(args.model.partition(":")[2] or DEFAULT_NAME)
        else:
            m = load_model(args.model)
        step, params = m.step, m.params
    pose_model = None
    if m is None:
        pm = load_pretrained(args.pose_model)
        pose_model = (inference_step(pm, "float32"), pm.params)
    d = jax.devices()[0]
    res = {"device": getattr(d, "device_kind", str(d)), "date": time.strftime("%Y-%m-%d"),
           "jax": jax.__version__, "model": args.model, "task": args.task,
           "trials": args.trials, "preset": args.preset, "start": args.start,
           "plant_sim": plant_over, "rows": []}
    base = to_dict(controller_preset(args.preset))  # its defaults resolved as Hydra does
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.trials)
    print(f"{'variant':28s} {'held':>6s} {'reached':>8s} {'mean t':>7s} {'end max err':>12s} "
          f"{'max err after':>13s} {'wall':>7s}")
    for v in variants:
        v = dict(v)
        name = v.pop("name", json.dumps(v))
        cfg = ControllerConfig.from_dict({**base, **v})
        vstep = step if m is None else controller_step(m, cfg)  # in controller.model_dtype
        # the equilibrium pose's search asks a learned model (with the oracle: --pose-model)
        mppi = make_mppi(cfg, vstep, params, scene, pose_model=pose_model)
        run = evaluate(plant, mppi, cfg, task, params, keys, batch=args.trials,
                       observe=observe, desc=name)
        tr, wall = run.traces, run.wall_s
        s = closed_loop.summarize(tr, cfg.dt, ev.success_tol)
        pt = s["per_trial"]
        # the worst node error from each trial's first success on (the whole trial when
        # started at the target): what "held" is judged on
        err = tr["err"].max(-1)
        after = np.where(np.arange(err.shape[1])[None] >= np.nan_to_num(
            pt["time_s"] / cfg.dt, nan=err.shape[1])[:, None], err, 0.0).max(1)
        row = {"name": name, "controller": to_dict(cfg), "wall_s_incl_compile": wall,
               **{k: s[k] for k in s if k != "per_trial"},
               "final_max_err_cm": (100 * pt["final_max_err_m"]).round(2).tolist(),
               "end_max_err_cm_per_trial": (100 * pt["end_max_err_m"]).round(2).tolist(),
               "max_err_after_first_success_cm": (100 * after).round(2).tolist(),
               "held_per_trial": pt["held"].tolist()}
        res["rows"].append(row)
        if args.series:
            np.savez_compressed(out / f"series_{args.task}_{name}.npz", err_max=err,
                                action=tr["action"], held=pt["held"], dt=cfg.dt)
        mt = f"{s['mean_time_s']:.2f}" if s["mean_time_s"] is not None else "-"
        print(f"{name:28s} {s['n_held_success']:3d}/{s['n_trials']:<2d} {s['n_success']:4d}/"
              f"{s['n_trials']:<3d} {mt:>7s} {s['end_max_err_cm']['mean']:9.2f} cm "
              f"{100 * after.max():10.2f} cm {wall:6.1f}s", flush=True)
        tag = ("_from_target" if args.start == "target" else "") + ("_mismatch" if plant_over else "")
        (out / f"tune_{args.task}{tag}_{Path(args.model).name.replace(':', '_')}.json").write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
