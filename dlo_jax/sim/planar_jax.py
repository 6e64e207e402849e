"""The planar cable's MuJoCo step, written for its structure in plain JAX.

MJX treats the 50-capsule chain as a 50-level kinematic tree and walks it level by level
in every pass, so one step is thousands of tiny GPU kernels. For the planar hinge chain
the same quantities have closed forms over the whole chain at once (cumulative sums), so
this module computes exactly what MuJoCo's Euler step computes for ``planar_xml``:

* kinematics: phi = cumsum(theta), capsule centres p and joint anchors v;
* mass matrix M_ij = sum_{b >= max(i,j)} [m (p_b - v_i).(p_b - v_j) + I_zz] + armature,
  never formed: every solve with it (and with M + h D) is the articulated-body recursion
  over the chain (``chain_solve``, O(m)), where a dense batched Cholesky cost O(m^3);
* bias (RNE at zero acceleration): with Omega = cumsum(omega), the centre accelerations
  a_b = L/2 (2 sum_{a<b} Omega_a^2 u_a + Omega_b^2 u_b) and tau_i = sum_{b>=i} (p_b - v_i) x m a_b;
* joint springs about each joint's rest angle (``springref``: a pre-bent cable);
* the grip weld's three non-trivial rows (x, y, rotation z), with MuJoCo's soft-constraint
  reference acceleration (including the rows' velocity product Jdot qdot, which C MuJoCo
  subtracts: the gripped centre's centripetal acceleration and the rotation row's
  d/dt(-cos(alpha/2)/2) sum(omega)), impedance and regulariser (``body_invweight0``); equality rows
  only, so the constrained acceleration is the exact minimiser
  a = a0 + M^-1 J^T (J M^-1 J^T + R)^-1 (aref - J a0) that MuJoCo's Newton solver converges to;
* Euler with implicit damping: qacc = (M + h D)^-1 (qfrc_smooth + J^T lambda).

The out-of-plane weld rows have zero Jacobian and zero error in a planar chain and drop
out. Tests check every recorded sample against C MuJoCo.
"""
from __future__ import annotations

import dataclasses
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from dlo_jax.config import SimConfig, n_samples
from dlo_jax.sim import cable_xml, tcp_path
from dlo_jax.sim.batching import make_rollout, run_batched
from dlo_jax.sim.model import build_model


@dataclass(frozen=True)
class PlanarParams:
    """Constants of the step, read off the compiled MuJoCo model."""

    m: int  # joints
    seg: float
    clamp: tuple  # xy of the clamped capsule's centre
    mass: float
    izz: float
    armature: float
    stiffness: float
    springref: float  # rest angle of every joint (a pre-bent cable)
    damping: float
    dt: float
    invweight: tuple  # (translational, rotational) of the weld rows
    k: float  # reference stiffness and damping of the weld
    b: float
    solimp: tuple  # clipped (dmin, dmax, width, mid, power)


def weld_constants(m: mujoco.MjModel, body: int) -> dict:
    """The grip weld's soft-constraint constants as MuJoCo derives them: the reference
    stiffness and damping of solref (with MuJoCo's refsafe), clipped solimp, and the rows'
    regulariser scale ``body_invweight0`` (TCP + gripped body; translational, rotational)."""
    tc, dr = m.eq_solref[0]
    tc = max(tc, 2 * m.opt.timestep)  # MuJoCo's refsafe
    dmin, dmax, width, mid, power = m.eq_solimp[0]
    clip = lambda x: min(max(x, mujoco.mjMINIMP), mujoco.mjMAXIMP)  # noqa: E731
    dmin, dmax, mid = clip(dmin), clip(dmax), clip(mid)
    width, power = max(mujoco.mjMINVAL, width), max(1.0, power)
    iw = m.body_invweight0[m.body(cable_xml.TCP_BODY).id] + m.body_invweight0[body]
    return dict(invweight=(float(iw[0]), float(iw[1])),
                k=1.0 / (dmax * dmax * tc * tc * dr * dr), b=2.0 / (dmax * tc),
                solimp=(dmin, dmax, width, mid, power))


