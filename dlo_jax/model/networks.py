"""Cable dynamics networks: a biLSTM along the cable's nodes (the paper's) and an MLP.

Both map one state to the nodes' next-step velocities:

    inputs  pos  [..., n, D]  TCP-relative node positions at t            [m]
            vel  [..., n, D]  node velocities at t                        [m/s]
            tcp  [..., 8]     S_TCP at t+1 (the commanded next TCP state)
            cond [..., P]     the cable's parameters (``model.condition``; P = 0: none)
    output        [..., n, D] node velocities at t+1                      [m/s]

D = 2 (xy, the paper's planar model) or 3 (xyz, the spatial model's): 2 D + 8 + P
features per node in, D out; the parameter names are the same for both. ``cond`` is the
same for every node (as the TCP state); P = 0 is the paper's network, unchanged.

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


def _no_cond():
    return jnp.zeros((0,), jnp.float32)


# the conditioning statistics: empty for an unconditioned model (and for every model
# saved before they existed)
COND_FIELDS = ("cond_mean", "cond_std", "cond_min", "cond_max")


@struct.dataclass
class Normalizer:
    """Per-feature mean and std of inputs (pos, vel, tcp, cond) and of the target velocity.

    The cable parameters' (``cond_*``, [P], P = 0 unconditioned) are over the training
    split's trajectories (one value each), of the features ``conditioning.features``
    gives (the log of the log-uniformly drawn keys); ``cond_min``/``cond_max``: the raw
    values' range in training (a cable outside it is an extrapolation)."""

    pos_mean: jnp.ndarray  # [D]
    pos_std: jnp.ndarray
    vel_mean: jnp.ndarray  # [D]
    vel_std: jnp.ndarray
    tcp_mean: jnp.ndarray  # [8]
    tcp_std: jnp.ndarray
    out_mean: jnp.ndarray  # [D]
    out_std: jnp.ndarray
    cond_mean: jnp.ndarray = struct.field(default_factory=_no_cond)  # [P] features
    cond_std: jnp.ndarray = struct.field(default_factory=_no_cond)
    cond_min: jnp.ndarray = struct.field(default_factory=_no_cond)  # [P] raw values
    cond_max: jnp.ndarray = struct.field(default_factory=_no_cond)

    @property
    def dim(self) -> int:
        """D, the coordinates per node the statistics (and so the model) are for."""
        return int(self.pos_mean.shape[-1])

    @property
    def n_cond(self) -> int:
        """P, the cable parameters the model is conditioned on (0: none)."""
        return int(self.cond_mean.shape[-1])

    def inputs(self, pos, vel, tcp, cond=None):
        """-> [..., n, 2 D + 8 (+ P)] normalised per-node features. ``cond [..., P]``: the
        cable's features (``conditioning.features``), used only where P > 0."""
        t = (tcp - self.tcp_mean) / self.tcp_std
        t = jnp.broadcast_to(t[..., None, :], pos.shape[:-1] + (t.shape[-1],))
        parts = [(pos - self.pos_mean) / self.pos_std, (vel - self.vel_mean) / self.vel_std, t]
        if self.n_cond:
            c = (cond - self.cond_mean) / self.cond_std
            parts.append(jnp.broadcast_to(c[..., None, :], pos.shape[:-1] + (c.shape[-1],)))
        return jnp.concatenate(parts, axis=-1)

    def encode_out(self, v):
        return (v - self.out_mean) / self.out_std

    def decode_out(self, z):
        return z * self.out_std + self.out_mean



def _cell_gates(g):
    """Pre-activations [..., 4H] (any dtype) -> activated gates i, f, g, o in float32."""
    i, f, gg, o = jnp.split(g.astype(jnp.float32), 4, axis=-1)
    return nn.sigmoid(i), nn.sigmoid(f), jnp.tanh(gg), nn.sigmoid(o)


