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
import jax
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



class FusedBiLSTMLayer(nn.Module):
    """One bidirectional LSTM layer, both directions in a single recurrence.

    The same maths as ``nn.Bidirectional(nn.RNN(LSTMCell), nn.RNN(LSTMCell))`` (gates
    i, f, g, o; c' = f c + i g; h' = o tanh c'), arranged for a GPU: the input projection
    of every node is one matmul outside the loop, the two directions share each step's
    batched matmul ``[2, B, H] x [2, H, 4H]``, and the 10-node loop is unrolled. With the
    batch of 128 the layer is latency bound, so fewer, larger kernels are what makes it fast.
    Parameters: ``wx [2, F, 4H]``, ``wh [2, H, 4H]``, ``b [2, 4H]`` (direction 0 runs from
    node 1 to n, direction 1 back).
    """
    hidden: int

    @nn.compact
    def __call__(self, x):  # [B, n, F] -> [B, n, 2H]
        H, F = self.hidden, x.shape[-1]
        init_x = nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,))
        init_h = nn.initializers.orthogonal(column_axis=-1)
        wx = self.param("wx", init_x, (2, F, 4 * H))
        wh = self.param("wh", lambda k, s: jnp.stack([init_h(k1, s[1:]) for k1 in
                                                      jax.random.split(k, 2)]), (2, H, 4 * H))
        b = self.param("b", nn.initializers.zeros_init(), (2, 4 * H))
        gx = jnp.einsum("bnf,dfg->dnbg", x, wx) + b[:, None, None, :]  # [2, n, B, 4H]
        gx = jnp.stack([gx[0], gx[1, ::-1]])  # direction 1 walks the nodes backwards

        def cell(carry, g_in):  # g_in [2, B, 4H]
            h, c = carry
            g = g_in + jnp.einsum("dbh,dhg->dbg", h, wh)
            i, f, gg, o = jnp.split(g, 4, axis=-1)
            c = nn.sigmoid(f) * c + nn.sigmoid(i) * jnp.tanh(gg)
            h = nn.sigmoid(o) * jnp.tanh(c)
            return (h, c), h

        zeros = jnp.zeros((2, x.shape[0], H), x.dtype)
        _, hs = jax.lax.scan(cell, (zeros, zeros), jnp.swapaxes(gx, 0, 1), unroll=True)
        # hs [n, 2, B, H]: put direction 1 back in node order, concatenate the directions
        out = jnp.concatenate([hs[:, 0], hs[::-1, 1]], axis=-1)  # [n, B, 2H]
        return jnp.swapaxes(out, 0, 1)


class BiLSTM(nn.Module):
    hidden: int
    layers: int

    @nn.compact
    def __call__(self, x):  # [B, n, F] -> [B, n, 2]
        for i in range(self.layers):
            x = FusedBiLSTMLayer(self.hidden, name=f"bilstm{i}")(x)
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
