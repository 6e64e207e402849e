"""The camera's state estimators against the truth on moving closed-loop trajectories
(issue 33, item 3; docs/observation.md, "The Kalman estimator").

1. ``record``: closed-loop trials of the shipped ``mlp_tracking`` with ``controller=hold``
   on the ``jax`` plant with exact observation (the U target and random goals), the
   capsule centres and the TCP recorded after every 20 ms model interval (cached as
   ``--cache``: the trajectories are the same for every estimator).
2. ``playback``: each estimator fed those trajectories as the closed loop feeds it (one
   ``Observer.interval`` per model interval, ``Observer.estimate`` after it) and compared
   with the true TCP-relative nodes and their velocities (the 20 ms backward difference,
   the model's dX_DLO) over every node of every sample after the first 0.5 s: mean / p95
   / max node error [mm], the mean against the marker noise, the RMS velocity error as a
   percentage of the RMS node speed. Old (``estimator=alpha_beta``) vs new (``kalman``),
   markers and markerless; also on the ``small`` dataset's paper-protocol motions where
   it is in the cache.
3. ``--closed-loop N``: N trials of the U with ``mlp_tracking`` and ``hold`` through
   ``dlo_jax.eval.driver.evaluate``: exact observation vs markers through each estimator
   (held success, the estimate's error in closed loop).

Writes ``bench_estimator_<date>.json`` under ``--out``.

    python experiments/bench_estimator.py --trials 8 --seconds 10 --closed-loop 16
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # observation_error

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from dlo_jax.config import (ControllerConfig, DatasetConfig, EvalConfig,  # noqa: E402
                            ObservationConfig, SimConfig, controller_preset, to_dict)
from dlo_jax.control.mppi import make_mppi  # noqa: E402
from dlo_jax.env import make_plant, make_task  # noqa: E402
from dlo_jax.env.plant import law_state  # noqa: E402
from dlo_jax.env.scene import Scene  # noqa: E402
from dlo_jax.eval import closed_loop, observe  # noqa: E402
from dlo_jax.eval.driver import evaluate  # noqa: E402
from dlo_jax.model.dynamics import ModelState  # noqa: E402
from dlo_jax.model.pretrained import load_pretrained  # noqa: E402
from dlo_jax.sim import tracking  # noqa: E402
from dlo_jax.stages.control import controller_step  # noqa: E402

MODEL = "mlp_tracking"
PRESET = "hold"


def _setup(task_name: str, n_trials: int, seconds: float):
    sim, ds = SimConfig(), DatasetConfig()
    ctrl = ControllerConfig.from_dict(to_dict(controller_preset(PRESET)))
    ev = EvalConfig(task=task_name, n_trials=n_trials, max_time=seconds,
                    early_stop_hold_s=seconds)
    task = make_task(sim, ds, ev, ctrl, n_trials)
    scene = Scene.from_config(sim, ds)
    plant = make_plant(dataclasses.replace(sim, backend="jax"), ds.representation,
                       scene.sample_dt, task.start)
    m = load_pretrained(MODEL)
    mppi = make_mppi(ctrl, controller_step(m, ctrl), m.params, scene)
    return sim, ds, ctrl, ev, task, scene, plant, m, mppi


def record(task_name: str, n_trials: int, seconds: float, seed: int = 0) -> dict:
    """Closed-loop trials on exact observation -> caps [B, S + 1, N, 3], tcp [B, S + 1, 8]
    after every model interval (index 0: the start), S = seconds / 0.02."""
    sim, ds, ctrl, ev, task, scene, plant, m, mppi = _setup(task_name, n_trials, seconds)
    dt = scene.sample_dt
    n_sub = round(ctrl.dt / dt)
    n_steps = int(round(seconds / ctrl.dt))
    track = tracking.law(ctrl, dt, jnp, move_z=False)
    params = m.params

    def trial(key, target):
        ps = plant.init()
        cs = mppi.init(key, ps.tcp[:4], target, params, None)

        def control(carry, i):
            ps, cs = carry
            u, cs, _ = mppi.command(cs, ModelState(ps.rel, ps.vel, ps.tcp), target, params, i)

            def interval(ps, _):
                ps = plant.advance(ps, track(law_state(ps), u))
                return ps, (plant.centers(ps.theta), ps.tcp)

            ps, rec = jax.lax.scan(interval, ps, None, length=n_sub)
            return (ps, cs), rec

        _, (caps, tcp) = jax.lax.scan(control, (ps, cs), jnp.arange(n_steps))
        caps = jnp.concatenate([plant.centers(ps.theta)[None], caps.reshape((-1,) + caps.shape[2:])])
        tcp = jnp.concatenate([ps.tcp[None], tcp.reshape((-1, 8))])
        return caps, tcp

    keys = jax.random.split(jax.random.PRNGKey(seed), n_trials)
    t0 = time.perf_counter()
    caps, tcp = jax.jit(jax.vmap(trial))(keys, jnp.asarray(task.targets, jnp.float32))
    caps, tcp = np.asarray(caps), np.asarray(tcp)
    err = np.linalg.norm(caps[:, -1][:, np.asarray(ds.representation.node_indices()), :2]
                         - task.targets, axis=-1).max(-1)
    print(f"recorded {task_name}: {n_trials} x {seconds:g} s in {time.perf_counter() - t0:.0f} s;"
          f" end max node error {100 * err.mean():.2f} cm mean", flush=True)
    return {"caps": caps.astype(np.float32), "tcp": tcp.astype(np.float32)}


def playback(caps, tcp, cfg: ObservationConfig, sim: SimConfig, rep, sample_dt: float,
             seed: int = 0, skip_s: float = 0.5, dim: int = 2) -> dict:
    """The observer fed caps [B, S, N, 3], tcp [B, S, 8] as the closed loop feeds it; the
    estimate after each interval against the truth (see the module docstring)."""
    ob = observe.make_observer(cfg, sim, rep, sample_dt, dim)
    idx = np.asarray(rep.node_indices())
    true = caps[:, :, idx, :dim] - tcp[:, :, None, :dim]  # [B, S, n, D]
    true_vel = np.diff(true, axis=1) / sample_dt  # [B, S - 1, n, D]

    pos, vel = observe.replay(ob, jax.random.PRNGKey(seed), caps, tcp)
    skip = int(round(skip_s / sample_dt))
    e_pos = np.linalg.norm(np.asarray(pos) - true[:, 1:], axis=-1)[:, skip:]
    e_vel = (np.asarray(vel) - true_vel)[:, skip:]
    speed_rms = float(np.sqrt((true_vel[:, skip:] ** 2).sum(-1).mean()))
    vel_rms = float(np.sqrt((e_vel ** 2).sum(-1).mean()))
    mean = float(1e3 * e_pos.mean())
    return {"mean_mm": round(mean, 3), "p95_mm": round(float(1e3 * np.percentile(e_pos, 95)), 3),
            "max_mm": round(float(1e3 * e_pos.max()), 3),
            "mean_over_noise": round(mean / (1e3 * cfg.noise_std), 3) if cfg.noise_std else None,
            "vel_rms_err_m_s": round(vel_rms, 4), "node_speed_rms_m_s": round(speed_rms, 4),
            "vel_err_pct_of_rms_speed": round(100 * vel_rms / speed_rms, 1)}


SETTINGS = [  # (name, ObservationConfig overrides)
    ("markers, alpha_beta (old default)", dict(kind="markers", estimator="alpha_beta")),
    ("markers, alpha_beta + predict", dict(kind="markers", estimator="alpha_beta", predict=True)),
    ("markers, kalman", dict(kind="markers", estimator="kalman")),
    ("markers, kalman, no latency compensation (held)",
     dict(kind="markers", estimator="kalman", kalman_predict=False)),
    ("markers, kalman, without the TCP prior", dict(kind="markers", estimator="kalman",
                                                    kalman_prior="none")),
    ("markers, kalman, dropout 0.1", dict(kind="markers", estimator="kalman", dropout=0.1)),
    ("markers, alpha_beta, dropout 0.1", dict(kind="markers", estimator="alpha_beta",
                                              dropout=0.1)),
    ("markerless, alpha_beta (old default)", dict(kind="markerless", estimator="alpha_beta")),
    ("markerless, kalman", dict(kind="markerless", estimator="kalman")),
]


def fit_prior(caps, tcp, sim: SimConfig, skip: int = 13):
    """Least squares of the 20 ms world displacements of points at u = 0.05..0.95 on the
    TCP's displacement (gain a) and its turn about the TCP (gain b): observe.PRIOR_A/B."""
    seg = sim.cable.length / sim.cable.n_capsules
    span = (sim.cable.n_capsules - 1) * seg
    u = np.linspace(0.05, 0.95, 19)
    m = np.asarray(observe.points_along(jnp.asarray(caps[..., :2]), u * span, seg))
    dm, dc = np.diff(m, axis=1), np.diff(tcp[..., :2], axis=1)
    dpsi = np.diff(tcp[..., 3], axis=1)
    rel = m[:, :-1] - tcp[:, :-1, None, :2]
    rot = np.stack([-rel[..., 1], rel[..., 0]], -1) * dpsi[..., None, None]
    A, B = [1.0], [1.0]
    for j in range(len(u)):
        X = np.stack([np.broadcast_to(dc, dm[:, :, j].shape)[:, skip:].reshape(-1),
                      rot[:, skip:, j].reshape(-1)], -1)
        ga, gb = np.linalg.lstsq(X, dm[:, skip:, j].reshape(-1), rcond=None)[0]
        A.append(round(float(ga), 3))
        B.append(round(float(gb), 3))
    print("PRIOR_A", A + [0.0])
    print("PRIOR_B", B + [0.0])