def _recurrence_fwd(gx, wh):
    """The node loop of a fused biLSTM layer, saving what the hand-written backward needs.

    gx [n, 2, B, 4H]: input projections (direction 1 already reversed), wh [2, H, 4H].
    -> hs [n, 2, B, H] in gx's dtype; residuals: the cell states c and the gates
    (i, f, g, o), [n, 2, B, H] each (the previous h and c are hs and c shifted by a node).
    The cell state stays float32 whatever the dtype.
    """
    _, D, B, G = gx.shape
    dt = gx.dtype

    def cell(carry, g_in):  # g_in [2, B, 4H]
        h, c = carry
        i, f, gg, o = _cell_gates(g_in + jnp.einsum("dbh,dhg->dbg", h, wh))
        c_new = f * c + i * gg
        h_new = (o * jnp.tanh(c_new)).astype(dt)
        return (h_new, c_new), (h_new, (c_new, i, f, gg, o))

    zeros = jnp.zeros((D, B, G // 4), jnp.float32)
    _, (hs, res) = jax.lax.scan(cell, (zeros.astype(dt), zeros), gx, unroll=True)
    return hs, res


@jax.custom_vjp
def fused_recurrence(gx, wh):
    """hs [n, 2, B, H] = the LSTM recurrence over nodes for both directions at once.

    Same maths as autodiff through the loop, but the backward pass keeps only the
    inherently sequential part (one ``[2, B, 4H] x [2, 4H, H]`` matmul and one
    elementwise kernel per node) inside the loop; the weight gradient is a single matmul
    over all nodes afterwards instead of one accumulation per node. Aimed at the paper's
    batch of 128, where the layer is a chain of small kernels (its GPU effect is measured
    by ``experiments/bench_model.py --kinds bilstm,bilstm_autodiff``).
    """
    return _recurrence_fwd(gx, wh)[0]


def _fused_fwd(gx, wh):
    hs, res = _recurrence_fwd(gx, wh)
    return hs, (hs, res, wh)


def _shift(x):  # [n, ...] -> the value before each node: zeros, x[0], .., x[n-2]
    return jnp.concatenate([jnp.zeros_like(x[:1]), x[:-1]], 0)


def _fused_bwd(saved, dhs):
    hs, (c, i, f, gg, o), wh = saved
    h_prev, c_prev = _shift(hs), _shift(c)
    whT = jnp.swapaxes(wh, 1, 2)  # [2, 4H, H]

    def back(carry, xs):
        dh_next, dc_next = carry  # from node t+1 (in walking order)
        dh_out, c_p, c_t, i_t, f_t, g_t, o_t = xs
        dh = dh_out.astype(jnp.float32) + dh_next
        tc = jnp.tanh(c_t)
        dc = dc_next + dh * o_t * (1 - tc * tc)
        dg = jnp.concatenate([dc * g_t * i_t * (1 - i_t), dc * c_p * f_t * (1 - f_t),
                              dc * i_t * (1 - g_t * g_t), dh * tc * o_t * (1 - o_t)], -1)
        dh_prev = jnp.einsum("dbg,dgh->dbh", dg.astype(whT.dtype), whT,
                             preferred_element_type=jnp.float32)
        return (dh_prev, dc * f_t), dg

    zeros = jnp.zeros(c.shape[1:], jnp.float32)
    _, dg = jax.lax.scan(back, (zeros, zeros), (dhs, c_prev, c, i, f, gg, o),
                         reverse=True, unroll=True)
    # one matmul over every node for the recurrent weights: sum_t h_{t-1}^T dg_t
    dwh = jnp.einsum("ndbh,ndbg->dhg", h_prev.astype(jnp.float32), dg).astype(wh.dtype)
    return dg.astype(h_prev.dtype), dwh


fused_recurrence.defvjp(_fused_fwd, _fused_bwd)


def layer_params(module: nn.Module, F: int, H: int):
    """A biLSTM layer's parameters, declared on ``module``: wx [2, F, 4H], wh [2, H, 4H]
    (orthogonal per direction), b [2, 4H]."""
    init_x = nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,))
    init_h = nn.initializers.orthogonal(column_axis=-1)
    wx = module.param("wx", init_x, (2, F, 4 * H))
    wh = module.param("wh", lambda k, s: jnp.stack([init_h(k1, s[1:]) for k1 in
                                                    jax.random.split(k, 2)]), (2, H, 4 * H))
    b = module.param("b", nn.initializers.zeros_init(), (2, 4 * H))
    return wx, wh, b


def node_major_projection(x, wx, b, dt):
    """x [n, B, F] -> gx [n, B, 2 * 4H]: both directions' input projections in one matmul
    (direction 0's gates, then direction 1's), in node order."""
    G = wx.shape[-1]
    w = jnp.swapaxes(wx, 0, 1).reshape(wx.shape[1], 2 * G).astype(dt)
    return jnp.einsum("nbf,fg->nbg", x.astype(dt), w) + b.reshape(2 * G).astype(dt)