def impedance(x, dmin, dmax, width, mid, power):
    """MuJoCo's solimp impedance of a constraint violation |x|."""
    x = x / width
    a = x**power / mid ** (power - 1)
    b = 1 - (1 - x) ** power / (1 - mid) ** (power - 1)
    y = jnp.where(x < mid, a, b)
    imp = jnp.clip(dmin + y * (dmax - dmin), dmin, dmax)
    return jnp.where(x > 1.0, dmax, imp)


def planar_params(sim: SimConfig) -> PlanarParams:
    if sim.model != "planar":
        raise ValueError("planar_params needs sim.model=planar")
    m = build_model(sim)
    body = m.body("c0").id
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.body_iquat[body])
    rot = rot.reshape(3, 3)
    inertia = rot @ np.diag(m.body_inertia[body]) @ rot.T
    n = sim.cable.n_capsules
    seg = cable_xml.segment_length(sim)
    return PlanarParams(
        m=m.nv, seg=seg, clamp=((n - 1) * seg, 0.0), mass=float(m.body_mass[body]),
        izz=float(inertia[2, 2]), armature=float(m.dof_armature[0]),
        stiffness=float(m.jnt_stiffness[0]), springref=float(m.qpos_spring[0]),
        damping=float(m.dof_damping[0]),
        dt=float(m.opt.timestep), **weld_constants(m, body))


# the constants a randomized cable changes (the rest are the chain's shape, the timestep
# and the grip's solref and solimp): per-trajectory inputs of ``make_step``'s step
CABLE_FIELDS = ("mass", "izz", "stiffness", "springref", "damping", "invweight")


def cable_inputs(params) -> np.ndarray:
    """[B, 7] the ``CABLE_FIELDS`` (invweight: two columns) of B ``PlanarParams``."""
    return np.asarray([[q.mass, q.izz, q.stiffness, q.springref, q.damping, *q.invweight]
                       for q in params], np.float64)


