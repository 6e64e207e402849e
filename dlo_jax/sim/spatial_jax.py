"""The spatial cable's MuJoCo step (ball joints + the cable plugin), in plain JAX.

``sim.model=spatial sim.backend=jax``: what C MuJoCo's Euler step computes for
``cable_xml.spatial_xml``, written for the chain's structure so a batch of cables runs on
a GPU (MJX walks the chain level by level, drops the plugin, and has no weld velocity
term). All quantities are spatial vectors at the world origin, (angular; linear):

* kinematics: world orientations Q_k of the moving capsules by an associative scan of the
  ball quaternions, body origins (the vertices) X_k and centres c_k by cumulative sums;
  joint k's motion subspace S_k = [R_k; [X_k]x R_k] (MuJoCo's ball qvel is the angular
  velocity in the capsule's own frame);
* bias forces (RNE at zero acceleration, gravity as the base's acceleration -g): body
  velocities V_k = sum_{j<=k} S_j w_j, bias accelerations A_k = sum_{j<=k} V_j x S_j w_j,
  forces F_k = I_k A_k + V_k x* I_k V_k, tau_j = S_j^T sum_{k>=j} F_k;
* passive: joint damping and the cable plugin's bend/twist torque
  (``dlo_jax.sim.elasticity``, equal to the C plugin);
* the grip weld's six rows with MuJoCo's soft-constraint reference acceleration, including
  the rows' velocity product Jdot qdot (second derivative of the weld error along the
  zero-acceleration motion, by forward-mode autodiff); equality rows only, so the
  constrained acceleration is the exact minimiser of MuJoCo's Newton solver;
* Euler with implicit damping: qacc = (M + h D)^-1 (qfrc_smooth + J^T lambda), every solve
  with M an O(m) articulated-body recursion with 3-dof joints (``ball_chain_solve``).

Tests compare one step with ``mj_step`` at moving states and whole trajectories with C
MuJoCo, with and without gravity.
"""
from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from dlo_jax.config import SimConfig, n_samples
from dlo_jax.rotations import quat_to_mat
from dlo_jax.sim import cable_xml, tcp_path
from dlo_jax.sim.batching import make_rollout, run_batched
from dlo_jax.sim.elasticity import cable_qfrc, stiffness
from dlo_jax.sim.model import _quat_conj, _quat_mul, build_model, grip_body_name
from dlo_jax.sim.planar_jax import impedance, sweep, weld_constants


@dataclass(frozen=True)
class SpatialParams:
    """Constants of the step, read off the compiled MuJoCo model."""

    m: int  # moving capsules = ball joints
    base_pos: tuple  # world origin of the clamped capsule's body
    base_quat: tuple  # and its orientation
    # per moving body, as compiled (the composite rounds its geometry to float32):
    offset: tuple  # [m][3] origin in the parent's frame
    mass: tuple  # [m]
    inertia: tuple  # [m][9] body-frame rotational inertia about the centre, row-major
    com: tuple  # [m][3] body-frame centre of mass
    armature: float
    damping: float
    dt: float
    gravity: tuple
    k_over_l: tuple  # [m][3] cable plugin (twist, bend, bend) / L_b
    anchor: tuple  # weld point in the gripped body's frame
    relpos: tuple  # and in the TCP's frame
    relquat: tuple
    invweight: tuple  # (translational, rotational) of the weld rows
    k: float
    b: float
    solimp: tuple


def spatial_params(sim: SimConfig) -> SpatialParams:
    if sim.model != "spatial":
        raise ValueError("spatial_params needs sim.model=spatial")
    m = build_model(sim)
    first = m.body("cB_first").id
    last = m.body(grip_body_name(sim)).id
    bodies = range(first + 1, last + 1)
    assert len(bodies) == m.nv // 3 and all(m.body_jntnum[b] == 1 for b in bodies)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)

    def inertia(b):
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.body_iquat[b])
        rot = rot.reshape(3, 3)
        return tuple((rot @ np.diag(m.body_inertia[b]) @ rot.T).ravel())

    # the plugin divides joint b's stress by the length of the segment it ends
    seg = np.linalg.norm(m.body_pos[list(bodies)], axis=-1)
    k = np.asarray(stiffness(sim)) * cable_xml.segment_length(sim)
    eq = m.eq_data[0]
    assert eq[10] == 1.0, "the step assumes the weld's torquescale 1 (cable_xml sets none)"
    return SpatialParams(
        m=m.nv // 3, base_pos=tuple(d.xpos[first]), base_quat=tuple(d.xquat[first]),
        offset=tuple(map(tuple, m.body_pos[list(bodies)])),
        mass=tuple(float(m.body_mass[b]) for b in bodies),
        inertia=tuple(inertia(b) for b in bodies),
        com=tuple(map(tuple, m.body_ipos[list(bodies)])), armature=float(m.dof_armature[0]),
        damping=float(m.dof_damping[0]), dt=float(m.opt.timestep),
        gravity=tuple(m.opt.gravity), k_over_l=tuple(map(tuple, k / seg[:, None])),
        anchor=tuple(eq[0:3]), relpos=tuple(eq[3:6]), relquat=tuple(eq[6:10]),
        **weld_constants(m, last))