class FusedBiLSTMLayer(nn.Module):
    """One bidirectional LSTM layer, both directions in a single recurrence.

    The same maths as ``nn.Bidirectional(nn.RNN(LSTMCell), nn.RNN(LSTMCell))`` (gates
    i, f, g, o; c' = f c + i g; h' = o tanh c'), arranged for a GPU: the input projection
    of every node is one matmul outside the loop, the two directions share each step's
    batched matmul ``[2, B, H] x [2, H, 4H]``, the 10-node loop is unrolled, and the
    backward pass is written by hand (``fused_recurrence``; ``manual_vjp=False`` lets
    autodiff differentiate the loop instead, for comparison: benchmarks/RESULTS.md,
    Dynamics model, has both rates).
    Parameters (float32): ``wx [2, F, 4H]``, ``wh [2, H, 4H]``, ``b [2, 4H]`` (direction 0
    runs from node 1 to n, direction 1 back). ``dtype`` is the compute dtype of matmuls
    and activations (bfloat16 halves the memory traffic of big controller batches); the
    cell state and the gate nonlinearities stay float32.
    """
    hidden: int
    dtype: str = "float32"
    manual_vjp: bool = True
    node_major: bool = False

    @nn.compact
    def __call__(self, x):  # [B, n, F] -> [B, n, 2H]  (node_major: [n, B, F] -> [n, B, 2H])
        dt = jnp.dtype(self.dtype)
        wx, wh, b = layer_params(self, x.shape[-1], self.hidden)
        if self.node_major:
            return _node_major_layer(x, wx, wh, b, dt, self.manual_vjp)
        gx = (jnp.einsum("bnf,dfg->ndbg", x.astype(dt), wx.astype(dt))
              + b[None, :, None, :].astype(dt))  # [n, 2, B, 4H]
        gx = jnp.stack([gx[:, 0], gx[::-1, 1]], 1)  # direction 1 walks the nodes backwards
        rec = fused_recurrence if self.manual_vjp else (lambda g, w: _recurrence_fwd(g, w)[0])
        hs = rec(gx, wh.astype(dt))  # [n, 2, B, H]
        # put direction 1 back in node order, concatenate the directions
        out = jnp.concatenate([hs[:, 0], hs[::-1, 1]], axis=-1)  # [n, B, 2H]
        return jnp.swapaxes(out, 0, 1)


def _node_major_layer(x, wx, wh, b, dt, manual_vjp: bool = True):
    """The same layer, node-major: x [n, B, F] -> [n, B, 2H].

    Node-major from input to output, so that stacked layers pass activations on without
    transposes; one projection matmul for both directions ([n, B, F] x [F, 2 * 4H]); the
    unrolled node loop reads direction 1's projection at node n-1-t in place instead of a
    reversed copy of all of them. The controller's layout; training's layout is
    batch-major (``FusedBiLSTMLayer``), whose transposes and reversed copies are a quarter
    of a training step's kernel time on the GPU (benchmarks/RESULTS.md, "Where a step's
    time goes"). ``manual_vjp``: the backward pass of ``node_major_recurrence`` (else
    autodiff through the loop).
    """
    rec = node_major_recurrence if manual_vjp else (lambda g, w: _nm_forward(g, w)[0])
    return rec(node_major_projection(x, wx, b, dt), wh.astype(dt))


