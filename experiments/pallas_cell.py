"""A fused LSTM cell in Pallas for the controller's node-major biLSTM (an experiment).

On the H100 the MPPI step's node loop is two kernels per cell: the recurrent matmul,
whose [2, K, 4H] output goes to memory, and an elementwise kernel that reads it back with
the input projection and applies the gates (benchmarks/RESULTS.md, "Where a step's time
goes"). Here one kernel does both: each program computes the four gates of a slice of
hidden units for a block of rows, ``g = gx + h @ wh[:, gate slice]``, and writes the new h
and c of that slice; the matmul's output never leaves the chip.

The kernel works on rows-first arrays (gx [R, n, 2 * 4H], h and c [R, 2, H]). MPPI vmaps
the model over its K samples (and the closed loop over trials), so the network sees one
row at a time; the cell's batching rule (``jax.custom_batching.custom_vmap``) folds every
vmapped axis into the rows, so the kernel runs once on all K (x trials) rows.

    PallasBiLSTM: ``networks.BiLSTM(node_major=True)`` with fused cells (same parameters,
    same outputs up to round-off); forward only (inference, the controller).

``bench_mppi.py --impls pallas`` times it beside ``node_major``; on a CPU it runs in
Pallas's interpreter (correctness only: tests/test_experiments.py).
"""
from __future__ import annotations

import math

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as pl_triton

from dlo_jax.model import networks
from dlo_jax.model.networks import _cell_gates

BLOCK_K = 64  # rows per program (at most)
BLOCK_H = 32  # hidden units per program (each with its four gates)
MIN_ROWS = 16  # a Triton dot's smallest M: fewer rows per program run the XLA cell


def _xla_cell(gx, h, c, wh, t):
    """The same step in plain JAX (rows-first): the reference and the fallback."""
    n, G = gx.shape[1], wh.shape[-1]
    g_in = jnp.stack([gx[:, t, :G], gx[:, n - 1 - t, G:]], 1)  # [R, 2, 4H]
    i, f, gg, o = _cell_gates(g_in + jnp.einsum("rdh,dhg->rdg", h, wh))
    c = f * c + i * gg
    return (o * jnp.tanh(c)).astype(h.dtype), c


