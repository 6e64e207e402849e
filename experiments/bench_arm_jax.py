"""The one-way JAX arm plant against the coupled C MuJoCo ArmPlant on the same targets.

The paper cable (50 capsules, planar) held by the Panda; targets: MPPI-like action
sequences through the ideal tracking law (``fit_panda_law.actions``, the closed loop's
mocap path) and the tracking protocol's paths. Coupled: ``ArmPlant`` (mink -> servos ->
mj_step, arm and cable one system). One-way: ``sim.arm_jax.make_one_way_rollout`` (JAX
DLS IK -> servo model -> grip pose -> planar jax cable step), servo model and ideal
servo. Also the ideal TCP (no arm: the cable's TCP is the mocap target itself), the
error the arm makes at all. Figures every 20 ms: the TCP position [mm], the capsule
centres (max over the cable) [mm].

    python experiments/bench_arm_jax.py [--n-seq 3] [--seconds 4] [--targets tracking]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fit_panda_law import actions  # noqa: E402

from dlo_jax.config import ControllerConfig, DatasetConfig, SimConfig  # noqa: E402
from dlo_jax.sim import tcp_path, tracking  # noqa: E402
from dlo_jax.sim.arm_jax import make_one_way_rollout  # noqa: E402
from dlo_jax.sim.arm_plant import ArmPlant  # noqa: E402
from dlo_jax.sim.model import cable_only, capsule_centers, chain  # noqa: E402
from dlo_jax.sim.planar_jax import make_step, planar_params  # noqa: E402

R = 20


def law_path(sim, ctrl, u_steps):
    """Physics-step mocap targets [T, 4] of actions held 0.2 s each through the law."""
    track = tracking.law(ctrl, 0.02, np)
    cmd = np.array([0.0, 0.0, sim.tcp_height, 0, 0, 0, 0, 0])
    out = []
    for u in u_steps:
        for _ in range(round(ctrl.dt / 0.02)):
            new = track(cmd, u)
            out += [cmd[:4] + (new[:4] - cmd[:4]) * (k + 1) / R for k in range(R)]
            cmd = new
    return np.array(out)


def coupled(sim, targets):
    arm, ch = ArmPlant(sim), chain(sim)
    tcp, caps = [], []
    for k, t in enumerate(targets):
        arm.step(t)
        if (k + 1) % R == 0:
            tcp.append(arm.tcp_pose())
            caps.append(capsule_centers(arm.qpos[:ch.nq], ch)[:, :2])
    return np.array(tcp), np.array(caps)


def ideal_tcp(sim, targets):


    step = make_step(planar_params(cable_only(sim)))

    @jax.jit
    def run(tg):
        def body(c, t):
            c = step(*c, t[jnp.asarray([0, 1, 3])])
            return c, c[0]
        z = jnp.zeros((chain(sim).nq,), jnp.float32)
        return jax.lax.scan(body, (z, z), tg)[1][R - 1::R]
    return np.asarray(run(jnp.asarray(targets, jnp.float32)), np.float64)


def stats(e_tcp, e_node):
    """[mm] figures of the TCP and max-over-capsules node errors (every 20 ms); samples
    where a cable went non-finite are counted, not averaged."""
    bad = ~np.isfinite(e_node)
    return {"tcp_mm_max": 1e3 * e_tcp.max(), "tcp_mm_mean": 1e3 * e_tcp.mean(),
            "node_mm_max": 1e3 * np.nanmax(e_node), "node_mm_mean": 1e3 * np.nanmean(e_node),
            "node_mm_median": 1e3 * float(np.nanmedian(e_node)),
            "n_nonfinite_samples": int(bad.sum()), "n_samples": int(bad.size)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-seq", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--targets", choices=("actions", "sideways_first", "tracking"),
                    default="actions", help="MPPI-like actions through the law (the first "
                    "0.4 s sideways: sideways_first), or the tracking protocol's paths")
    ap.add_argument("--grip-timeconst", type=float, default=None,
                    help="sim.grip_solref's timeconst (default: the config's 0.002 s)")
    a = ap.parse_args()
    extra = {} if a.grip_timeconst is None else {"grip_solref": [a.grip_timeconst, 1.0]}
    sim = SimConfig.from_dict({"robot": "panda", "backend": "mujoco", "integrator": "implicitfast",
                               **extra})
    ctrl, ch = ControllerConfig(), chain(sim)
    if a.targets in ("actions", "sideways_first"):
        rng = np.random.default_rng(1)
        acts = [actions(rng, sim, ctrl, round(a.seconds / ctrl.dt)) for _ in range(a.n_seq)]
        if a.targets == "sideways_first":
            # 0.4 s sideways first: the straight cable pushed towards the clamp buckles to
            # a side that differences of a micrometre decide; bent first, it is decided
            for i, u in enumerate(acts):
                side = 1.0 if i % 2 == 0 else -1.0
                u[:2] = [0.05, 0.1 * side, sim.tcp_height, -0.2 * side]
        seqs = [law_path(sim, ctrl, u) for u in acts]
    else:  # the tracking protocol's paths (the datasets')
        ds = DatasetConfig.from_dict({"protocol": "tracking", "n_waypoints": 4,
                                      "move_time": a.seconds / 4, "duration": a.seconds}, sim)
        seqs = list(tcp_path.step_targets(ds, sim, tcp_path.sample_waypoints(
            ds, sim, range(a.n_seq)), round(a.seconds / sim.timestep)))
    t0 = time.perf_counter()
    ref = [coupled(sim, s) for s in seqs]
    t_c = time.perf_counter() - t0
    tg = jnp.asarray(np.stack(seqs, 1), jnp.float32)  # [T, B, 4]
    out = {"targets": a.targets, "n_seq": a.n_seq, "seconds": a.seconds, "grip_solref": list(sim.grip_solref),
           "coupled_wall_s": t_c}
    for servo in ("model", "ideal"):
        roll = make_one_way_rollout(sim, servo, R)
        tcp, th = roll(tg)
        t0 = time.perf_counter()
        tcp, th = (np.asarray(x, np.float64) for x in roll(tg))
        out[f"one_way_{servo}_wall_s"] = time.perf_counter() - t0
        e_tcp, e_node = [], []
        for b, (r_tcp, r_caps) in enumerate(ref):
            c = capsule_centers(th[:, b], ch)[..., :2]
            e_tcp.append(np.linalg.norm(tcp[:, b, :2] - r_tcp[:, :2], axis=-1))
            e_node.append(np.linalg.norm(c - r_caps, axis=-1).max(-1))
        out[f"one_way_{servo}_node_mm_max_per_seq"] = [1e3 * float(e.max()) for e in e_node]
        out[f"one_way_{servo}_node_mm_median_per_seq"] = [1e3 * float(np.median(e)) for e in e_node]
        e_tcp, e_node = np.concatenate(e_tcp), np.concatenate(e_node)
        out[f"one_way_{servo}"] = stats(e_tcp, e_node)
    e_tcp, e_node = [], []
    for s, (r_tcp, r_caps) in zip(seqs, ref):
        th = ideal_tcp(sim, s)
        c = capsule_centers(th, ch)[..., :2]
        e_tcp.append(np.linalg.norm(s[R - 1::R, :2] - r_tcp[:, :2], axis=-1))
        e_node.append(np.linalg.norm(c - r_caps, axis=-1).max(-1))
    e_tcp, e_node = np.concatenate(e_tcp), np.concatenate(e_node)
    out["ideal_tcp_no_arm"] = stats(e_tcp, e_node)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
