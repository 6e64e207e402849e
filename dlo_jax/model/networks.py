"""Cable dynamics networks: a biLSTM along the cable's nodes (the paper's) and an MLP.

Both map one state to the nodes' next-step velocities:

    inputs  pos [..., n, 2]  TCP-relative node positions at t            [m]
            vel [..., n, 2]  node velocities at t                        [m/s]
            tcp [..., 8]     S_TCP at t+1 (the commanded next TCP state)
    output       [..., n, 2] node velocities at t+1                      [m/s]

Features are normalised with the training split's statistics (``Normalizer``), which
travel with the checkpoint. The biLSTM runs along the cable (node 1 .. n and back), not
along time; every node sees the TCP state.
"""
from __future__ import annotations

import flax.linen as nn
import jax.numpy as jnp
from flax import struct

from dlo_jax.config import ModelConfig


@struct.dataclass
class Normalizer:
    """Per-feature mean and std of inputs (pos, vel, tcp) and of the target velocity."""

    pos_mean: jnp.ndarray  # [2]
    pos_std: jnp.ndarray
    vel_mean: jnp.ndarray  # [2]
    vel_std: jnp.ndarray
    tcp_mean: jnp.ndarray  # [8]
    tcp_std: jnp.ndarray
    out_mean: jnp.ndarray  # [2]
    out_std: jnp.ndarray

    def inputs(self, pos, vel, tcp):
        """-> [..., n, 12] normalised per-node features."""
        t = (tcp - self.tcp_mean) / self.tcp_std
        t = jnp.broadcast_to(t[..., None, :], pos.shape[:-1] + (t.shape[-1],))
        return jnp.concatenate([(pos - self.pos_mean) / self.pos_std,
                                (vel - self.vel_mean) / self.vel_std, t], axis=-1)

    def encode_out(self, v):
        return (v - self.out_mean) / self.out_std

    def decode_out(self, z):
        return z * self.out_std + self.out_mean



class BiLSTM(nn.Module):
    hidden: int
    layers: int

    @nn.compact
    def __call__(self, x):  # [B, n, F] -> [B, n, 2]
        for i in range(self.layers):
            x = nn.Bidirectional(
                nn.RNN(nn.OptimizedLSTMCell(self.hidden), name=f"fwd{i}"),
                nn.RNN(nn.OptimizedLSTMCell(self.hidden), name=f"bwd{i}"),
                name=f"bilstm{i}")(x)
        return nn.Dense(2, name="head")(x)


class MLP(nn.Module):
    hidden: int
    layers: int
    n_nodes: int

    @nn.compact
    def __call__(self, x):  # [B, n, F] -> [B, n, 2]
        shape = x.shape
        h = x.reshape(shape[:-2] + (-1,))
        for i in range(self.layers):
            h = nn.gelu(nn.Dense(self.hidden, name=f"dense{i}")(h))
        return nn.Dense(self.n_nodes * 2, name="head")(h).reshape(shape[:-1] + (2,))


def make_network(cfg: ModelConfig, n_nodes: int) -> nn.Module:
    if cfg.kind == "bilstm":
        return BiLSTM(cfg.hidden, cfg.layers)
    if cfg.kind == "mlp":
        return MLP(cfg.hidden, cfg.layers, n_nodes)
    raise ValueError(f"model.kind={cfg.kind!r}: allowed: bilstm, mlp")
