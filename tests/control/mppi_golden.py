"""Fixed-seed scenarios of the cable MPPI whose commands were recorded with the code path
before the generic core (commit 65d6dd9, jax 0.10.2, this 2-core CPU):
``tests/control/mppi_golden.npz``. ``test_generic.py`` replays them through today's ``make_mppi``
and asserts bit-identical commands. ``python -m tests.control.mppi_golden`` rewrites the file
(only meaningful from a code path you trust)."""
from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import dlo_jax  # noqa: F401  (CPU XLA flags first)
from dlo_jax.config import ControllerConfig, ModelConfig
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.model.dynamics import ModelState, init_params, make_dynamics
from dlo_jax.model.train import fit_normalizer

GOLDEN = Path(__file__).resolve().parent / "mppi_golden.npz"
DT, N = 0.02, 3
REL = np.asarray([[0.1, 0.0], [0.2, 0.01], [0.3, -0.01]], np.float32)


def _tiny_bilstm():
    rng = np.random.default_rng(0)
    x = (0.05 * rng.normal(size=(64, N, 2))).astype(np.float32)
    norm = fit_normalizer(x, x, (0.05 * rng.normal(size=(64, 8))).astype(np.float32))
    mcfg = ModelConfig(kind="bilstm", hidden=8, layers=1)
    params = init_params(mcfg, N, norm, jax.random.PRNGKey(0))
    return make_dynamics(mcfg, N, DT, node_major=True)[1], params


def _rigid(params, s, tcp_next):
    return ModelState(s.pos, jnp.zeros_like(s.vel), tcp_next)


def _obs():
    tcp = jnp.zeros((8,), jnp.float32).at[2].set(0.15)
    return ModelState(jnp.asarray(REL), jnp.zeros((N, 2), jnp.float32), tcp)


SCENARIOS = {
    # biLSTM, fixed lambda, zero warm start, R and terminal weight, buffer redrawn at call 2
    "bilstm_fixed_zero": dict(model="bilstm", vmap=False, cfg=dict(
        n_samples=16, horizon=3, dt=0.04, noise_window=7, noise_std=(0.05, 0.05, 0.0, 0.3),
        r=(1.0, 2.0, 0.0, 0.5), q=(100.0, 50.0, 20.0), terminal_weight=2.0,
        temperature=0.01, warm_start="zero")),
    # rigid toy, adaptive lambda, hold, 2 trials vmapped with the call index i
    "rigid_adaptive_hold_vmap": dict(model="rigid", vmap=True, cfg=dict(
        n_samples=32, horizon=4, dt=0.04, noise_window=8, noise_std=(0.05, 0.05, 0.0, 0.2),
        r=(5.0,), q=(150.0,), temperature_mode="adaptive", warm_start="hold")),
}
N_CALLS = 5


def run(name: str) -> dict:
    sc = SCENARIOS[name]
    c = ControllerConfig(**sc["cfg"])
    step, params = _tiny_bilstm() if sc["model"] == "bilstm" else (_rigid, {})
    mp = make_mppi(c, step, params, Scene(N, DT, 0.15))
    target = jnp.asarray(REL) + jnp.asarray([0.03, 0.02])
    obs = _obs()
    out = {"u": [], "cost_min": []}
    if sc["vmap"]:
        B = 2
        st = jax.vmap(mp.init)(jax.random.split(jax.random.PRNGKey(3), B))
        obs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), obs)
        tgt = jnp.stack([target, target + 0.01])
        cmd = jax.jit(jax.vmap(mp.command, in_axes=(0, 0, 0, None, None)))
        for i in range(N_CALLS):
            u, st, info = cmd(st, obs, tgt, params, jnp.int32(i))
            out["u"].append(u)
            out["cost_min"].append(info["cost_min"])
    else:
        st = mp.init(jax.random.PRNGKey(2))
        cmd = jax.jit(mp.command)
        for _ in range(N_CALLS):
            u, st, info = cmd(st, obs, target, params)
            out["u"].append(u)
            out["cost_min"].append(info["cost_min"])
    return {"u": np.stack(out["u"]), "cost_min": np.stack(out["cost_min"]),
            "U": np.asarray(st.U), "noise": np.asarray(st.noise)}


if __name__ == "__main__":
    flat = {f"{n}/{k}": v for n in SCENARIOS for k, v in run(n).items()}
    flat["jax_version"] = np.asarray(jax.__version__)
    np.savez(GOLDEN, **flat)
    print({k: v.shape for k, v in flat.items()})