def _skew(v):
    z = jnp.zeros_like(v[..., 0])
    return jnp.stack([jnp.stack([z, -v[..., 2], v[..., 1]], -1),
                      jnp.stack([v[..., 2], z, -v[..., 0]], -1),
                      jnp.stack([-v[..., 1], v[..., 0], z], -1)], -2)


def _cross_motion(v, u):
    """Spatial motion cross product v x u, (angular; linear) [..., 6]."""
    w, vl = v[..., :3], v[..., 3:]
    return jnp.concatenate([jnp.cross(w, u[..., :3]),
                            jnp.cross(w, u[..., 3:]) + jnp.cross(vl, u[..., :3])], -1)


def _cross_force(v, f):
    """Spatial force cross product v x* f, (moment; force) [..., 6]."""
    w, vl = v[..., :3], v[..., 3:]
    return jnp.concatenate([jnp.cross(w, f[..., :3]) + jnp.cross(vl, f[..., 3:]),
                            jnp.cross(w, f[..., 3:])], -1)


def _inv3(a):
    """Inverse of 3x3 matrices [..., 3, 3] by the adjugate (elementwise: fuses on a GPU)."""
    c0 = jnp.cross(a[..., 1, :], a[..., 2, :])
    c1 = jnp.cross(a[..., 2, :], a[..., 0, :])
    c2 = jnp.cross(a[..., 0, :], a[..., 1, :])
    det = jnp.sum(a[..., 0, :] * c0, -1)[..., None, None]
    return jnp.stack([c0, c1, c2], -1) / det


