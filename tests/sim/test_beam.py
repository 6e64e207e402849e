"""Static shapes of every cable preset against Euler-Bernoulli beam theory.

The free span runs from the clamped capsule's inner vertex to the gripped capsule's inner
vertex, Ls = (n - 2) L; both ends are clamped (the grip holds psi). Small deflections (5 mm
on ~0.47 m), so linear theory holds to ~(w/Ls)^2. The TCP is moved towards the clamp by the
span's shortening 1/2 int w'^2 ds, so the inextensible chain carries no tension. Joint
damping is raised for the test only (a static shape does not depend on it) so the cable
settles within 3 s.
"""
import dataclasses

import numpy as np
import pytest
from omegaconf import OmegaConf

from dlo_jax.config import CableConfig, DatasetConfig, SimConfig
from dlo_jax.sim import cable_xml
from dlo_jax.sim.backends import make_simulator
from dlo_jax.sim.model import build_model, capsule_centers, chain
from tests.conftest import ROOT

PRESETS = ("paper", "lab_cable", "lab_wire")
DEFLECTION = 0.005  # [m]


def preset(name: str) -> CableConfig:
    raw = OmegaConf.to_container(OmegaConf.load(ROOT / "dlo_jax" / "conf" / "sim" / "cable" / f"{name}.yaml"))
    cab = CableConfig(**raw)
    cab.validate()
    return cab


def joint_moments(sim: SimConfig, qpos: np.ndarray, axis: int) -> np.ndarray:
    """The bending moment each joint carries [n-1], clamp first: MuJoCo's spring / cable
    plugin torque (``qfrc_passive`` at rest); for the spatial model its component about
    the capsule frame's ``axis``."""
    import mujoco

    m = build_model(sim)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    tau = d.qfrc_passive.copy()
    return tau if sim.model == "planar" else tau.reshape(-1, 3)[:, axis]


def settled(sim: SimConfig, pose, backend: str = "mujoco", with_qpos: bool = False,
            duration: float = 3.0):
    """Capsule centres [n, 3] after the TCP moved to ``pose`` (x, y, z, psi) in 1 s and
    held it until ``duration``, with joint damping 0.2 x the joint stiffness (and the joint
    positions)."""
    cab = dataclasses.replace(sim.cable, damping=0.2 * cable_xml.bending_stiffness(sim))
    sim = dataclasses.replace(sim, cable=cab, backend=backend)
    ds = DatasetConfig(n_trajectories=1, duration=duration, move_time=1.0, x_range=(0.0, 0.4),
                       y_range=(-0.05, 0.05), z_range=(0.0, 0.3))
    wp = np.array([[[0.0, 0.0, sim.tcp_height, 0.0], list(pose)]])
    q = make_simulator(sim, ds).simulate(wp)
    end = capsule_centers(q[0, -1].astype(np.float64), chain(sim))
    before = capsule_centers(q[0, -6].astype(np.float64), chain(sim))
    assert np.abs(end - before).max() < 1e-6, "not settled"
    return (end, q[0, -1].astype(np.float64)) if with_qpos else end


def span(sim: SimConfig):
    """Arc coordinate s [n] of each capsule centre from the clamp vertex, and the span Ls."""
    seg = cable_xml.segment_length(sim)
    n = sim.cable.n_capsules
    s = sim.clamp_vertex_x - np.arange(n) * seg
    return s, (n - 2) * seg


def shortening(ws, s):
    """1/2 int w'(s)^2 ds of a deflection sampled finely on s."""
    dw = np.gradient(ws, s)
    return 0.5 * np.trapezoid(dw * dw, s)


@pytest.mark.parametrize("name", PRESETS)
@pytest.mark.parametrize("model", ["planar", "spatial"])
def test_clamped_guided_shape(name, model):
    """TCP moved sideways by D, psi held: w(s) = D (3 u^2 - 2 u^3), u = s / Ls. A uniform
    rest curvature (lab_wire's pre-bend) adds a uniform moment carried by the two clamped
    ends and leaves this shape unchanged. The shape does not depend on EI: the next test
    checks the forces."""
    cab = preset(name)
    if model == "spatial" and cab.rest_curvature:
        pytest.skip("pre-bent cables are planar only (sim.cable.rest_curvature)")
    sim = SimConfig(model=model, cable=cab)
    s, Ls = span(sim)
    fine = np.linspace(0.0, Ls, 2001)
    u = fine / Ls
    dx = shortening(DEFLECTION * (3 * u**2 - 2 * u**3), fine)
    c = settled(sim, (dx, DEFLECTION, sim.tcp_height, 0.0))
    u = s / Ls
    w = DEFLECTION * (3 * u**2 - 2 * u**3)
    inner = slice(1, cab.n_capsules - 1)
    assert np.abs(c[inner, 1] - w[inner]).max() < 0.01 * DEFLECTION
    assert np.abs(c[:, 2] - sim.tcp_height).max() < 1e-6  # stays in its plane



