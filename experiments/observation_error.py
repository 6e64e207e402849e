"""The state estimator's error on a dataset's cable shapes (docs/observation.md).

Each trajectory of the dataset is played to the observer as the closed loop does (one
model interval per recorded sample); the estimate after each sample is compared with the
true model state of that sample: node positions (TCP-relative, as the model sees them)
and node velocities (the dataset's own, the 20 ms backward difference). Prints one line
per setting: mean / 95th percentile / max node position error [mm] and RMS velocity
error [m/s], over every node of every sample after the first 0.5 s (the filter starts
from one frame of the resting cable).

    python experiments/observation_error.py ~/.cache/dlo_jax/datasets/small-<hash>
"""
from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

import dlo_jax
from dlo_jax.config import ObservationConfig, RepresentationConfig, SimConfig
from dlo_jax.eval import observe


def run(ds, cfg: ObservationConfig, sim: SimConfig, rep: RepresentationConfig, seed=0):
    ob = observe.make_observer(cfg, sim, rep, ds.sample_dt)
    caps = jnp.asarray(ds.capsule_pos, jnp.float32)  # [B, T, N, 3]
    ms = ds.model_state()
    tcp = jnp.asarray(ms["tcp"])  # [B, T, 8]

    pos, vel = observe.replay(ob, jax.random.PRNGKey(seed), caps, tcp)
    skip = int(round(0.5 / ds.sample_dt))
    e_pos = np.linalg.norm(np.asarray(pos) - ms["pos"][:, 1:], axis=-1)[:, skip:]
    e_vel = np.asarray(vel) - ms["vel"][:, 1:]
    return {"mean_mm": 1e3 * e_pos.mean(), "p95_mm": 1e3 * np.percentile(e_pos, 95),
            "max_mm": 1e3 * e_pos.max(),
            "vel_rms": float(np.sqrt((e_vel[:, skip:] ** 2).sum(-1).mean())),
            "true_vel_rms": float(np.sqrt((ms["vel"][:, 1 + skip:] ** 2).sum(-1).mean()))}


def u_at_rest(cfg: ObservationConfig, sim: SimConfig, rep: RepresentationConfig,
              n_trials: int = 64, seconds: float = 3.0, seed: int = 0):
    """The U target held still for ``seconds``: node error [mm] (mean, max over the last
    second, every trial) -- what the estimator leaves of the noise on a resting cable."""
    from dlo_jax.config import EvalConfig
    from dlo_jax.env.targets import u_shape_equilibrium

    u = u_shape_equilibrium(sim, EvalConfig(), rep)
    x, y, psi = EvalConfig().u_shape_pose
    tcp = jnp.zeros((8,), jnp.float32).at[:4].set(jnp.asarray([x, y, sim.tcp_height, psi]))
    caps = jnp.asarray(u.capsules, jnp.float32)
    true = u.capsules[rep.node_indices(), :2] - np.array([x, y])
    ob = observe.make_observer(cfg, sim, rep, 0.02)
    n = int(round(seconds / 0.02))

    def one(key):
        def body(st, j):
            st = ob.interval(st, caps, tcp, j)
            return st, ob.estimate(st, tcp).pos

        return jax.lax.scan(body, ob.init(key, caps, tcp), jnp.arange(n))[1]

    pos = np.asarray(jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), n_trials)))
    e = 1e3 * np.linalg.norm(pos[:, -50:] - true, axis=-1)
    return e.mean(), e.max()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--sweep", action="store_true", help="also filter constants")
    a = ap.parse_args()
    ds = dlo_jax.load_dataset(a.dataset)
    sim, rep = SimConfig(), RepresentationConfig()
    # the first estimator's measurement (its filter constants below); the Kalman one:
    # experiments/bench_estimator.py
    base = ObservationConfig(kind="markers", estimator="alpha_beta")
    settings = [
        ("interpolation only (50 fps, no noise, latency 0, alpha 1)",
         dict(noise_std=0.0, latency_frames=0, filter_alpha=1.0, fps=50.0)),
        ("interpolation only, linear", dict(noise_std=0.0, latency_frames=0, filter_alpha=1.0,
                                            fps=50.0, interpolation="linear")),
        ("40 fps, no noise, latency 0, alpha 1", dict(noise_std=0.0, latency_frames=0,
                                                      filter_alpha=1.0)),
        ("no noise, default latency and filter", dict(noise_std=0.0)),
        ("defaults (2 mm, 1 frame, alpha 0.5, beta 0.1)", {}),
        ("defaults, no filter (alpha 1, beta 1: frame differences)",
         dict(filter_alpha=1.0, filter_beta=1.0)),
        ("defaults + predict", dict(predict=True)),
        ("no noise + predict", dict(noise_std=0.0, predict=True)),
        ("defaults + dropout 0.1", dict(dropout=0.1)),
        ("markerless defaults", dict(kind="markerless")),
        ("markerless defaults + predict", dict(kind="markerless", predict=True)),
        ("markerless, no noise, no offsets", dict(kind="markerless", noise_std=0.0,
                                                  end_offset=0.0)),
    ]
    if a.sweep:
        for al, be in ((0.3, 0.05), (0.5, 0.1), (0.5, 0.2), (0.7, 0.2), (0.7, 0.3),
                       (0.85, 0.4)):
            settings.append((f"alpha {al}, beta {be}", dict(filter_alpha=al, filter_beta=be)))
    print(f"dataset {a.dataset}: {ds.capsule_pos.shape[0]} trajectories x "
          f"{ds.capsule_pos.shape[1]} samples")
    for name, kw in settings:
        t0 = time.perf_counter()
        r = run(ds, dataclasses.replace(base, **kw), sim, rep)
        print(f"{name:52s} pos mean {r['mean_mm']:.2f} p95 {r['p95_mm']:.2f} max "
              f"{r['max_mm']:.2f} mm | vel rms err {r['vel_rms']:.3f} m/s (true rms "
              f"{r['true_vel_rms']:.3f}) [{time.perf_counter() - t0:.1f} s]")
    for name, kw in (("U target at rest, defaults", {}),
                     ("U target at rest, no noise", dict(noise_std=0.0)),
                     ("U target at rest, markerless defaults", dict(kind="markerless"))):
        m, mx = u_at_rest(dataclasses.replace(base, **kw), sim, rep)
        print(f"{name:52s} pos mean {m:.2f} max {mx:.2f} mm (last second of 3 s, 64 trials)")


if __name__ == "__main__":
    main()
