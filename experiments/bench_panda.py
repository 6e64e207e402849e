"""Figures of the Panda in the scene (docs/robot.md): reach over the box, IK agreement and
cost, the arm moving the paper cable, dataset throughput. CPU only; prints JSON lines.

    python experiments/bench_panda.py
"""
from __future__ import annotations

import json
import time

import jax
import numpy as np

from dlo_jax import panda_kinematics as pk
from dlo_jax.config import CableConfig, DatasetConfig, SimConfig
from dlo_jax.sim import ik, tcp_path
from dlo_jax.sim.arm_plant import ArmPlant, ArmSimulator
from dlo_jax.sim.model import capsule_centers, chain


def out(**kw):
    print(json.dumps(kw), flush=True)


def reach():
    g = pk.box_poses(5)  # 625 poses
    for base in ((-0.45, 0.0, 0.0), (-0.40, 0.0, 0.0), pk.DEFAULT_BASE, (-0.35, 0.0, 0.0),
                 (-0.30, 0.0, 0.0)):
        q = pk.solve(np.broadcast_to(pk.Q_HOME, (len(g), 7)).copy(), g, base, 0.0)
        e = pk.pose_error(q, g, base, 0.0)
        s = np.linalg.svd(pk.grip_jacobian(q, base, 0.0), compute_uv=False)[:, -1]
        out(what="box reach", base=base, n_poses=len(g),
            pos_error_mm=1e3 * float(np.linalg.norm(e[:, :3], axis=-1).max()),
            sigma_min=float(s.min()),
            joint_margin_rad=float(np.minimum(q - pk.Q_MIN, pk.Q_MAX - q).min()))


def tracking_targets(sim, n, duration):
    ds = DatasetConfig(name="t", protocol="tracking", n_waypoints=12, move_time=duration / 12,
                       duration=duration, n_trajectories=n)
    return tcp_path.step_targets(ds, sim, tcp_path.sample_waypoints(ds, sim, range(n)),
                                 round(duration / sim.timestep))


def ik_figures(sim):
    targets = tracking_targets(sim, 4, 4.8)  # [4, 4800, 4]
    q0 = pk.home_qpos(tuple(sim.robot_base), sim.robot_base_yaw, (0.0, 0.0, sim.tcp_height, 0.0))
    solver = ik.MinkIK(sim, q0)
    qm, t0 = [], time.perf_counter()
    for b in range(len(targets)):
        solver.reset(q0)
        qm.append(np.stack([solver.step(t) for t in targets[b]]))
    mink_ms = 1e3 * (time.perf_counter() - t0) / targets[:, :, 0].size
    scan = ik.make_jax_ik_scan(sim)
    args = (np.broadcast_to(q0, (4, 7)).astype(np.float32),
            np.swapaxes(targets, 0, 1).astype(np.float32))
    jax.block_until_ready(scan(*args))
    t0 = time.perf_counter()
    qj = np.asarray(jax.block_until_ready(scan(*args)), np.float64)
    jax_us = 1e6 * (time.perf_counter() - t0) / targets.shape[1]
    d, lag = [], []
    for b in range(len(targets)):
        pm, _ = pk.grip_pose(qm[b], sim.robot_base, sim.robot_base_yaw)
        pj, _ = pk.grip_pose(qj[:, b], sim.robot_base, sim.robot_base_yaw)
        d.append(np.linalg.norm(pm - pj, axis=-1).max())
        lag.append(np.linalg.norm(pm - targets[b, :, :3], axis=-1).max())
    out(what="IK on tracking targets", trajectories=4, steps=targets.shape[1],
        mink_ms_per_step=mink_ms, jax_us_per_step_batch4=jax_us,
        mink_vs_jax_tcp_mm=1e3 * float(max(d)), mink_vs_target_mm=1e3 * float(max(lag)))


def plant_figures(model, gravity, n_capsules, damping):
    sim = SimConfig(model=model, robot="panda", backend="mujoco", integrator="implicitfast",
                    gravity=gravity, cable=CableConfig(n_capsules=n_capsules, damping=damping))
    plant, ch = ArmPlant(sim), chain(sim)
    targets = tracking_targets(sim, 1, 4.8)[0]
    err, grip, t_step = [], [], 0.0
    for k, t in enumerate(targets):
        t0 = time.perf_counter()
        plant.step(t)
        t_step += time.perf_counter() - t0
        tcp = plant.tcp_pose()
        err.append(np.linalg.norm(tcp[:3] - t[:3]))
        if k % 20 == 0:
            grip.append(np.linalg.norm(capsule_centers(plant.qpos[:ch.nq], ch)[0] - tcp[:3]))
    err = np.array(err)
    out(what="arm moves the cable, 4.8 s of tracking targets (12 waypoints)", model=model,
        gravity=gravity, n_capsules=n_capsules, damping=damping,
        tcp_error_max_mm=1e3 * float(err.max()), tcp_error_mean_mm=1e3 * float(err.mean()),
        grip_max_mm=1e3 * float(max(grip)), ms_per_step=1e3 * t_step / len(targets),
        finite=bool(np.isfinite(plant.qpos).all()))


def dataset_figures():
    sim = SimConfig(robot="panda", backend="mujoco", integrator="implicitfast")
    ds = DatasetConfig(name="t", n_trajectories=2)  # the paper protocol, 5 s
    simulator = ArmSimulator(sim, ds)
    wp = tcp_path.sample_waypoints(ds, sim, range(2))
    t0 = time.perf_counter()
    simulator.simulate(wp)
    dt = time.perf_counter() - t0
    out(what="dataset simulation through the arm, paper cable (50 capsules), paper protocol",
        trajectories=2, seconds=dt, steps_per_second=2 * 5000 / dt)


if __name__ == "__main__":
    reach()
    sim = SimConfig(robot="panda", backend="mujoco", integrator="implicitfast")
    ik_figures(sim)
    for args in (("planar", 0.0, 50, 1.0), ("spatial", 9.81, 50, 1.0), ("planar", 0.0, 50, 6.4e-3),
                 ("spatial", 9.81, 50, 6.4e-3)):
        plant_figures(*args)
    dataset_figures()
