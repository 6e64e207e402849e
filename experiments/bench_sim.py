"""Simulator benchmark and full-size backend agreement.

Measures cable steps per second (trajectories x physics steps / wall time, compile
excluded) for MJX at several batch sizes and settings and for C MuJoCo's threaded
rollout on all host cores, in the same run; checks at full size (50 capsules, 5 s) that
MJX agrees with C MuJoCo and that the planar model agrees with the spatial plugin
reference; and times the pieces of one MJX step. Writes JSON (updated after every
measurement, so a cut-off run keeps what it measured) and markdown rows.

    python experiments/bench_sim.py --out DIR [--quick]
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

from host import cpu_model, device_name  # noqa: E402  (experiments/host.py)

from dlo_jax.config import CableConfig, DatasetConfig, SimConfig, SolverConfig  # noqa: E402
from dlo_jax.sim import tcp_path  # noqa: E402
from dlo_jax.sim.backends import MujocoSimulator, make_simulator  # noqa: E402
from dlo_jax.sim.model import capsule_centers, chain  # noqa: E402


def host_cpu() -> str:
    return f"{cpu_model()}, {os.cpu_count()} threads"


class Results:
    def __init__(self, out: Path):
        self.out = out
        self.data = {"device": device_name(), "host_cpu": host_cpu(),
                     "date": time.strftime("%Y-%m-%d"), "jax": jax.__version__,
                     "runs": [], "agreement": {}, "profile": {}}
        out.mkdir(parents=True, exist_ok=True)

    def save(self):
        (self.out / "bench_sim.json").write_text(json.dumps(self.data, indent=1))


SMALL = False  # --quick: an 8-capsule cable in a box it can reach (CPU smoke run)


def sim_cfg(**kw) -> SimConfig:
    if SMALL:
        kw["cable"] = CableConfig(n_capsules=8, length=0.08)
    return SimConfig(**kw)


def paper_ds(duration: float, n: int = 16) -> DatasetConfig:
    box = dict(x_range=(0.0, 0.02), y_range=(-0.02, 0.02)) if SMALL else {}
    return DatasetConfig(n_trajectories=n, duration=duration, move_time=min(2.0, duration), **box)


def time_simulator(sim: SimConfig, ds: DatasetConfig, batch: int, backend: str) -> dict:
    wp = tcp_path.sample_waypoints(ds, sim, np.arange(batch))
    steps = batch * round(ds.duration / sim.timestep)
    t0 = time.perf_counter()
    sim = dataclasses.replace(sim, mjx_batch=batch, backend=backend)
    s = make_simulator(sim, ds)
    if backend != "mujoco":  # compile (and first run) apart from the timed run
        s.simulate(wp)
    t1 = time.perf_counter()
    q = s.simulate(wp)
    t2 = time.perf_counter()
    return {"backend": backend, "model": sim.model, "batch": batch,
            "steps_per_second": steps / (t2 - t1), "integrator": sim.integrator,
            "solver": dataclasses.asdict(sim.solver),
            "horizon_s": ds.duration, "compile_and_first_s": t1 - t0, "run_s": t2 - t1,
            "finite": bool(np.isfinite(q).all()),
            "threads": os.cpu_count() if backend == "mujoco" else None,
            "gravity": sim.gravity}


def spatial_ds(duration: float, n: int = 16) -> DatasetConfig:
    """3D TCP targets: the paper's box with z in 0.12..0.18 m (the TCP 3 cm up and down)."""
    box = dict(x_range=(0.0, 0.02), y_range=(-0.02, 0.02), z_range=(0.145, 0.155)) if SMALL \
        else dict(z_range=(0.12, 0.18))
    return DatasetConfig(n_trajectories=n, duration=duration, move_time=min(2.0, duration), **box)