def make_step(p: PlanarParams):
    """step(theta [m], omega [m], tcp [3] = (x, y, psi), cable [7] | None) -> (theta, omega),
    one Euler step; ``cable`` (``cable_inputs``' row) replaces ``p``'s ``CABLE_FIELDS``."""
    m, half = p.m, 0.5 * p.seg

    def suffix(x):
        return jnp.flip(jnp.cumsum(jnp.flip(x, 0), 0), 0)

    def cross(a, b):
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]

    def body_inertia(c, p):  # capsule centres [m, 2] -> spatial inertias [m, 3, 3]
        mc = p.mass * c
        row0 = jnp.stack([p.izz + jnp.sum(mc * c, -1), -mc[:, 1], mc[:, 0]], -1)
        zero, mass = jnp.zeros_like(c[:, 0]), jnp.full_like(c[:, 0], p.mass)
        return jnp.stack([row0, jnp.stack([-mc[:, 1], mass, zero], -1),
                          jnp.stack([mc[:, 0], zero, mass], -1)], -2)

    def step(theta, omega, tcp, cable=None, p=p):
        if cable is not None:
            p = dataclasses.replace(p, **dict(zip(CABLE_FIELDS[:-1], cable[:5])),
                                    invweight=(cable[5], cable[6]))
        dtype = theta.dtype
        phi = jnp.cumsum(theta)
        u = jnp.stack([jnp.cos(phi), jnp.sin(phi)], -1)  # [m, 2] capsule axes
        u_all = jnp.concatenate([jnp.asarray([[1.0, 0.0]], dtype), u], 0)
        p_c = jnp.asarray(p.clamp, dtype) - jnp.cumsum(half * (u_all[:-1] + u_all[1:]), 0)
        v = p_c + half * u  # joint anchors (vertex towards the clamp)
        # the chain's planar spatial quantities (omega, v_x, v_y at the origin), for the
        # O(m) articulated-body solves below instead of the dense mass matrix
        S = jnp.stack([jnp.ones((m,), dtype), v[:, 1], -v[:, 0]], -1)  # [m, 3] joint axes
        Ib = body_inertia(p_c, p)  # [m, 3, 3]
        # bias forces (Coriolis and centrifugal)
        Om = jnp.cumsum(omega)
        c = (Om * Om)[:, None] * u
        f = p.mass * half * (2.0 * jnp.cumsum(c, 0) - c)
        bias = suffix(cross(p_c, f)) - cross(v, suffix(f))
        qfrc = -p.stiffness * (theta - p.springref) - p.damping * omega - bias
        # weld rows: TCP point minus gripped centre, and the rotation error about z
        pc0 = p_c[-1]
        rel = pc0[None, :] - v  # [m, 2]
        alpha = tcp[2] - phi[-1]
        J = jnp.stack([rel[:, 1], -rel[:, 0], jnp.full((m,), -0.5) * jnp.cos(alpha / 2)], 0)
        pos = jnp.stack([tcp[0] - pc0[0], tcp[1] - pc0[1], jnp.sin(alpha / 2)])
        imp = impedance(jnp.linalg.norm(pos), *p.solimp)
        invw = jnp.asarray([p.invweight[0], p.invweight[0], p.invweight[1]], dtype)
        R = jnp.maximum(invw * (1 - imp) / imp, mujoco.mjMINVAL)
        # MuJoCo subtracts the rows' velocity product Jdot qdot from the reference
        # acceleration (the weld's error acceleration at zero qacc): minus the gripped
        # centre's centripetal acceleration, and d/dt(-cos(alpha/2)/2) * sum(omega)
        jdot_v = jnp.stack([-f[-1, 0] / p.mass, -f[-1, 1] / p.mass,
                            -0.25 * jnp.sin(alpha / 2) * Om[-1] ** 2])
        aref = -p.b * (J @ omega) - p.k * imp * pos - jdot_v
        # constrained acceleration with M, then the Euler step with M + h D
        arm = jnp.full((m,), p.armature, dtype)
        sol = chain_solve(S, Ib, arm, jnp.concatenate([qfrc[:, None], J.T], 1))  # [m, 4]
        a0, MiJt = sol[:, 0], sol[:, 1:]
        A = J @ MiJt + jnp.diag(R)
        lam = jnp.linalg.solve(A, aref - J @ a0)
        qfrc_total = qfrc + J.T @ lam
        qacc = chain_solve(S, Ib, arm + p.dt * p.damping, qfrc_total[:, None])[:, 0]
        omega = omega + p.dt * qacc
        return theta + p.dt * omega, omega

    return step


def sweep(f, carry, xs, reverse: bool = False):
    """``lax.scan(f, carry, xs, reverse)`` along a chain, written out on an accelerator.

    On a GPU the sweep is unrolled (a Python loop over the m links): every operation is
    then elementwise over the batch of chains and XLA fuses them into few kernels, where
    a loop would launch its body per link. On the CPU it is a ``lax.scan``: the unrolled
    50-link step takes several times longer to compile, and runs no faster
    (benchmarks/RESULTS.md, "Chain sweeps on the CPU"). Same arithmetic either way."""
    if jax.default_backend() == "cpu":
        return jax.lax.scan(f, carry, xs, reverse=reverse)
    m = jax.tree_util.tree_leaves(xs)[0].shape[0]
    ys = [None] * m
    for i in (range(m - 1, -1, -1) if reverse else range(m)):
        carry, ys[i] = f(carry, jax.tree_util.tree_map(lambda x: x[i], xs))
    return carry, jax.tree_util.tree_map(lambda *y: jnp.stack(y), *ys)


