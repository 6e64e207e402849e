"""Toy plants and data shared by tests of the controller, the closed loop and the models:
nodes that ride rigidly with the TCP, a plant that goes non-finite, smooth fake trajectories."""
import jax.numpy as jnp
import numpy as np

from dlo_jax.config import ControllerConfig
from dlo_jax.model.dynamics import ModelState

DT = 0.02
N = 3
REL = jnp.asarray([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]], jnp.float32)


def rigid_step(params, s, tcp_next):
    """A linear toy plant: the nodes ride rigidly with the TCP (absolute = REL + tcp xy)."""
    return ModelState(s.pos, jnp.zeros_like(s.vel), tcp_next)


def nan_step(params, s, tcp_next):
    """Non-finite predictions wherever the TCP is right of x = params['x']."""
    bad = tcp_next[0] > params["x"]
    return ModelState(jnp.where(bad, jnp.nan, s.pos), s.vel, tcp_next)


def obs0():
    tcp = jnp.zeros((8,), jnp.float32).at[2].set(0.15)
    return ModelState(REL, jnp.zeros_like(REL), tcp)


def cfg(**kw):
    base = dict(n_samples=64, horizon=4, dt=0.04, noise_std=(0.05, 0.05, 0.0, 0.0),
                r=(0.0,), q=(100.0,), temperature=0.01, warm_start="hold")
    return ControllerConfig(**(base | kw))


def synthetic_state(n_traj=20, T=40, n=3, seed=0):
    """Smooth fake trajectories: nodes drift with the TCP; velocities are differences."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    tcp = np.zeros((n_traj, T, 8), np.float32)
    tcp[..., 0] = rng.uniform(0.05, 0.3, (n_traj, 1)) * np.sin(t)[None]
    tcp[..., 1] = rng.uniform(-0.2, 0.2, (n_traj, 1)) * t[None]
    tcp[..., 2] = 0.15
    tcp[..., 4] = np.gradient(tcp[..., 0], DT, axis=1)
    pos = (0.1 * np.arange(1, n + 1)[None, None, :, None]
           + 0.05 * np.sin(3 * t)[None, :, None, None] * rng.normal(size=(n_traj, 1, n, 2)))
    pos = pos.astype(np.float32)
    vel = np.concatenate([np.zeros_like(pos[:, :1]), np.diff(pos, axis=1) / DT], 1)
    return {"pos": pos, "vel": vel.astype(np.float32), "tcp": tcp}