def agreement_spatial(res: Results, n: int, duration: float) -> None:
    """The spatial jax step vs C MuJoCo (the plugin reference) on 3D paths, with and
    without gravity, and the planar jax step vs C on the stress paths: max deviation [mm]."""
    out = {}
    dev = lambda a, b: 1e3 * np.linalg.norm(a - b, axis=-1).max(axis=(1, 2))  # noqa: E731
    ds = spatial_ds(duration, n)
    for g in (0.0, 9.81):
        sim = sim_cfg(model="spatial", gravity=g)
        wp = tcp_path.sample_waypoints(ds, sim, np.arange(n))
        ch = chain(sim)
        t0 = time.perf_counter()
        c = capsule_centers(MujocoSimulator(sim, ds).simulate(wp), ch)
        t1 = time.perf_counter()
        j = capsule_centers(make_simulator(dataclasses.replace(sim, backend="jax"), ds)
                            .simulate(wp).astype(np.float64), ch)
        t2 = time.perf_counter()
        d = dev(c, j)
        out[f"spatial_g{g:g}"] = {"max_mm": float(d.max()), "per_trajectory_mm": d.tolist(),
                                   "c_s": t1 - t0, "jax_s": t2 - t1,
                                   "finite": bool(np.isfinite(j).all()),
                                   "max_motion_mm": float(1e3 * np.abs(c - c[:, :1]).max()),
                                   "min_z_m": float(c[..., 2].min())}
        res.data["agreement_spatial"] = out
        res.save()
    sim = sim_cfg(model="planar")
    paths = tcp_path.stress_waypoints(sim)
    sds = tcp_path.stress_dataset(sim, duration=duration, move_time=duration / 10)
    wp = np.stack(list(paths.values()))
    ch = chain(sim)
    c = capsule_centers(MujocoSimulator(sim, sds).simulate(wp), ch)
    j = capsule_centers(make_simulator(dataclasses.replace(sim, backend="jax"), sds)
                        .simulate(wp).astype(np.float64), ch)
    out["planar_stress_mm"] = dict(zip(paths, dev(c, j).tolist()))
    res.data["agreement_spatial"] = out
    res.save()


def agreement(res: Results, n: int, duration: float, backends=("mujoco", "mjx")) -> None:
    """Max capsule deviation [mm] over all recorded times of n full-size trajectories."""
    ds = paper_ds(duration, n)
    out = {}
    pos = {}
    for model in ("planar", "spatial"):
        sim = sim_cfg(model=model)
        wp = tcp_path.sample_waypoints(ds, sim, np.arange(n))
        ch = chain(sim)
        for backend in ("mujoco", "mjx", "jax"):
            if backend != "mujoco" and (backend not in backends
                                        or (backend == "jax" and model != "planar")):
                continue
            t0 = time.perf_counter()
            q = make_simulator(dataclasses.replace(sim, backend=backend), ds).simulate(wp)
            pos[model, backend] = capsule_centers(q.astype(np.float64), ch)
            out[f"{model}_{backend}_s"] = time.perf_counter() - t0
    dev = lambda a, b: float(1e3 * np.linalg.norm(a - b, axis=-1).max())  # noqa: E731
    for model in ("planar", "spatial"):
        for b in ("mjx", "jax"):
            if (model, b) in pos:
                out[f"{model}_{b}_vs_mujoco_mm"] = dev(pos[model, b], pos[model, "mujoco"])
                out[f"{model}_{b}_finite"] = bool(np.isfinite(pos[model, b]).all())
    out["planar_vs_spatial_plugin_mm"] = dev(pos["planar", "mujoco"], pos["spatial", "mujoco"])
    out["per_trajectory_planar_vs_plugin_mm"] = [
        float(x) for x in 1e3 * np.linalg.norm(pos["planar", "mujoco"] - pos["spatial", "mujoco"],
                                                axis=-1).max(axis=(1, 2))]
    out["n_trajectories"], out["duration_s"] = n, duration
    out["max_motion_mm"] = float(1e3 * np.abs(pos["planar", "mujoco"]
                                             - pos["planar", "mujoco"][:, :1]).max())
    res.data["agreement"] = out
    res.save()


