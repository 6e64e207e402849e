"""Fit the controller's TCP law to the Panda's measured TCP (``controller.tcp_law=panda``).

The arm (C MuJoCo ArmPlant, the paper cable, planar) gets MPPI-like action sequences: a
random target in the controller's box and reach disk held for each 0.2 s control step,
sent through the ideal law (``sim/tracking.py``) as the mocap path, as the closed loop
does. Recorded: the measured S_TCP at every 20 ms model interval (pose, velocity the
backward difference over the interval, as the plant reports it). The prediction error of
a law: from the measured S_TCP at each control step, the law rolled open loop over the
MPPI horizon (H = 5 control steps, 50 intervals) with the actions that followed, against
the measured poses: RMS and max of the xy error [mm] and of psi [mrad]. The fit
(Nelder-Mead over time_constant, max_speed, max_angular_speed, lag) minimises the RMS xy
error plus 0.1 m/rad x the psi error on half the sequences; the figures are on the other half.

    python experiments/fit_panda_law.py [--n-seq 4] [--seconds 6]
"""
from __future__ import annotations

import argparse
import json

import numpy as np
from scipy.optimize import minimize

from dlo_jax.config import ControllerConfig, SimConfig
from dlo_jax.sim import tracking
from dlo_jax.sim.arm_plant import ArmPlant

DELTA, N_SUB, H = 0.02, 10, 5


def actions(rng, sim, ctrl, n):
    """[n, 4] random targets in the controller's box, pulled into the reach disk."""
    lo = np.array([ctrl.x_bounds[0], ctrl.y_bounds[0], sim.tcp_height, ctrl.psi_bounds[0]])
    hi = np.array([ctrl.x_bounds[1], ctrl.y_bounds[1], sim.tcp_height, ctrl.psi_bounds[1]])
    u = lo + (hi - lo) * rng.random((n, 4))
    c, reach = np.array([sim.clamp_vertex_x, 0.0]), 0.99 * 0.99 * sim.reach_xy
    d = u[:, :2] - c
    u[:, :2] = c + d * np.minimum(1.0, reach / np.linalg.norm(d, axis=1, keepdims=True))
    # half the steps small moves around the last target (MPPI mostly refines)
    for i in range(1, n):
        if rng.random() < 0.5:
            u[i] = u[i - 1] + np.array([0.03, 0.03, 0.0, 0.2]) * rng.standard_normal(4)
            u[i, 2] = sim.tcp_height
    return u


def record(sim, ctrl, u_steps):
    """-> (u per interval [I, 4], measured S_TCP [I + 1, 8])."""
    arm = ArmPlant(sim)
    track = tracking.law(ctrl, DELTA, np)
    R = round(DELTA / sim.timestep)
    cmd = np.array([0.0, 0.0, sim.tcp_height, 0, 0, 0, 0, 0])
    meas = [np.concatenate([arm.tcp_pose(), np.zeros(4)])]
    u_int = []
    for u in u_steps:
        for _ in range(N_SUB):
            new = track(cmd, u)
            for k in range(R):
                arm.step(cmd[:4] + (new[:4] - cmd[:4]) * (k + 1) / R)
            p = arm.tcp_pose()
            meas.append(np.concatenate([p, (p - meas[-1][:4]) / DELTA]))
            u_int.append(u)
            cmd = new
    return np.array(u_int), np.array(meas)


def horizon_errors(law, u_int, meas):
    """Open-loop prediction from the measured S_TCP at each control step over H steps:
    xy errors [m] and psi errors [rad], [J, H * N_SUB]."""
    starts = np.arange(0, len(u_int) - H * N_SUB + 1, N_SUB)
    s = meas[starts].copy()
    exy, epsi = [], []
    for k in range(H * N_SUB):
        s = law(s, u_int[starts + k])
        m = meas[starts + k + 1]
        exy.append(np.linalg.norm(s[:, :2] - m[:, :2], axis=-1))
        epsi.append(np.abs(s[:, 3] - m[:, 3]))
    return np.stack(exy, 1), np.stack(epsi, 1)


def make_law(p):
    tc, vmax, wmax, lag = p

    def f(s, u):
        return tracking.tcp_next_lagged(s, u, DELTA, tc, vmax, wmax, lag)
    return f


def figures(law, data):
    e = [horizon_errors(law, *d) for d in data]
    exy = np.concatenate([x for x, _ in e])
    epsi = np.concatenate([y for _, y in e])
    return {"xy_rms_mm": 1e3 * float(np.sqrt((exy ** 2).mean())),
            "xy_max_mm": 1e3 * float(exy.max()),
            "xy_first_interval_rms_mm": 1e3 * float(np.sqrt((exy[:, 0] ** 2).mean())),
            "psi_rms_mrad": 1e3 * float(np.sqrt((epsi ** 2).mean())),
            "psi_max_mrad": 1e3 * float(epsi.max())}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-seq", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    sim = SimConfig.from_dict({"robot": "panda", "backend": "mujoco", "integrator": "implicitfast"})
    ctrl = ControllerConfig()
    rng = np.random.default_rng(a.seed)
    n_steps = round(a.seconds / ctrl.dt)
    data = [record(sim, ctrl, actions(rng, sim, ctrl, n_steps)) for _ in range(a.n_seq)]
    fit_on, test_on = data[: a.n_seq // 2], data[a.n_seq // 2:]
    ideal = (ctrl.time_constant, ctrl.max_speed, ctrl.max_angular_speed, 1.0)

    def loss(p):
        if p[0] <= 0 or p[1] <= 0 or p[2] <= 0 or not 0 < p[3] <= 1:
            return 1e9
        f = figures(make_law(p), fit_on)
        return f["xy_rms_mm"] + 0.1 * f["psi_rms_mrad"]

    res = minimize(loss, np.array(ideal), method="Nelder-Mead",
                   options=dict(xatol=1e-4, fatol=1e-4, maxiter=400))
    fit = dict(zip(("time_constant", "max_speed", "max_angular_speed", "lag"),
                   (float(v) for v in res.x)))
    out = {"fit": fit, "ideal": dict(zip(fit, ideal)),
           "held_out_ideal": figures(make_law(ideal), test_on),
           "held_out_fit": figures(make_law(res.x), test_on),
           "fit_set_ideal": figures(make_law(ideal), fit_on),
           "fit_set_fit": figures(make_law(res.x), fit_on),
           "n_seq": a.n_seq, "seconds": a.seconds}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