def chain_solve(S, Ib, d, rhs):
    """x = (M + diag d)^-1 rhs for a serial chain, in O(m): the articulated-body recursion.

    M_ij = S_i^T (sum_{b >= max(i, j)} Ib_b) S_j is the joint-space mass matrix of a chain
    whose joint i (motion subspace ``S [m, 3]``) carries bodies i .. m-1 (inertias
    ``Ib [m, 3, 3]``, all in one frame); ``d [m]`` adds to its diagonal (armature, h *
    damping); ``rhs [m, r]``. The backward sweep (tip to root) folds each body's
    articulated inertia into its parent's; the forward sweep (root to tip) passes the
    accelerations out (``sweep``: unrolled on a GPU, where a batched dense Cholesky of the
    [m, m] matrix would be a solver call per step).
    """
    def back(c, x):  # c: articulated inertia [3, 3] and bias force [3, r] for the parent
        IA, pA = c
        Si, Ibi, di, ri = x
        Ii = Ibi + IA
        U = Ii @ Si  # [3]
        D = Si @ U + di
        u = ri - Si @ pA  # [r]
        return (Ii - jnp.outer(U, U) / D, pA + jnp.outer(U, u) / D), (U, D, u)

    def forward(a, x):  # a: spatial acceleration of the parent (the clamp: 0) [3, r]
        U, D, u, Si = x
        xi = (u - U @ a) / D
        return a + jnp.outer(Si, xi), xi

    pA = jnp.zeros((3, rhs.shape[1]), rhs.dtype)
    _, (Us, Ds, us) = sweep(back, (jnp.zeros_like(Ib[0]), pA), (S, Ib, d, rhs), reverse=True)
    return sweep(forward, jnp.zeros_like(pA), (Us, Ds, us, S))[1]


class JaxPlanarSimulator:
    """``sim.backend=jax``: the planar step above, jit + vmap over trajectories + scan."""

    backend = "jax"
    # takes one cable per trajectory (``sims``): vmapped inputs of the step
    randomizable = True

    def __init__(self, sim: SimConfig, ds):
        self.sim, self.ds = sim, ds
        self._params = params = planar_params(sim)
        self.nq = params.m
        step = make_step(params)
        self._prepare, path = tcp_path.make_path(ds, sim)
        rollout = dict(q0=np.zeros(params.m), w0=np.zeros(params.m), path=path,
                       dt=sim.timestep, record_every=ds.record_every,
                       n_samples=n_samples(ds, sim))
        xy_psi = jnp.asarray([0, 1, 3])
        self._fn = make_rollout(lambda th, om, pose: step(th, om, pose[xy_psi]), **rollout)
        # compiled on the first randomized call only
        self._fn_cable = make_rollout(
            lambda th, om, pose, cable: step(th, om, pose[xy_psi], cable), **rollout)

    def simulate(self, waypoints, progress=None, sims=None):
        """``sims``: a ``SimConfig`` per trajectory [B] (a randomized cable each): its
        constants (``CABLE_FIELDS``, read off its compiled model) enter the step as inputs."""
        if sims is None:
            return run_batched(self._fn, self._prepare(waypoints), self.sim.mjx_batch, progress)
        # two MuJoCo compiles per cable, the host's share of a randomized call: over all
        # cores (the compiler runs outside the GIL)
        with ThreadPoolExecutor(os.cpu_count()) as pool:
            params = list(pool.map(planar_params, sims))
        fixed = dataclasses.replace(self._params, **{k: 0.0 for k in CABLE_FIELDS[:-1]},
                                    invweight=(0.0, 0.0))
        for q in params:
            if dataclasses.replace(q, **{k: 0.0 for k in CABLE_FIELDS[:-1]},
                                   invweight=(0.0, 0.0)) != fixed:
                raise ValueError("sims: only the cable's CABLE_FIELDS may differ from sim's")
        return run_batched(self._fn_cable, self._prepare(waypoints), self.sim.mjx_batch,
                           progress, extra=cable_inputs(params))