def _spd_solve(a, b):
    """x = a^-1 b for one small symmetric positive-definite a [n, n], b [n]: an unrolled
    Cholesky, elementwise over a batch, where a batched LU is a library call per step."""
    n = a.shape[0]
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        s = a[j, j] - sum(L[j][k] ** 2 for k in range(j))
        L[j][j] = jnp.sqrt(s)
        for i in range(j + 1, n):
            L[i][j] = (a[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = [None] * n
    for i in range(n):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * n
    for i in range(n - 1, -1, -1):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return jnp.stack(x)


def ball_chain_solve(S, Ib, d, rhs):
    """x = (M + diag d)^-1 rhs for a serial chain of 3-dof joints, O(m).

    ``S [m, 6, 3]`` motion subspaces and ``Ib [m, 6, 6]`` body inertias, all at the world
    origin; joint i carries bodies i .. m-1; ``d [m, 3]`` adds to M's diagonal; ``rhs
    [m, 3, r]``. The articulated-body recursion of ``planar_jax.chain_solve`` with 3x3
    pivots (``planar_jax.sweep``: unrolled on a GPU, a scan on the CPU).
    """
    def back(c, x):
        IA, pA = c
        Si, Ibi, di, ri = x
        Ii = Ibi + IA
        U = Ii @ Si  # [6, 3]
        Di = _inv3(Si.T @ U + jnp.diag(di))
        u = ri - Si.T @ pA  # [3, r]
        UD = U @ Di
        return (Ii - UD @ U.T, pA + UD @ u), (U, Di, u)

    def forward(a, x):
        U, Di, u, Si = x
        xi = Di @ (u - U.T @ a)
        return a + Si @ xi, xi

    pA = jnp.zeros((6, rhs.shape[-1]), rhs.dtype)
    _, (Us, Dis, us) = sweep(back, (jnp.zeros_like(Ib[0]), pA), (S, Ib, d, rhs), reverse=True)
    return sweep(forward, jnp.zeros_like(pA), (Us, Dis, us, S))[1]


def _kinematics(p: SpatialParams, q):
    """-> world quaternions Q [m, 4], rotations R [m, 3, 3], origins X [m, 3]."""
    dtype = q.dtype
    base = jnp.asarray(p.base_quat, dtype)
    qs = q.at[0].set(_quat_mul(jnp, base, q[0]))
    Q = jax.lax.associative_scan(lambda a, b: _quat_mul(jnp, a, b), qs, axis=0)
    R = quat_to_mat(Q, jnp)
    R_all = jnp.concatenate([quat_to_mat(base, jnp)[None], R[:-1]], 0)
    off = jnp.asarray(p.offset, dtype)
    X = jnp.asarray(p.base_pos, dtype) + jnp.cumsum(jnp.einsum("kij,kj->ki", R_all, off), 0)
    return Q, R, X


def _weld_error(p: SpatialParams, q, tcp):
    """MuJoCo's weld error [6]: TCP point minus grip point, vec(neg(Q_grip) Q_tcp relq)."""
    dtype = q.dtype
    Q, R, X = _kinematics(p, q)
    qt = tcp_path.mocap_quat(tcp[3], jnp).astype(dtype)
    pos0 = tcp[:3] + quat_to_mat(qt, jnp) @ jnp.asarray(p.relpos, dtype)
    pos1 = X[-1] + R[-1] @ jnp.asarray(p.anchor, dtype)
    qr = _quat_mul(jnp, qt, jnp.asarray(p.relquat, dtype))
    rot = _quat_mul(jnp, _quat_conj(jnp, Q[-1]), qr)[1:]
    return jnp.concatenate([pos0 - pos1, rot]), (Q, R, X, pos1, qr)


def _along(q, w, t):
    """The zero-acceleration motion q(t) = q exp(w t / 2) to second order in t."""
    h = 0.5 * t * w
    dq = jnp.concatenate([1.0 - 0.5 * jnp.sum(h * h, -1, keepdims=True), h], -1)
    return _quat_mul(jnp, q, dq)


def make_step(p: SpatialParams):
    """step(qpos [m, 4], qvel [m, 3], tcp [4] = (x, y, z, psi)) -> (qpos, qvel)."""
    m, dt = p.m, p.dt
    dmin, dmax, width, mid, power = p.solimp

    def terms(q, w, tcp):
        """The step's intermediate quantities, each comparable with an mjData field."""
        dtype = q.dtype
        pos, (Q, R, X, pos1, qr) = _weld_error(p, q, tcp)

        def err_rate(t):
            return jax.jvp(lambda s: _weld_error(p, _along(q, w, s), tcp)[0],
                           (t,), (jnp.ones((), dtype),))[1]

        _, jdot_v = jax.jvp(err_rate, (jnp.zeros((), dtype),), (jnp.ones((), dtype),))
        # motion subspaces and inertias at the world origin
        S = jnp.concatenate([R, _skew(X) @ R], -2)  # [m, 6, 3]
        c = X + jnp.einsum("kij,kj->ki", R, jnp.asarray(p.com, dtype))  # centres [m, 3]
        Ic = R @ jnp.asarray(p.inertia, dtype).reshape(m, 3, 3) @ jnp.swapaxes(R, -1, -2)
        cx = _skew(c)
        mass = jnp.asarray(p.mass, dtype)[:, None, None]
        eye = jnp.eye(3, dtype=dtype)
        Ib = jnp.concatenate([
            jnp.concatenate([Ic + mass * cx @ jnp.swapaxes(cx, -1, -2), mass * cx], -1),
            jnp.concatenate([mass * jnp.swapaxes(cx, -1, -2), mass * eye], -1)], -2)  # [m, 6, 6]
        # bias forces: RNE at zero acceleration, gravity as the base accelerating by -g
        vj = jnp.einsum("kij,kj->ki", S, w)  # [m, 6] each joint's own motion
        V = jnp.cumsum(vj, 0)
        g = jnp.concatenate([jnp.zeros(3, dtype), -jnp.asarray(p.gravity, dtype)])
        A = g + jnp.cumsum(_cross_motion(V, vj), 0)
        IV = jnp.einsum("kij,kj->ki", Ib, V)
        F = jnp.einsum("kij,kj->ki", Ib, A) + _cross_force(V, IV)
        Fsum = jnp.flip(jnp.cumsum(jnp.flip(F, 0), 0), 0)
        bias = jnp.einsum("kji,kj->ki", S, Fsum)  # [m, 3]
        plugin = cable_qfrc(q.reshape(-1), jnp.asarray(p.k_over_l, dtype), Q).reshape(m, 3)
        qfrc = plugin - p.damping * w - bias
        # weld Jacobian: translation [p - X_j]x R_j; rotation 0.5 vec(neg(Q) (-R_j e) qr)
        Jt = _skew(pos1 - X) @ R  # [m, 3, 3]
        negQ = _quat_conj(jnp, Q[-1])
        G = 0.5 * jnp.stack([_quat_mul(jnp, _quat_mul(jnp, negQ, jnp.concatenate(
            [jnp.zeros(1, dtype), e])), qr)[1:] for e in eye], -1)  # [3, 3]
        Jr = -G @ R
        J = jnp.concatenate([Jt, Jr], -2)  # [m, 6, 3]: rows x joints
        Jm = jnp.swapaxes(J, 0, 1).reshape(6, 3 * m)
        imp = impedance(jnp.linalg.norm(pos), dmin, dmax, width, mid, power)
        invw = jnp.asarray([p.invweight[0]] * 3 + [p.invweight[1]] * 3, dtype)
        Rg = jnp.maximum(invw * (1 - imp) / imp, mujoco.mjMINVAL)
        aref = -p.b * (Jm @ w.reshape(-1)) - p.k * imp * pos - jdot_v
        return dict(S=S, Ib=Ib, bias=bias, plugin=plugin, qfrc=qfrc, J=J, Jm=Jm, pos=pos,
                    aref=aref, R=Rg)

    def step(q, w, tcp):
        dtype = q.dtype
        q = q / jnp.linalg.norm(q, axis=-1, keepdims=True)
        t = terms(q, w, tcp)
        S, Ib, J, Jm, qfrc, aref, Rg = (t[k] for k in ("S", "Ib", "J", "Jm", "qfrc", "aref", "R"))
        arm = jnp.full((m, 3), p.armature, dtype)
        rhs = jnp.concatenate([qfrc[:, :, None], jnp.swapaxes(J, 1, 2)], -1)  # [m, 3, 7]
        sol = ball_chain_solve(S, Ib, arm, rhs)
        a0, MiJt = sol[:, :, 0].reshape(-1), sol[:, :, 1:].reshape(3 * m, 6)
        lam = _spd_solve(Jm @ MiJt + jnp.diag(Rg), aref - Jm @ a0)
        total = qfrc + (Jm.T @ lam).reshape(m, 3)
        qacc = ball_chain_solve(S, Ib, arm + dt * p.damping, total[:, :, None])[:, :, 0]
        w = w + dt * qacc
        return integrate(q, w, dt), w

    step.terms = terms
    return step


def integrate(q, w, dt):
    """MuJoCo's ball-joint integration q <- q exp(w dt), normalised; q [m, 4], w [m, 3]."""
    angle = jnp.linalg.norm(w, axis=-1, keepdims=True) * dt
    safe = jnp.where(angle > 0, angle, 1.0)
    axis = jnp.where(angle > 0, w * dt / safe, 0.0)
    dq = jnp.concatenate([jnp.cos(0.5 * angle), jnp.sin(0.5 * angle) * axis], -1)
    q = _quat_mul(jnp, q, dq)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


class JaxSpatialSimulator:
    """``sim.model=spatial sim.backend=jax``: the step above, jit + vmap + scan."""

    backend = "jax"

    def __init__(self, sim: SimConfig, ds):
        self.sim, self.ds = sim, ds
        params = spatial_params(sim)
        self.nq = 4 * params.m
        self._prepare, path = tcp_path.make_path(ds, sim)
        q0 = np.zeros((params.m, 4))
        q0[:, 0] = 1.0  # identity ball joints: the straight start
        self._fn = make_rollout(make_step(params), q0, np.zeros((params.m, 3)), path,
                                sim.timestep, ds.record_every, n_samples(ds, sim))

    def simulate(self, waypoints, progress=None):
        return run_batched(self._fn, self._prepare(waypoints), self.sim.mjx_batch, progress)