def closed_loop_success(n_trials: int, seconds: float, settings) -> list:
    """Held success of the U with mlp_tracking / hold: exact vs each observation."""
    sim, ds, ctrl, ev, task, scene, plant, m, mppi = _setup("u_shape", n_trials, seconds)
    keys = jax.random.split(jax.random.PRNGKey(0), n_trials)
    obs_keys = jax.random.split(jax.random.PRNGKey(0), n_trials)
    rows = []
    for name, kw in settings:
        observer = None
        if kw is not None:
            cfg = ObservationConfig(**kw)
            observer = observe.make_observer(cfg, sim, ds.representation, scene.sample_dt)
        run = evaluate(plant, mppi, ctrl, task, m.params, keys, batch=n_trials,
                       observer=observer, obs_keys=obs_keys if observer else None, desc=name)
        s = closed_loop.summarize(run.traces, ctrl.dt, ev.success_tol)
        row = {"name": name, "observation": kw, "n_held": int(s["n_held_success"]),
               "n_success": int(s["n_success"]), "n_trials": int(s["n_trials"]),
               "mean_time_s": s["mean_time_s"], "end_max_err_cm": s["end_max_err_cm"],
               "held_per_trial": s["per_trial"]["held"].tolist(),
               "wall_s_incl_compile": round(run.wall_s, 1)}
        if observer is not None:
            oe = run.traces["obs_err"]
            row["estimate_err_cm"] = {"mean": round(float(100 * oe.mean()), 3),
                                      "max": round(float(100 * oe.max()), 3)}
        rows.append(row)
        print(f"closed loop {name:40s} held {row['n_held']}/{row['n_trials']} reached "
              f"{row['n_success']}/{row['n_trials']} est err {row.get('estimate_err_cm')} "
              f"[{row['wall_s_incl_compile']} s]", flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "benchmarks/raw"))
    ap.add_argument("--cache", default="/tmp/bench_estimator_traj.npz")
    ap.add_argument("--trials", type=int, default=8, help="recorded trials per task")
    ap.add_argument("--seconds", type=float, default=10.0, help="recorded trial length")
    ap.add_argument("--dataset", default=None, help="also play a dataset (e.g. small-<hash>)")
    ap.add_argument("--closed-loop", type=int, default=0, help="trials of the U per setting")
    ap.add_argument("--closed-loop-seconds", type=float, default=30.0)
    ap.add_argument("--only", default=None, help="comma-separated setting indices")
    ap.add_argument("--fit", action="store_true", help="print the TCP prior's gains fitted "
                    "on the recorded random goals (observe.PRIOR_A, PRIOR_B) and stop")
    a = ap.parse_args()
    sim, ds = SimConfig(), DatasetConfig()
    rep = ds.representation
    cache = Path(a.cache)
    if cache.exists():
        rec = dict(np.load(cache))
    else:
        rec = {}
        for t in ("u_shape", "random_goals"):
            r = record(t, a.trials, a.seconds)
            rec[f"{t}_caps"], rec[f"{t}_tcp"] = r["caps"], r["tcp"]
        np.savez_compressed(cache, **rec)
    if a.fit:
        fit_prior(rec["random_goals_caps"], rec["random_goals_tcp"], sim)
        return
    d = jax.devices()[0]
    import mujoco
    res = {"date": time.strftime("%Y-%m-%d"), "device": getattr(d, "device_kind", str(d)),
           "cpu": _cpu(), "jax": jax.__version__, "mujoco": mujoco.__version__,
           "model": MODEL, "preset": PRESET, "trials_per_task": int(rec["u_shape_caps"].shape[0]),
           "seconds": round((rec["u_shape_caps"].shape[1] - 1) * 0.02, 2), "playback": []}
    # the U trials are held out of the TCP prior's fit (observe.PRIOR_A/B), the random
    # goals are its data
    sources = [("closed loop, U (held out)", rec["u_shape_caps"], rec["u_shape_tcp"]),
               ("closed loop, random goals (the prior's fit)", rec["random_goals_caps"],
                rec["random_goals_tcp"])]
    if a.dataset:
        import dlo_jax
        dsx = dlo_jax.load_dataset(a.dataset)
        ms = dsx.model_state()
        sources.append((f"dataset {Path(a.dataset).name}", np.asarray(dsx.capsule_pos, np.float32),
                        np.asarray(ms["tcp"], np.float32)))
    settings = SETTINGS if a.only is None else [SETTINGS[int(i)] for i in a.only.split(",")]
    for src, caps, tcp in sources:
        for name, kw in settings:
            t0 = time.perf_counter()
            r = playback(caps, tcp, ObservationConfig(**kw), sim, rep, 0.02)
            res["playback"].append({"source": src, "name": name, "observation": kw, **r})
            print(f"{src[:30]:30s} {name[:42]:42s} mean {r['mean_mm']:.2f} ({r['mean_over_noise']:.2f}x "
                  f"noise) p95 {r['p95_mm']:.2f} max {r['max_mm']:.2f} mm | vel err "
                  f"{r['vel_err_pct_of_rms_speed']:.1f} % of {r['node_speed_rms_m_s']:.3f} m/s "
                  f"[{time.perf_counter() - t0:.1f} s]", flush=True)
    # the U target held still (observation_error.u_at_rest): the noise left at rest
    from observation_error import u_at_rest
    res["u_at_rest"] = []
    for name, kw in (("markers, alpha_beta", dict(kind="markers", estimator="alpha_beta")),
                     ("markers, kalman", dict(kind="markers", estimator="kalman")),
                     ("markerless, alpha_beta", dict(kind="markerless", estimator="alpha_beta")),
                     ("markerless, kalman", dict(kind="markerless", estimator="kalman"))):
        mean, mx = u_at_rest(ObservationConfig(**kw), sim, rep, n_trials=16)
        res["u_at_rest"].append({"name": name, "mean_mm": round(float(mean), 3),
                                 "max_mm": round(float(mx), 3)})
        print(f"U at rest {name:30s} mean {mean:.2f} max {mx:.2f} mm (last second of 3 s, "
              "16 trials)", flush=True)
    if a.closed_loop:
        res["closed_loop"] = {"trials": a.closed_loop, "seconds": a.closed_loop_seconds,
                              "rows": closed_loop_success(a.closed_loop, a.closed_loop_seconds, [
                                  ("exact", None),
                                  ("markers, alpha_beta", dict(kind="markers",
                                                               estimator="alpha_beta")),
                                  ("markers, kalman", dict(kind="markers", estimator="kalman")),
                              ])}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    p = out / f"bench_estimator_cpu_{res['date']}.json"
    p.write_text(json.dumps(res, indent=1))
    print(f"wrote {p}")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip() + f", {os.cpu_count()} cores"
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    main()