def _nm_forward(gx, wh):
    """gx [n, B, 2 * 4H] (direction 0's gates, then direction 1's, in node order), wh
    [2, H, 4H] -> (out [n, B, 2H] in node order, residuals: per walking step t the h and
    c of both directions [2, B, H] and the gates (i, f, g, o)). The first step's recurrent
    matmul is left out: h is zero there, and so is its product."""
    n = gx.shape[0]
    G = wh.shape[-1]
    h, c = None, jnp.zeros((2, gx.shape[1], G // 4), jnp.float32)
    hs, cs, gates = [], [], []
    for t in range(n):
        g_in = jnp.stack([gx[t, :, :G], gx[n - 1 - t, :, G:]])  # [2, B, 4H]
        if t:
            g_in = g_in + jnp.einsum("dbh,dhg->dbg", h, wh)
        i, f, gg, o = _cell_gates(g_in)
        c = f * c + i * gg
        h = (o * jnp.tanh(c)).astype(gx.dtype)
        hs.append(h)
        cs.append(c)
        gates.append((i, f, gg, o))
    out = jnp.concatenate([jnp.stack([hs[t][0] for t in range(n)]),
                           jnp.stack([hs[n - 1 - t][1] for t in range(n)])], -1)
    return out, (hs, cs, gates)


@jax.custom_vjp
def node_major_recurrence(gx, wh):
    """out [n, B, 2H] = both directions' LSTM recurrences over the nodes (``_nm_forward``),
    with a hand-written backward like ``fused_recurrence``'s: per node one
    ``[2, B, 4H] x [2, 4H, H]`` matmul and one elementwise kernel, the recurrent weights'
    gradient one matmul per direction over all nodes; the gate gradients are written
    straight into gx's node-major layout."""
    return _nm_forward(gx, wh)[0]


def _nm_fwd(gx, wh):
    out, res = _nm_forward(gx, wh)
    return out, (res, wh)


def _nm_bwd(saved, dout):
    (hs, cs, gates), wh = saved
    n = len(hs)
    H = wh.shape[1]
    whT = jnp.swapaxes(wh, 1, 2)  # [2, 4H, H]
    dh_next = dc_next = 0.0
    dgs = [None] * n
    for t in reversed(range(n)):
        dh = jnp.stack([dout[t, :, :H], dout[n - 1 - t, :, H:]]).astype(jnp.float32) + dh_next
        i, f, gg, o = gates[t]
        c_prev = cs[t - 1] if t else 0.0
        tc = jnp.tanh(cs[t])
        dc = dc_next + dh * o * (1 - tc * tc)
        dg = jnp.concatenate([dc * gg * i * (1 - i), dc * c_prev * f * (1 - f),
                              dc * i * (1 - gg * gg), dh * tc * o * (1 - o)], -1)
        dgs[t] = dg
        if t:  # node 0 has no predecessor to pass a gradient to
            dh_next = jnp.einsum("dbg,dgh->dbh", dg.astype(whT.dtype), whT,
                                 preferred_element_type=jnp.float32)
            dc_next = dc * f
    # sum over steps t >= 1 of h_{t-1}^T dg_t, per direction: one matmul over (node, batch)
    dwh = jnp.zeros_like(wh) if n == 1 else jnp.stack([
        jnp.einsum("nbh,nbg->hg", jnp.stack([hs[t - 1][d] for t in range(1, n)]).astype(
            jnp.float32), jnp.stack([dgs[t][d] for t in range(1, n)]))
        for d in range(2)]).astype(wh.dtype)
    dgx = jnp.concatenate([jnp.stack([dgs[t][0] for t in range(n)]),
                           jnp.stack([dgs[n - 1 - t][1] for t in range(n)])], -1)
    return dgx.astype(hs[0].dtype), dwh


node_major_recurrence.defvjp(_nm_fwd, _nm_bwd)


class BiLSTM(nn.Module):
    """``node_major``: run the layers in the inference layout (``_node_major_layer``),
    same parameters and the same outputs up to round-off; for the controller. ``dim``:
    coordinates per node of the output."""
    hidden: int
    layers: int
    dtype: str = "float32"
    manual_vjp: bool = True
    node_major: bool = False
    dim: int = 2

    @nn.compact
    def __call__(self, x):  # [B, n, F] -> [B, n, dim] (float32)
        if self.node_major:
            x = jnp.swapaxes(x, 0, 1)
        for i in range(self.layers):
            x = FusedBiLSTMLayer(self.hidden, self.dtype, self.manual_vjp, self.node_major,
                                 name=f"bilstm{i}")(x)
        y = nn.Dense(self.dim, dtype=self.dtype, name="head")(x).astype(jnp.float32)
        return jnp.swapaxes(y, 0, 1) if self.node_major else y


class MLP(nn.Module):
    hidden: int
    layers: int
    n_nodes: int
    dtype: str = "float32"
    dim: int = 2

    @nn.compact
    def __call__(self, x):  # [B, n, F] -> [B, n, dim]
        shape = x.shape
        h = x.reshape(shape[:-2] + (-1,))
        for i in range(self.layers):
            h = nn.gelu(nn.Dense(self.hidden, dtype=self.dtype, name=f"dense{i}")(h))
        out = nn.Dense(self.n_nodes * self.dim, dtype=self.dtype, name="head")(h)
        return out.astype(jnp.float32).reshape(shape[:-1] + (self.dim,))


COMPUTE_DTYPES = ("float32", "bfloat16")


def make_network(cfg: ModelConfig, n_nodes: int, dtype: str = "float32",
                 node_major: bool = False, dim: int = 2) -> nn.Module:
    """``dtype``: compute dtype (weights stay float32, so checkpoints are the same);
    ``node_major``: the biLSTM's inference layout (no effect on the MLP); ``dim``: D."""
    if dtype not in COMPUTE_DTYPES:
        raise ValueError(f"compute dtype {dtype!r}: allowed: {', '.join(COMPUTE_DTYPES)}")
    if cfg.kind == "bilstm":
        return BiLSTM(cfg.hidden, cfg.layers, dtype, node_major=node_major, dim=dim)
    if cfg.kind == "mlp":
        return MLP(cfg.hidden, cfg.layers, n_nodes, dtype, dim=dim)
    raise ValueError(f"model.kind={cfg.kind!r}: allowed: bilstm, mlp")