def weld_force(sim: SimConfig, qpos: np.ndarray, pose) -> np.ndarray:
    """The grip weld's constraint force [6] (C MuJoCo) at the state qpos, at rest."""
    import mujoco

    m = build_model(sim)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.mocap_pos[0] = pose[:3]
    d.mocap_quat[0] = [np.cos(pose[3] / 2), 0, 0, np.sin(pose[3] / 2)]
    mujoco.mj_forward(m, d)
    return d.efc_force[:6].copy()


@pytest.mark.parametrize("name", PRESETS)
def test_clamped_guided_forces_are_beam_theory(name):
    """EI itself: with the TCP where the grip carries no axial force (found by bisection:
    the inextensible chain makes the axial force swing from tension to buckling within a
    2 % change of the shortening), the lateral force is V = 12 EI D / L^3 and every joint
    carries M(s) = EI (w''(s) + k0), w'' = D (6 - 12 u) / L^2 (MuJoCo's joint spring
    torque -k (theta - theta0); theta = -w'' L_capsule walking from the clamp in -x, the
    pre-bend theta0 = k0 L_capsule counter-clockwise). The discrete chain behaves
    as a beam spanning the two end capsules' centres, L = (n - 1) L_capsule (with the
    vertex-to-vertex span (n - 2) L_capsule both come out (48/49)^3 = 0.94 low)."""
    cab = preset(name)
    sim = SimConfig(cable=cab)
    seg = cable_xml.segment_length(sim)
    L = (cab.n_capsules - 1) * seg
    fine = np.linspace(0.0, L, 2001)
    u = fine / L
    dx0 = shortening(DEFLECTION * (3 * u**2 - 2 * u**3), fine)
    lo, hi = 0.98 * dx0, 1.03 * dx0  # tension at lo, compression at hi

    def at(dx):
        pose = (dx, DEFLECTION, sim.tcp_height, 0.0)
        _, q = settled(sim, pose, with_qpos=True, duration=5.0)
        return weld_force(sim, q, pose), q

    assert at(lo)[0][0] > 0 > at(hi)[0][0]
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        f, _ = at(mid)
        lo, hi = (mid, hi) if f[0] > 0 else (lo, mid)
    f, q = at(hi)
    EI = cab.youngs_modulus * np.pi * cab.radius**4 / 4
    V = 12 * EI * DEFLECTION / L**3
    assert abs(f[0]) * L**2 / (6 * EI) < 0.005  # the axial force moves the moments < 0.5 %
    assert abs(abs(f[1]) - V) < 0.02 * V
    uj = (np.arange(cab.n_capsules - 1) + 0.5) / (cab.n_capsules - 1)  # joints along L
    moment = EI * (DEFLECTION * (6 - 12 * uj) / L**2 + cab.rest_curvature)
    bending = EI * DEFLECTION * 6 / L**2
    assert np.abs(joint_moments(sim, q, axis=2) - moment).max() < 0.03 * bending


@pytest.mark.parametrize("name,backend", [("paper", "mujoco"), ("lab_cable", "mujoco")])
def test_gravity_sag_of_a_clamped_clamped_span(name, backend):
    """Uniform load q = (mass per length) g on a span clamped at both ends:
    w(s) = q s^2 (Ls - s)^2 / (24 EI), max q Ls^4 / (384 EI) at mid-span. g is scaled
    so the sag is 5 mm (at 9.81 the paper cable sags ~6 cm: beyond linear theory). With the
    span's length fixed, the sag's size follows from the shortening; its profile tells
    bending (u^2 (1-u)^2) from a string under tension (a parabola, 19 % apart at the
    quarter points). Measured: 2.5 % of the sag at most, the capsules' weight lumped at
    their centres and the rigid end capsules. (With the end distance imposed, the sag's size
    follows from it: EI is checked by the forces of the clamped-guided test.)"""
    cab = preset(name)
    sim = SimConfig(model="spatial", cable=cab)
    m = build_model(sim)
    seg = cable_xml.segment_length(sim)
    EI = cab.youngs_modulus * np.pi * cab.radius**4 / 4
    s, Ls = span(sim)
    q_per_g = float(m.body_mass[m.body("cB_1").id]) / seg
    g = DEFLECTION * 384 * EI / (q_per_g * Ls**4)
    sim = dataclasses.replace(sim, gravity=g)
    q = q_per_g * g

    def sag(x):
        return q * x**2 * (Ls - x) ** 2 / (24 * EI)

    fine = np.linspace(0.0, Ls, 2001)
    c = settled(sim, (shortening(sag(fine), fine), 0.0, sim.tcp_height, 0.0), backend)
    inner = slice(1, cab.n_capsules - 1)
    w = np.clip(sag(np.clip(s, 0, Ls)), 0, None)
    assert abs((sim.tcp_height - c[:, 2]).max() - DEFLECTION) < 0.02 * DEFLECTION
    assert np.abs((sim.tcp_height - c[inner, 2]) - w[inner]).max() < 0.03 * DEFLECTION
    assert np.abs(c[:, 1]).max() < 1e-6
