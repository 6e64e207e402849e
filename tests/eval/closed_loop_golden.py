"""Closed-loop trials recorded with the code before the layout moved (commit 870d8a8: the
plants, trials and MPPI under ``dlo_jax/control/``; jax 0.10.2, this 2-core CPU):
``tests/eval/closed_loop_golden.npz``. ``test_closed_loop.py`` replays them through today's
``dlo_jax.eval`` and asserts the same traces (bit for bit on the recording's CPU then;
to float32 rounding since, on other CPUs and with the chain sweeps as scans), so the
restructure changed no closed-loop result. Both plants (the batched jax plant and C
MuJoCo) with a small MLP as MPPI's model. ``python -m tests.eval.closed_loop_golden [OUT.npz]`` records them from the
checkout it runs in (only meaningful from a code path you trust)."""
from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

try:  # today's layout
    from dlo_jax.eval import closed_loop
    from dlo_jax.env.plant import JaxPlant, MujocoPlant
except ImportError:  # the layout the golden file was recorded with
    from dlo_jax.control import closed_loop
    from dlo_jax.control.plant import JaxPlant, MujocoPlant
from dlo_jax.config import (CableConfig, ControllerConfig, ModelConfig, RepresentationConfig,
                            SimConfig)
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.model.dynamics import init_params, make_dynamics
from dlo_jax.model.train import fit_normalizer

GOLDEN = Path(__file__).resolve().parent / "closed_loop_golden.npz"
DT = 0.02
STEPS = 12
SIM = SimConfig(cable=CableConfig(n_capsules=6, length=0.06))
REP = RepresentationConfig(n_nodes=2, stride=2, offset=1)
CTRL = ControllerConfig(n_samples=16, horizon=3, dt=DT, noise_std=(0.02, 0.02, 0.0, 0.3),
                        r=(0.0,), q=(100.0,), temperature=0.01, warm_start="hold",
                        noise_window=8)


def _mlp():
    rng = np.random.default_rng(0)
    x = (rng.normal(size=(50, 2, 2)) * 0.01).astype(np.float32)
    norm = fit_normalizer(x, x, (rng.normal(size=(50, 8)) * 0.01).astype(np.float32))
    mcfg = ModelConfig(kind="mlp", hidden=16, layers=2)
    params = init_params(mcfg, 2, norm, jax.random.PRNGKey(3))
    _, step, _ = make_dynamics(mcfg, 2, DT)
    return step, params


def scenarios() -> dict:
    """{plant: traces}, 2 trials on each plant."""
    step, p = _mlp()
    mp = make_mppi(CTRL, step, p,
                   Scene(2, DT, SIM.tcp_height, (SIM.clamp_vertex_x, 0.0), SIM.reach))
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    jp = JaxPlant(SIM, REP, DT)
    start = np.asarray(jp.absolute_nodes(jp.init()))
    tgt = np.stack([start + [0.004, 0.002], start + [0.003, -0.002]]).astype(np.float32)
    run = closed_loop.make_jax_batch(jp, mp, CTRL, DT, STEPS)
    cp = MujocoPlant(SIM, REP, DT)
    return {"jax_mlp": jax.tree_util.tree_map(np.asarray, run(p, keys, jnp.asarray(tgt))),
            "mujoco_mlp": closed_loop.run_mujoco_batch(cp, mp, CTRL, DT, STEPS, p, keys, tgt)}


def flat(traces: dict) -> dict:
    return {f"{name}/{k}": np.asarray(v) for name, tr in traces.items() for k, v in tr.items()}


if __name__ == "__main__":
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else GOLDEN
    rec = flat(scenarios())
    np.savez(path, **rec)
    print(f"{path}: {len(rec)} arrays")
