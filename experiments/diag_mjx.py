"""Diagnose MJX vs C MuJoCo at full size on one device: per-sample deviation.

    python experiments/diag_mjx.py --variant f32|f64 [--n 4 --duration 1.0]
Prints one JSON line: max deviation [mm] per recorded sample and per trajectory, the grip
error, and MJX trajectory i vs C trajectory j at the last sample.
"""
import argparse
import json
import time


ap = argparse.ArgumentParser()
ap.add_argument("--variant", default="f32")
ap.add_argument("--model", default="planar")
ap.add_argument("--n", type=int, default=4)
ap.add_argument("--duration", type=float, default=1.0)
args = ap.parse_args()

import jax  # noqa: E402

if args.variant == "f64":
    jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

from dlo_jax.config import DatasetConfig, SimConfig  # noqa: E402
from dlo_jax.sim import tcp_path  # noqa: E402
from dlo_jax.sim.backends import MjxSimulator, MujocoSimulator  # noqa: E402
from dlo_jax.sim.model import capsule_centers, chain  # noqa: E402
from dlo_jax.sim.planar_jax import JaxPlanarSimulator  # noqa: E402

sim = SimConfig(model=args.model)
ds = DatasetConfig(n_trajectories=args.n, duration=args.duration, move_time=2.0)
wp = tcp_path.sample_waypoints(ds, sim, np.arange(args.n))
ch = chain(sim)
pc = capsule_centers(MujocoSimulator(sim, ds).simulate(wp), ch)
s = MjxSimulator(sim, ds)  # float64 throughout when x64 is on
t0 = time.perf_counter()
q = s.simulate(wp)
el = time.perf_counter() - t0
pm = capsule_centers(np.asarray(q, np.float64), ch)
dev = 1e3 * np.linalg.norm(pc - pm, axis=-1).max(axis=(0, 2))
grip = 1e3 * np.linalg.norm(pm[:, :, 0] - tcp_path.pose_and_velocity(
    np.arange(pm.shape[1]) * 0.02, wp, ds.move_time)[0][..., :3], axis=-1).max(0)
# MJX trajectory i against C trajectory j at the last sample: a small off-diagonal entry
# would mean the trajectories came back in another order rather than wrong
last = 1e3 * np.linalg.norm(pm[:, None, -1] - pc[None, :, -1], axis=-1).max(-1)  # [n, n]
# the jax planar step on the same device and trajectories: the device's arithmetic alone
jx = {}
if args.model == "planar":
    pj = capsule_centers(np.asarray(JaxPlanarSimulator(sim, ds).simulate(wp), np.float64), ch)
    jx = {"jax_step_vs_c_mm": float(1e3 * np.linalg.norm(pc - pj, axis=-1).max()),
          "mjx_vs_jax_step_mm": float(1e3 * np.linalg.norm(pm - pj, axis=-1).max())}
# first sample where the deviation passes 1 mm, and the grip error then
over = np.nonzero(dev > 1.0)[0]
print(json.dumps({"variant": args.variant, "model": args.model, "dtype": str(q.dtype),
                  "seconds": el, "max_dev_mm": float(dev.max()),
                  "dev_mm_per_sample": [round(float(x), 3) for x in dev],
                  "grip_err_mm_per_sample": [round(float(x), 3) for x in grip],
                  "dev_mm_per_trajectory": [round(float(x), 3) for x in
                                            1e3 * np.linalg.norm(pc - pm, axis=-1).max(axis=(1, 2))],
                  "last_sample_mjx_i_vs_c_j_mm": np.round(last, 2).tolist(),
                  "first_sample_over_1mm": int(over[0]) if len(over) else None,
                  "finite": bool(np.isfinite(q).all()), **jx}), flush=True)
