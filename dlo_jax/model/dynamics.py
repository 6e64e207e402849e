"""Pure model dynamics: ``step`` and ``rollout`` over the paper's state.

    state = ModelState(pos [n, D], vel [n, D], tcp [8][, cond [P]])  (add leading batch dims freely)
    step(params, state, tcp_next [8]) -> next state
    rollout(params, state0, tcp_traj [H, 8]) -> states stacked over H (leading axis H)

Next positions = current positions + dt * predicted velocities (velocities in m/s, dt the
dataset's sample interval); the next TCP state is the commanded one. ``params`` is a
pytree ``{"net": network params, "norm": Normalizer}``, so vmapping over models works too.
D = 2 (planar datasets, the paper's) or 3 (spatial ones, ``data.representation``); a
model's D is its normalisation's (``Normalizer.dim``), so checkpoints need no new field.
``cond``: the raw values of the cable's parameters a conditioned model is told
(``model.condition``, ``model.conditioning``), carried unchanged from state to state; None
(and ignored) for an unconditioned model, whose computation is the paper's.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from dlo_jax.config import ModelConfig
from dlo_jax.model import conditioning
from dlo_jax.model.networks import make_network


@struct.dataclass
class ModelState:
    pos: jnp.ndarray  # [..., n, D]
    vel: jnp.ndarray  # [..., n, D]
    tcp: jnp.ndarray  # [..., 8]
    cond: jnp.ndarray | None = None  # [..., P] the cable's parameters (raw values), or None


def make_dynamics(cfg: ModelConfig, n_nodes: int, dt: float, compute_dtype: str = "float32",
                  node_major: bool = False, dim: int = 2):
    """Returns (velocity, step, rollout), pure functions of (params, ...).

    ``compute_dtype`` (float32 | bfloat16) is the network's arithmetic; the weights and
    the state stay float32, so any checkpoint runs in either (the controller's
    ``controller.model_dtype``). ``node_major``: the biLSTM's inference layout
    (``networks._node_major_layer``), same weights and outputs. ``dim``: D."""
    net = make_network(cfg, n_nodes, compute_dtype, node_major, dim)
    names = cfg.condition

    def velocity(params, pos, vel, tcp_next, cond=None):
        """Predicted node velocities at t+1, [..., n, D]. ``cond [..., P]``: the cable's
        raw parameter values (needed by a conditioned model, ignored by another)."""
        norm = params["norm"]
        feat = None
        if names:
            if cond is None:
                raise ValueError(f"a model conditioned on {list(names)} needs the cable's "
                                 "values (ModelState.cond)")
            feat = conditioning.features(cond, names)
        x = norm.inputs(pos, vel, tcp_next, feat)
        lead = x.shape[:-2]
        z = net.apply({"params": params["net"]}, x.reshape((-1,) + x.shape[-2:]))
        return norm.decode_out(z.reshape(lead + z.shape[-2:]))

    def step(params, state: ModelState, tcp_next):
        v = velocity(params, state.pos, state.vel, tcp_next, state.cond)
        return ModelState(state.pos + dt * v, v, tcp_next, state.cond)

    def rollout(params, state0: ModelState, tcp_traj):
        """tcp_traj [H, ...batch, 8] -> ModelState with leading axis H (states 1..H)."""
        def body(s, tcp_next):
            s = step(params, s, tcp_next)
            return s, s

        _, states = jax.lax.scan(body, state0, tcp_traj)
        return states

    return velocity, step, rollout


def init_params(cfg: ModelConfig, n_nodes: int, norm, key):
    """Fresh weights for the normalisation's D (``norm.dim``) coordinates per node and
    its P (``norm.n_cond``) cable parameters, which must be ``cfg.condition``'s."""
    if norm.n_cond != len(cfg.condition):
        raise ValueError(f"model.condition={list(cfg.condition)}: the normalisation has "
                         f"statistics of {norm.n_cond} cable parameters")
    net = make_network(cfg, n_nodes, dim=norm.dim)
    x = jnp.zeros((1, n_nodes, 2 * norm.dim + 8 + norm.n_cond))
    return {"net": net.init(key, x)["params"], "norm": norm}


class LoadedModel(NamedTuple):
    """A model ready to use: weights and normalisation, and its jitted-ready functions
    (``load_model`` for a checkpoint, ``load_pretrained`` for a shipped model)."""

    params: dict  # {"net": weights, "norm": Normalizer}
    cfg: ModelConfig
    n_nodes: int
    dt: float
    step: Callable
    rollout: Callable
    velocity: Callable
    meta: dict

    @property
    def dim(self) -> int:
        """D: 2 (xy) or 3 (xyz), the coordinates per node it predicts."""
        return self.params["norm"].dim


def inference_step(model: LoadedModel, compute_dtype: str = "float32") -> Callable:
    """``model.step`` for the controller: the same weights and outputs, in ``compute_dtype``
    and the biLSTM's node-major inference layout, faster than the training layout for the
    controller's big batches (benchmarks/RESULTS.md, the node-major layout)."""
    return make_dynamics(model.cfg, model.n_nodes, model.dt, compute_dtype, node_major=True,
                         dim=model.dim)[1]