def _pallas_cell(gx, h, c, wh, t, block_h, interpret):
    """gx [R, n, 2 * 4H], h [R, 2, H] (gx's dtype), c [R, 2, H] float32, wh [2, H, 4H]:
    direction 0 at node t, direction 1 at node n-1-t -> (h', c')."""
    R, n, _ = gx.shape
    H = wh.shape[1]
    bk, bh = math.gcd(R, BLOCK_K), min(block_h, H)
    if bk < MIN_ROWS or H % bh:
        return _xla_cell(gx, h, c, wh, t)
    nh = H // bh

    def node(d):  # direction 0 reads node t, direction 1 node n-1-t
        return t + d * (n - 1 - 2 * t)

    def gate_spec(q):  # gate q (i, f, g, o) of hidden slice j, direction d, row block k
        return pl.BlockSpec((bk, None, bh), lambda d, k, j: (k, node(d), (d * 4 + q) * nh + j))

    def w_spec(q):
        return pl.BlockSpec((None, H, bh), lambda d, k, j: (d, 0, q * nh + j))

    h_spec = pl.BlockSpec((bk, None, H), lambda d, k, j: (k, d, 0))
    slice_spec = pl.BlockSpec((bk, None, bh), lambda d, k, j: (k, d, j))

    def kernel(gi, gf, gg, go, wi, wf, wg, wo, h_ref, c_ref, h_out, c_out):
        hh = h_ref[...]
        # the gates one by one: Triton's lowering joins no more than two arrays
        i, f, g, o = (act(gin[...].astype(jnp.float32)
                          + jnp.dot(hh, w[...], preferred_element_type=jnp.float32))
                      for gin, w, act in ((gi, wi, jax.nn.sigmoid), (gf, wf, jax.nn.sigmoid),
                                          (gg, wg, jnp.tanh), (go, wo, jax.nn.sigmoid)))
        c_new = f * c_ref[...] + i * g
        c_out[...] = c_new
        h_out[...] = (o * jnp.tanh(c_new)).astype(h_out.dtype)

    return pl.pallas_call(
        kernel, grid=(2, R // bk, nh),
        in_specs=[gate_spec(q) for q in range(4)] + [w_spec(q) for q in range(4)]
        + [h_spec, slice_spec],
        out_specs=[slice_spec, slice_spec],
        out_shape=[jax.ShapeDtypeStruct(h.shape, h.dtype),
                   jax.ShapeDtypeStruct(c.shape, jnp.float32)],
        interpret=interpret,
        # Triton, not the default Mosaic GPU, which lowers no dot of this kind
        compiler_params=pl_triton.CompilerParams(num_warps=4, num_stages=1),
    )(gx, gx, gx, gx, wh, wh, wh, wh, h, c)


def make_cell(t: int, block_h: int = BLOCK_H, interpret: bool = False):
    """The step of node t, batchable: a vmap over any of gx, h, c folds into the rows."""

    @jax.custom_batching.custom_vmap
    def cell(gx, h, c, wh):
        return _pallas_cell(gx, h, c, wh, t, block_h, interpret)

    @cell.def_vmap
    def _rows(axis_size, in_batched, gx, h, c, wh):
        if in_batched[3]:  # weights vmapped (an ensemble): not this kernel's case
            out = jax.vmap(lambda *a: _xla_cell(*a, t))(gx, h, c, wh)
            return out, (True, True)
        V = axis_size
        gx, h, c = (a if b else jnp.broadcast_to(a, (V,) + a.shape)
                    for a, b in zip((gx, h, c), in_batched[:3]))
        R = gx.shape[1]
        hn, cn = cell(gx.reshape((V * R,) + gx.shape[2:]), h.reshape((V * R,) + h.shape[2:]),
                      c.reshape((V * R,) + c.shape[2:]), wh)
        return (hn.reshape(h.shape), cn.reshape(c.shape)), (True, True)

    return cell


def pallas_layer(x, wx, wh, b, dt, interpret: bool = False, block_h: int = BLOCK_H):
    """``networks._node_major_layer``'s forward with fused cells: x [n, B, F] -> [n, B, 2H]."""
    n, G = x.shape[0], wx.shape[-1]
    # rows first: [B, n, 2G] (a bitcast for B = 1, MPPI's)
    gxr = jnp.swapaxes(networks.node_major_projection(x, wx, b, dt), 0, 1)
    wh = wh.astype(dt)
    # node 0: h is zero, so the gates are the projections alone
    i, f, gg, o = _cell_gates(jnp.stack([gxr[:, 0, :G], gxr[:, n - 1, G:]], 1))
    c = i * gg
    h = (o * jnp.tanh(c)).astype(dt)  # [B, 2, H]
    fwd, bwd = [h[:, 0]] + [None] * (n - 1), [None] * (n - 1) + [h[:, 1]]
    for t in range(1, n):
        h, c = make_cell(t, block_h, interpret)(gxr, h, c, wh)
        fwd[t], bwd[n - 1 - t] = h[:, 0], h[:, 1]
    return jnp.concatenate([jnp.stack(fwd), jnp.stack(bwd)], -1)


class _Layer(nn.Module):
    """``networks.FusedBiLSTMLayer``'s parameters (``networks.layer_params``), fused cells."""
    hidden: int
    dtype: str
    interpret: bool
    block_h: int

    @nn.compact
    def __call__(self, x):  # [n, B, F] -> [n, B, 2H]
        wx, wh, b = networks.layer_params(self, x.shape[-1], self.hidden)
        return pallas_layer(x, wx, wh, b, jnp.dtype(self.dtype), self.interpret, self.block_h)


class PallasBiLSTM(nn.Module):
    """``networks.BiLSTM(node_major=True)`` with fused cells: [B, n, F] -> [B, n, dim]."""
    hidden: int
    layers: int
    dtype: str = "float32"
    dim: int = 2
    interpret: bool = False
    block_h: int = BLOCK_H

    @nn.compact
    def __call__(self, x):
        x = jnp.swapaxes(x, 0, 1)
        for i in range(self.layers):
            x = _Layer(self.hidden, self.dtype, self.interpret, self.block_h,
                       name=f"bilstm{i}")(x)
        y = nn.Dense(self.dim, dtype=self.dtype, name="head")(x).astype(jnp.float32)
        return jnp.swapaxes(y, 0, 1)


def make_network(interpret: bool = False, block_h: int = BLOCK_H):
    """A stand-in for ``networks.make_network`` that builds ``PallasBiLSTM`` for the biLSTM."""

    def make(cfg, n_nodes, dtype="float32", node_major=False, dim=2):
        if cfg.kind != "bilstm":
            return networks.make_network(cfg, n_nodes, dtype, node_major, dim)
        return PallasBiLSTM(cfg.hidden, cfg.layers, dtype, dim, interpret, block_h)

    return make