def profile(res: Results, sim: SimConfig, batch: int, reps: int = 50) -> None:
    """Time per batched call of the pieces of one mjx.step (each jitted alone)."""
    from mujoco import mjx
    from mujoco.mjx._src import forward, smooth, solver, constraint

    from dlo_jax.sim.model import build_model

    m = build_model(sim)
    mx = mjx.put_model(m)
    d = jax.vmap(lambda _: mjx.make_data(mx))(jnp.arange(batch))
    rng = np.random.default_rng(0)
    d = d.replace(qpos=jnp.asarray(rng.normal(0, 0.02, (batch, m.nq)), jnp.float32),
                  qvel=jnp.asarray(rng.normal(0, 0.1, (batch, m.nv)), jnp.float32))
    d = jax.jit(jax.vmap(lambda x: mjx.forward(mx, x)))(d)
    pieces = {
        "step": lambda x: mjx.step(mx, x),
        "fwd_position": lambda x: forward.fwd_position(mx, x),
        "fwd_velocity": lambda x: forward.fwd_velocity(mx, x),
        "fwd_acceleration": lambda x: forward.fwd_acceleration(mx, x),
        "solver": lambda x: solver.solve(mx, x),
        "euler": lambda x: forward.euler(mx, x),
        "kinematics": lambda x: smooth.kinematics(mx, x),
        "crb+factor_m": lambda x: smooth.factor_m(mx, smooth.crb(mx, x)),
        "make_constraint": lambda x: constraint.make_constraint(mx, x),
    }
    out = {"batch": batch, "model": sim.model, "ms_per_call": {}}
    for name, f in pieces.items():
        try:
            g = jax.jit(jax.vmap(f))
            jax.block_until_ready(g(d))
            t0 = time.perf_counter()
            for _ in range(reps):
                r = g(d)
            jax.block_until_ready(r)
            out["ms_per_call"][name] = 1e3 * (time.perf_counter() - t0) / reps
        except Exception as e:  # a private API moved: report, keep going
            out["ms_per_call"][name] = f"failed: {type(e).__name__}: {e}"[:200]
        res.data["profile"] = out
        res.save()
        print("profile", name, out["ms_per_call"][name], flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.environ.get("OUT", "bench_out"))
    ap.add_argument("--quick", action="store_true", help="tiny sizes (CPU smoke run)")
    ap.add_argument("--parts", default="jax,agree,agree3d,spatial,mjx,variants,c,profile")
    ap.add_argument("--agree-backends", default="mjx,jax")
    ap.add_argument("--batches", default="1024,4096,10000", help="jax/mjx batch sizes")
    args = ap.parse_args()
    global SMALL
    SMALL = args.quick
    res = Results(Path(args.out))
    parts = args.parts.split(",")
    print("device", res.data["device"], "| host", res.data["host_cpu"], flush=True)
    q = args.quick
    if "agree" in parts:
        agreement(res, n=2 if q else 16, duration=0.2 if q else 5.0,
                  backends=tuple(args.agree_backends.split(",")))
        print("agreement", json.dumps(res.data["agreement"]), flush=True)
    if "agree3d" in parts:
        agreement_spatial(res, n=2 if q else 16, duration=0.2 if q else 5.0)
        print("agreement_spatial", json.dumps(res.data["agreement_spatial"]), flush=True)
    horizon = 0.1 if q else 1.0
    ds = paper_ds(horizon)

    def record(r):
        res.data["runs"].append(r)
        res.save()
        print(json.dumps(r), flush=True)

    base = sim_cfg(model="planar")
    batches = [int(b) for b in args.batches.split(",")]
    if "jax" in parts:
        for b in ([8] if q else batches):
            record(time_simulator(base, ds, b, "jax"))
    if "spatial" in parts:
        # the spatial jax step and the threaded C rollout of the same model, same run
        sp = sim_cfg(model="spatial")
        for b in ([8] if q else [10000]):
            record(time_simulator(sp, ds, b, "jax"))
        record(time_simulator(sp, paper_ds(0.1 if q else 0.5), 16 if q else 512, "mujoco"))
    if "mjx" in parts:
        for b in ([8] if q else [1024, 4096, 10000]):
            record(time_simulator(base, ds, b, "mjx"))
    if "variants" in parts:
        b = 8 if q else 4096
        vds = paper_ds(0.1 if q else 0.5)
        for sim in (base,
                    dataclasses.replace(base, solver=SolverConfig(iterations=1, ls_iterations=4)),
                    dataclasses.replace(base, integrator="implicitfast",
                                        solver=SolverConfig(iterations=1, ls_iterations=4))):
            record(time_simulator(sim, vds, b, "mjx"))
    if "c" in parts:
        record(time_simulator(base, ds, 64 if q else 1024, "mujoco"))
        record(time_simulator(sim_cfg(model="spatial"), paper_ds(0.1 if q else 0.5),
                              16 if q else 256, "mujoco"))
    if "profile" in parts:
        profile(res, base, 8 if q else 4096)
    print(json.dumps(res.data, indent=1))


if __name__ == "__main__":
    main()
