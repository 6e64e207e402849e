"""The observation model and state estimator (eval/observe.py), against values derived
by hand: curves with known derivatives, noise and dropout statistics, exact latencies;
markers seen in 3D for the spatial model."""
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import (ConfigError, ControllerConfig, EvalConfig, ObservationConfig,
                            RepresentationConfig, SimConfig)
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.eval import closed_loop, observe
from dlo_jax.eval.observe import make_observer
from dlo_jax.env.plant import MujocoPlant
from dlo_jax.sim.model import build_model, capsule_centers, chain
from tests.env.test_plant import DT as DT3
from tests.env.test_plant import REP as REP3
from tests.env.test_plant import SIM as SIM3
from tests.env.test_plant import _tcp_sequence
from tests.toys import rigid_step

SIM = SimConfig()  # the paper cable: 50 capsules of 1 cm, span 0.49 m
SEG = 0.01
SPAN = 0.49
REP = RepresentationConfig()  # nodes at capsules 2, 7, ..., 47
S_NODES = np.arange(2, 48, 5) * SEG
S_KNOTS = np.concatenate([[0.0], observe.marker_arc(SPAN, 9), [SPAN]])
H = SPAN / 10  # knot spacing


def arc(s, R, psi0=0.0):
    """A circle of radius R by arc length from the origin, tangent (cos psi0, sin psi0)
    at s = 0: points [.., 2] and unit tangents [.., 2]."""
    s = np.asarray(s, np.float64)
    phi = psi0 + s / R
    p = np.stack([R * (np.sin(phi) - np.sin(psi0)), R * (np.cos(psi0) - np.cos(phi))], -1)
    return p, np.stack([np.cos(phi), np.sin(phi)], -1)


def helix(s, a, b):
    """A helix by arc length: (a cos(s/c), a sin(s/c), b s/c), c = sqrt(a^2 + b^2)."""
    c = math.hypot(a, b)
    s = np.asarray(s, np.float64)
    p = np.stack([a * np.cos(s / c), a * np.sin(s / c), b * s / c], -1)
    t = np.stack([-a / c * np.sin(s / c), a / c * np.cos(s / c), np.full_like(s, b / c)], -1)
    return p, t


def spline_nodes(curve, kind="cubic"):
    p, t = curve(S_KNOTS)
    W = observe.arc_matrix(S_KNOTS, S_NODES, kind)
    est = observe.estimate_nodes(W, jnp.asarray(p[1:-1]), jnp.asarray(p[0]), jnp.asarray(t[0]),
                                 jnp.asarray(p[-1]), jnp.asarray(t[-1]))
    return np.asarray(est), curve(S_NODES)[0]


@pytest.mark.parametrize("R, psi0", [(0.15, 0.0), (0.1, 0.7), (0.3, -1.0)])
def test_cubic_estimator_recovers_a_circular_arc_within_the_spline_bound(R, psi0):
    """Clamped cubic spline error <= 5/384 h^4 max|f''''| per coordinate (Hall & Meyer
    1976); for a circle by arc length |x''''|, |y''''| <= 1 / R^3, so the node error is
    <= sqrt(2) 5/384 h^4 / R^3 (0.11 mm for R = 0.1 m); the polyline is <= h^2 / (8 R)."""
    est, true = spline_nodes(lambda s: arc(s, R, psi0))
    err = np.linalg.norm(est - true, axis=-1).max()
    assert err <= math.sqrt(2) * 5 / 384 * H**4 / R**3 + 1e-6  # + float32 rounding
    est, true = spline_nodes(lambda s: arc(s, R, psi0), "linear")
    err_lin = np.linalg.norm(est - true, axis=-1).max()
    assert err_lin <= H**2 / (8 * R) + 1e-6 and err_lin > 10 * err  # cubic: far better


def test_cubic_estimator_recovers_a_helix_in_3d():
    a, b = 0.1, 0.05
    c = math.hypot(a, b)
    est, true = spline_nodes(lambda s: helix(s, a, b))
    assert np.linalg.norm(est - true, axis=-1).max() <= math.sqrt(2) * 5 / 384 * H**4 * a / c**4 + 1e-6


def test_arc_matrix_is_the_clamped_cubic_spline_of_scipy():
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(0)
    y, d = rng.normal(size=11), rng.normal(size=2)
    W = observe.arc_matrix(S_KNOTS, S_NODES)
    ref = CubicSpline(S_KNOTS, y, bc_type=((1, d[0]), (1, d[1])))(S_NODES)
    np.testing.assert_allclose(W @ np.concatenate([y, d]), ref, atol=1e-12)
    with pytest.raises(ValueError, match="increasing"):
        observe.arc_matrix([0.0, 0.0, 1.0], [0.5])


def bent_capsules(R, n=50):
    """Capsule centres [n, 2] on a circle of radius R, one seg apart along the arc."""
    return arc(np.arange(n) * SEG, R)[0].astype(np.float32)


def test_exact_camera_and_estimator_recover_the_true_nodes_of_a_bent_cable():
    """No noise, latency or dropout: the observer's estimate of a cable bent on a circle is
    its nodes to the spline bound plus the markers' chord error (a marker between two
    capsule centres lies on their chord: <= seg^2 / (8 R))."""
    R = 0.15
    caps = bent_capsules(R)
    tcp = jnp.zeros((8,), jnp.float32).at[2].set(0.15)  # psi = 0: the arc's tangent at s = 0
    cfg = ObservationConfig(kind="markers", estimator="alpha_beta", noise_std=0.0, latency_frames=0)
    ob = observe.make_observer(cfg, SIM, REP, 0.02)
    # the clamp knot is the last capsule and its tangent is +x in the observer: put the
    # clamp end of the arc there by rotating the whole cable (the TCP's psi follows)
    _, t_end = arc(SPAN, R)
    rot = -math.atan2(t_end[1], t_end[0])
    Rm = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
    caps = (caps @ Rm.T).astype(np.float32)
    tcp = tcp.at[3].set(rot)
    st = jax.jit(ob.init)(jax.random.PRNGKey(0), caps, tcp)
    est = ob.estimate(st, tcp)
    err = np.linalg.norm(np.asarray(est.pos) - (caps[REP.node_indices()] - caps[0]), axis=-1)
    bound = math.sqrt(2) * 5 / 384 * H**4 / R**3 + SEG**2 / (8 * R) + 1e-6
    assert err.max() <= bound and np.all(np.asarray(est.vel) == 0)


@pytest.mark.parametrize("D", [2, 3])
def test_marker_noise_has_the_configured_std(D):
    """72,000 (D=2) coordinates: the sample std of N(0, s^2) has a standard error of
    s / sqrt(2 n) (0.26 %); accept within 5 of them, and the mean within 5 s / sqrt(n)."""
    caps = jnp.asarray(np.pad(bent_capsules(0.2), ((0, 0), (0, D - 2))))
    s_m = observe.marker_arc(SPAN, 9)
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    m, vis = jax.jit(jax.vmap(lambda k: observe.observe_markers(k, caps, s_m, SEG, 0.002, 0.0)))(keys)
    e = np.asarray(m, np.float64) - np.asarray(observe.points_along(caps, s_m, SEG))
    n = e.size
    assert np.asarray(vis).all()
    assert abs(e.std() / 0.002 - 1) < 5 / math.sqrt(2 * n)
    assert abs(e.mean()) < 5 * 0.002 / math.sqrt(n)


def test_dropout_rate_is_within_a_binomial_band_and_dropped_markers_hold():
    p = 0.2
    caps = jnp.asarray(bent_capsules(0.2))
    s_m = observe.marker_arc(SPAN, 9)
    keys = jax.random.split(jax.random.PRNGKey(2), 4000)
    _, vis = jax.vmap(lambda k: observe.observe_markers(k, caps, s_m, SEG, 0.0, p))(keys)
    miss = 1 - np.asarray(vis, np.float64)
    assert abs(miss.mean() - p) < 5 * math.sqrt(p * (1 - p) / miss.size)
    # independent per marker: the 9 markers' miss rates agree too (each within its band)
    assert np.all(np.abs(miss.mean(0) - p) < 5 * math.sqrt(p * (1 - p) / len(miss)))
    # hold: the cable moves from shape A to shape B at 95 % dropout; after one frame each
    # held marker is exactly A's or B's, most still A's
    cfg = ObservationConfig(kind="markers", estimator="alpha_beta", noise_std=0.0, dropout=0.95, latency_frames=0,
                            fps=50.0)
    ob = observe.make_observer(cfg, SIM, REP, 0.02)
    tcp = jnp.zeros((8,), jnp.float32)
    a, b = bent_capsules(1.0), bent_capsules(0.5)
    # 50 fps: one frame at the end of interval 0
    _, st = play(ob, np.stack([a, b]), np.stack([tcp, tcp]), jax.random.PRNGKey(3))
    held = np.asarray(st.held)
    ma, mb = (np.asarray(observe.points_along(jnp.asarray(c), s_m, SEG)) for c in (a, b))
    is_a = np.linalg.norm(held - ma, axis=-1) < 1e-6
    is_b = np.linalg.norm(held - mb, axis=-1) < 1e-6
    assert np.all(is_a ^ is_b) and is_a.sum() >= 5


def test_markerless_virtual_markers_slide_along_the_arc_by_the_end_offsets():
    """Straight cable, no noise: virtual marker j lies at a + (span - a - b) f_j, f_j =
    (j + 1) / 10, a, b in [0, end_offset]: within end_offset max(f, 1 - f) of marker j,
    exactly on it with no offsets; offsets do happen."""
    caps = jnp.asarray(np.stack([np.arange(50) * SEG, np.zeros(50)], -1), jnp.float32)
    s_m = observe.marker_arc(SPAN, 9)
    f = (np.arange(9) + 1) / 10

    @jax.jit
    def vm(keys, off, noise):  # [B, 2] -> virtual markers [B, 9, 2]
        return jax.vmap(lambda k: observe.observe_markerless(
            k, caps, SPAN, SEG, 9, 50, noise, off, 0.0)[0])(keys)

    x0 = np.asarray(vm(jax.random.split(jax.random.PRNGKey(0), 200), 0.0, 0.0))  # one shape: one compile
    np.testing.assert_allclose(x0[..., 0], np.broadcast_to(s_m, (200, 9)), atol=1e-6)
    x = np.asarray(vm(jax.random.split(jax.random.PRNGKey(4), 200), 0.01, 0.0))
    d = x[..., 0] - s_m
    assert np.all(np.abs(d) <= 0.01 * np.maximum(f, 1 - f) + 1e-6)
    assert np.abs(d).max() > 0.005 and np.all(x[..., 1] == 0)
    # noise: the virtual markers scatter about the cable (off-axis std ~ the noise, less
    # for averaging two detected points)
    y = np.asarray(vm(jax.random.split(jax.random.PRNGKey(5), 200), 0.0, 0.002))
    assert 0.5 * 0.002 < y[..., 1].std() < 1.05 * 0.002


def play(ob, caps, tcp, key=jax.random.PRNGKey(0)):
    """The observer over plant samples caps [T + 1, N, 2], tcp [T + 1, 8] (one jitted
    program: init on sample 0, then one model interval per sample) -> (estimated
    positions after each interval [T, n, 2], the final ObserverState)."""
    @jax.jit
    def run(key, caps, tcp):
        def body(st, x):
            st = ob.interval(st, *x)
            return st, st.pos

        st, pos = jax.lax.scan(body, ob.init(key, caps[0], tcp[0]),
                               (caps[1:], tcp[1:], jnp.arange(caps.shape[0] - 1)))
        return pos, st

    return run(key, jnp.asarray(caps, jnp.float32), jnp.asarray(tcp, jnp.float32))


def line_capsules(phi):
    """A straight cable through the clamp (0.49, 0) at angle phi: capsule centres [50, 2]
    (capsule i at arc s_i from the TCP end) and the TCP state [8] (psi = phi)."""
    u = np.array([math.cos(phi), math.sin(phi)])
    caps = np.array([SPAN, 0.0]) - (SPAN - np.arange(50) * SEG)[:, None] * u
    tcp = np.zeros(8)
    tcp[:2], tcp[3] = caps[0], phi
    return caps.astype(np.float32), tcp.astype(np.float32)


def test_latency_delays_the_estimate_by_exactly_one_frame():
    """A straight cable turning about the clamp, seen at 50 fps (one frame at the end of
    each 20 ms interval), no noise, alpha = 1 (the estimate is the measurement): with one
    frame of latency the estimate after interval j is the cable of frame j (t = j dt),
    without latency that of frame j + 1; linear interpolation is exact on a straight
    line: s_node (cos, sin) phi."""
    phis = 0.02 * np.arange(12) ** 1.5
    outs = {}
    for L in (0, 1):
        cfg = ObservationConfig(kind="markers", estimator="alpha_beta", noise_std=0.0, latency_frames=L, fps=50.0,
                                filter_alpha=1.0, interpolation="linear")
        caps, tcp = (np.stack(x) for x in zip(*map(line_capsules, phis)))
        outs[L] = np.asarray(play(observe.make_observer(cfg, SIM, REP, 0.02), caps, tcp)[0])
    true = S_NODES[None, :, None] * np.stack([np.cos(phis), np.sin(phis)], -1)[:, None]
    np.testing.assert_allclose(outs[0], true[1:], atol=2e-6)
    np.testing.assert_allclose(outs[1], true[:-1], atol=2e-6)


def test_frame_schedule_is_exact_over_long_trials():
    p, q = observe.frame_schedule(40.0, 0.02)
    assert (p, q) == (4, 5)
    j = np.arange(1500)  # 30 s of 20 ms intervals
    per = ((j + 1) * p) // q - (j * p) // q
    assert per.sum() == 1200 and set(per) == {0, 1}  # 40 fps, never two in 20 ms
    with pytest.raises(ConfigError, match=r"eval\.observation\.fps"):
        observe.frame_schedule(math.pi * 10, 0.02)


def test_alpha_beta_velocity_converges_to_a_translation_speed():
    """Filter alone: nodes [10, 3] translating at v from a zero-velocity start."""
    v = np.array([0.1, -0.05, 0.02])
    z0 = np.random.default_rng(0).normal(size=(10, 3))
    T = 0.025
    x, vel = jnp.asarray(z0), jnp.zeros((10, 3))
    for k in range(1, 200):
        x, vel = observe.alpha_beta(x, vel, jnp.asarray(z0 + v * k * T), T, 0.5, 0.1)
    np.testing.assert_allclose(np.asarray(vel), np.broadcast_to(v, (10, 3)), atol=1e-5)


def test_estimator_velocity_on_a_translating_cable_is_its_speed():
    """40 fps, one frame of latency, linear interpolation: the cable slides at v while the
    TCP stays (nodes 1..8 lie between two markers, so they ride with them); after the
    filter settles their TCP-relative velocity is v and their position lags one frame."""
    v = np.array([0.03, 0.04])
    cfg = ObservationConfig(kind="markers", estimator="alpha_beta", noise_std=0.0, interpolation="linear")
    ob = observe.make_observer(cfg, SIM, REP, 0.02)
    caps0, tcp = line_capsules(0.0)
    # 3 s; the capsules move linearly inside each interval
    caps = caps0 + v * 0.02 * np.arange(151)[:, None, None]
    _, st = play(ob, caps, np.broadcast_to(tcp, (151, 8)))
    vel = np.asarray(ob.estimate(st, tcp).vel)
    np.testing.assert_allclose(vel[1:9], np.broadcast_to(v, (8, 2)), atol=2e-4)
    t_seen = (3.0 * 40 // 1 - 1) / 40  # the last delivered frame: captured one frame ago
    np.testing.assert_allclose(np.asarray(st.pos)[1:9],
                               (caps0[REP.node_indices()] - caps0[0] + v * t_seen)[1:9],
                               atol=2e-5)
    # predict: extrapolated over the estimate's age (one frame here: the frame of t = 3 s
    # was just captured, the one before delivered): the cable as it is now
    assert float(st.age) == pytest.approx(3.0 - t_seen, abs=1e-6)
    now = observe.make_observer(dataclasses.replace(cfg, predict=True), SIM, REP, 0.02)
    np.testing.assert_allclose(np.asarray(now.estimate(st, tcp).pos)[1:9],
                               (caps0[REP.node_indices()] - caps0[0] + v * 3.0)[1:9], atol=5e-5)


@pytest.mark.parametrize("kw, key", [
    ({"kind": "camera"}, "kind"), ({"n_markers": 0}, "n_markers"), ({"fps": 0.0}, "fps"),
    ({"noise_std": -0.001}, "noise_std"), ({"latency_frames": -1}, "latency_frames"),
    ({"dropout": 1.0}, "dropout"), ({"interpolation": "quintic"}, "interpolation"),
    ({"filter_alpha": 0.0}, "filter_alpha"), ({"filter_beta": 3.5}, "filter_beta"),
    ({"estimator": "ukf"}, "estimator"), ({"kalman_accel": 0.0}, "kalman_accel"),
    ({"kalman_tau": 0.0}, "kalman_tau"), ({"kalman_modes": -1}, "kalman_modes"),
    ({"kalman_prior_err": -0.1}, "kalman_prior_err"), ({"kalman_prior": "model"}, "kalman_prior"),
    ({"n_dense": 1}, "n_dense"), ({"end_offset": 0.2}, "end_offset"), ({"seed": "x"}, "seed"),
])
def test_bad_observation_values_name_the_key(kw, key):
    with pytest.raises(ConfigError, match=rf"^eval\.observation\.{key}="):
        EvalConfig.from_dict({"observation": kw}, SIM)
    assert EvalConfig.from_dict({}, SIM).observation.kind == "exact"


@pytest.mark.parametrize("plant_kind", ["jax", "mujoco"])
def test_closed_loop_trial_on_markers_is_judged_on_the_true_cable(plant_kind):
    """Tiny cable, 0.4 s, markers with 1 mm noise, latency and dropout: the trial runs,
    stays finite, the controller's estimate is off the true nodes (obs_err > 0), and the
    errors that decide success are the true cable's distances to the target."""
    from dlo_jax.env.plant import JaxPlant, MujocoPlant
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds, dt = tiny_sim(), tiny_ds("/tmp"), 0.02
    c = ControllerConfig(n_samples=8, horizon=2, dt=0.04, noise_window=8,
                         noise_std=(0.05, 0.05, 0.0, 0.0), r=(0.0,), q=(100.0,),
                         temperature=0.01, warm_start="hold")
    mp = make_mppi(c, rigid_step, {},
                   Scene(2, dt, sim.tcp_height, (sim.clamp_vertex_x, 0.0), sim.reach))
    ob = observe.make_observer(ObservationConfig(kind="markers", noise_std=0.001, dropout=0.1),
                               sim, ds.representation, dt)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    okeys = jax.random.split(jax.random.PRNGKey(1), 2)
    if plant_kind == "jax":
        plant = JaxPlant(sim, ds.representation, dt)
        start = np.asarray(plant.absolute_nodes(plant.init()))[None]
        tgt = np.concatenate([start + [0.003, 0.001], start + [0.002, -0.001]]).astype(np.float32)
        run = closed_loop.make_jax_batch(plant, mp, c, dt, 10, observer=ob)
        tr = jax.tree_util.tree_map(np.asarray, run({}, keys, jnp.asarray(tgt), okeys))
    else:
        plant = MujocoPlant(sim, ds.representation, dt)
        start = plant.absolute_nodes(plant.init(1))
        tgt = np.concatenate([start + [0.003, 0.001], start + [0.002, -0.001]]).astype(np.float32)
        tr = closed_loop.run_mujoco_batch(plant, mp, c, dt, 10, {}, keys, tgt, observer=ob,
                                          obs_keys=okeys)
    assert all(np.isfinite(np.asarray(v, np.float64)).all() for v in tr.values())
    assert tr["obs_err"].shape == (2, 10, 2) and tr["obs_err"].max() > 0
    np.testing.assert_allclose(tr["err"][:, -1],
                               np.linalg.norm(tr["final_nodes"] - tgt, axis=-1), atol=1e-6)
    s = closed_loop.summarize(tr, c.dt, 0.02)
    assert s["n_success"] == 2 and tr["ok"].all()  # 3 mm targets on a 6 cm cable


CAM = ObservationConfig(kind="markers", n_markers=3, noise_std=0.0, latency_frames=0)


def _estimate(dim, caps, tcp):
    obs = make_observer(CAM, SIM3, REP3, DT3, dim)
    return obs.estimate(obs.init(jax.random.PRNGKey(0), jnp.asarray(caps), jnp.asarray(tcp)),
                        jnp.asarray(tcp))


def test_3d_markers_give_the_nodes_of_the_inclined_start_exactly():
    """The straight start rising to the raised clamp: a line, which the clamped cubic
    through the markers, with the end tangents of the inclined cable, reproduces."""
    caps = capsule_centers(build_model(SIM3).qpos0.copy(), chain(SIM3))
    tcp = np.array([0.0, 0.0, SIM3.tcp_height, 0.0, 0, 0, 0, 0], np.float32)
    est = _estimate(3, caps, tcp)
    want = caps[REP3.node_indices()] - tcp[:3]
    assert est.pos.shape == (2, 3) and abs(want[:, 2]).min() > 1e-3
    np.testing.assert_allclose(np.asarray(est.pos), want, atol=1e-6)


def test_the_xy_of_the_3d_estimate_is_the_planar_estimate():
    """Interpolation along the arc is linear per coordinate, so projecting a 3D estimate
    gives the 2D observer's estimate of the same cable (a 3D shape after a move)."""
    c = MujocoPlant(SIM3, REP3, DT3)
    seq = _tcp_sequence()
    ps = c.advance(c.init(1), seq[None])
    caps = c.capsules(ps)[0]
    e3, e2 = _estimate(3, caps, seq[-1]), _estimate(2, caps, seq[-1])
    np.testing.assert_allclose(np.asarray(e3.pos[:, :2]), np.asarray(e2.pos), atol=1e-6)
    # and close to the true nodes (3 markers on a 5 cm cable: within a millimetre)
    np.testing.assert_allclose(np.asarray(e3.pos), ps.rel[0], atol=1e-3)


# ------------------------------------------------------- the Kalman estimator (issue 33)

KALMAN = ObservationConfig(kind="markers", estimator="kalman")
ALPHA_BETA = ObservationConfig(kind="markers", estimator="alpha_beta")


def dragged_cable(cy):
    """A cable the TCP drags sideways: the TCP at (0, cy(t)) with psi = 0, the clamp at
    (0.49, 0); capsule i at (s_i, cy w(s_i / span)) with w the smoothstep 1 - 3u^2 + 2u^3
    (both end tangents +x, as the spline assumes). Not the estimator's TCP prior (w(0.5)
    = 0.5 against a(0.5) = 0.448; w is not a fitted gain), so the filter has to learn the
    rest. ``cy [S]`` -> capsule centres [S, 50, 2], TCP states [S, 8] (the TCP's velocity
    its backward difference over 20 ms, as a plant reports it)."""
    u = np.arange(50) * SEG / SPAN
    w = 1 - 3 * u**2 + 2 * u**3
    caps = np.stack([np.broadcast_to(u * SPAN, (len(cy), 50)), cy[:, None] * w], -1)
    tcp = np.zeros((len(cy), 8))
    tcp[:, 1], tcp[:, 2] = cy, 0.15
    tcp[1:, 5] = np.diff(cy) / 0.02
    return caps.astype(np.float32), tcp.astype(np.float32)


def play_estimates(ob, caps, tcp, key=jax.random.PRNGKey(0)):
    """``Observer.estimate`` after every interval -> (pos [S - 1, n, D], vel [S - 1, n, D])."""
    @jax.jit
    def run(key, caps, tcp):
        def body(st, x):
            st = ob.interval(st, *x)
            e = ob.estimate(st, x[1])
            return st, (e.pos, e.vel)

        return jax.lax.scan(body, ob.init(key, caps[0], tcp[0]),
                            (caps[1:], tcp[1:], jnp.arange(caps.shape[0] - 1)))[1]

    return tuple(np.asarray(x) for x in run(key, jnp.asarray(caps), jnp.asarray(tcp)))


def errors(ob, caps, tcp, skip=25, seeds=4):
    """Mean node error [m] and RMS velocity error / RMS node speed after ``skip`` samples,
    over ``seeds`` camera streams."""
    idx = REP.node_indices()
    true = caps[:, idx] - tcp[:, None, :2]
    tv = np.diff(true, axis=0) / 0.02
    e, ev = [], []
    for k in range(seeds):
        pos, vel = play_estimates(ob, caps, tcp, jax.random.PRNGKey(k))
        e.append(np.linalg.norm(pos - true[1:], axis=-1)[skip:])
        ev.append((vel - tv)[skip:])
    speed = np.sqrt((tv[skip:] ** 2).sum(-1).mean())
    return float(np.mean(e)), float(np.sqrt((np.stack(ev) ** 2).sum(-1).mean()) / speed)


def test_kalman_beats_alpha_beta_on_a_dragged_cable_with_known_truth():
    """The TCP swings +-5 cm at 1 Hz (up to 0.31 m/s), the default camera (2 mm, 40 fps,
    one frame of latency): the Kalman estimate's mean node error is within 0.85 x the
    marker noise and half the alpha-beta filter's, its velocity error within 15 % of the
    RMS node speed and half the alpha-beta's (measured, 4 camera streams: 1.46 vs 5.26 mm,
    10.7 % vs 78 %)."""
    t = 0.02 * np.arange(201)
    caps, tcp = dragged_cable(0.05 * np.sin(2 * np.pi * t))
    e_k, v_k = errors(make_observer(KALMAN, SIM, REP, 0.02), caps, tcp)
    e_a, v_a = errors(make_observer(ALPHA_BETA, SIM, REP, 0.02), caps, tcp)
    assert e_k <= 0.85 * KALMAN.noise_std and e_k <= 0.5 * e_a, (e_k, e_a)
    assert v_k <= 0.15 and v_k <= 0.5 * v_a, (v_k, v_a)


def test_kalman_latency_compensation_on_a_constant_velocity_drag():
    """The TCP drags the cable at a constant 0.2 m/s, no noise, two frames of latency:
    the estimate predicted to now with the TCP's motion since the frame is ten times
    closer to the truth than the same filter held at the frame's capture (measured:
    0.26 vs 6.0 mm)."""
    caps, tcp = dragged_cable(0.2 * 0.02 * np.arange(101))
    cfg = dataclasses.replace(KALMAN, noise_std=0.0, latency_frames=2)
    e_now, _ = errors(make_observer(cfg, SIM, REP, 0.02), caps, tcp, seeds=1)
    e_held, _ = errors(make_observer(dataclasses.replace(cfg, kalman_predict=False), SIM, REP,
                                     0.02), caps, tcp, seeds=1)
    assert e_now <= 0.1 * e_held and e_now < 5e-4, (e_now, e_held)


def test_kalman_with_an_exact_camera_recovers_a_bent_cable_at_rest():
    """No noise, latency or motion: the Kalman estimate of a resting bent cable is the
    spline's (the same bound as alpha-beta's) and at rest (zero velocity)."""
    R = 0.15
    _, t_end = arc(SPAN, R)
    rot = -math.atan2(t_end[1], t_end[0])
    Rm = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
    caps = (bent_capsules(R) @ Rm.T).astype(np.float32)
    tcp = np.zeros(8, np.float32)
    tcp[2], tcp[3] = 0.15, rot
    cfg = dataclasses.replace(KALMAN, noise_std=0.0, latency_frames=0)
    pos, vel = play_estimates(make_observer(cfg, SIM, REP, 0.02), np.stack([caps] * 20),
                              np.stack([tcp] * 20))
    err = np.linalg.norm(pos[-1] - (caps[REP.node_indices()] - caps[0]), axis=-1)
    assert err.max() <= math.sqrt(2) * 5 / 384 * H**4 / R**3 + SEG**2 / (8 * R) + 1e-5
    assert np.abs(vel).max() < 1e-4


@pytest.mark.parametrize("D, kind", [(2, "markers"), (2, "markerless"), (3, "markers")])
def test_kalman_observer_under_jit_and_vmap_is_finite_and_shaped(D, kind):
    """A batch of 3 trials with dropouts, noise and latency through init, interval and
    estimate, jitted and vmapped: ModelState of [n, D] per trial, finite."""
    cfg = ObservationConfig(kind=kind, estimator="kalman", dropout=0.3, latency_frames=2)
    ob = make_observer(cfg, SIM, REP, 0.02, D)
    caps, tcp = dragged_cable(0.05 * np.sin(2 * np.pi * 0.02 * np.arange(30)))
    caps = np.pad(caps, ((0, 0), (0, 0), (0, 1)), constant_values=0.15)  # [S, N, 3]
    B = 3
    st = jax.jit(jax.vmap(ob.init))(jax.random.split(jax.random.PRNGKey(1), B),
                                    jnp.asarray(np.stack([caps[0]] * B)),
                                    jnp.asarray(np.stack([tcp[0]] * B)))
    step = jax.jit(jax.vmap(ob.interval, in_axes=(0, 0, 0, None)))
    est = jax.jit(jax.vmap(ob.estimate))
    for j in range(1, 30):
        st = step(st, jnp.asarray(np.stack([caps[j]] * B)), jnp.asarray(np.stack([tcp[j]] * B)), j - 1)
        e = est(st, jnp.asarray(np.stack([tcp[j]] * B)))
        assert e.pos.shape == (B, REP.n_nodes, D) and e.vel.shape == (B, REP.n_nodes, D)
        assert e.tcp.shape == (B, 8)
        assert np.isfinite(np.asarray(e.pos)).all() and np.isfinite(np.asarray(e.vel)).all()
    # the three camera streams differ (each trial its own noise)
    assert not np.allclose(np.asarray(e.pos[0]), np.asarray(e.pos[1]))


def test_tcp_prior_moves_the_gripped_end_rigidly_and_the_clamp_not_at_all():
    """a = b = 1 is the rigid motion with the TCP (a translation and a turn about its
    point), a = b = 0 no motion; between, linear in the gains."""
    m = jnp.asarray([[0.1, 0.02], [0.3, -0.05]], jnp.float32)
    t0 = jnp.asarray([0.0, 0.0, 0.15, 0.0, 0, 0, 0, 0], jnp.float32)
    t1 = jnp.asarray([0.01, -0.02, 0.15, 0.3, 0, 0, 0, 0], jnp.float32)
    one = observe.tcp_prior(m, t0, t1, jnp.ones(2), jnp.ones(2))
    c, s = math.cos(0.3), math.sin(0.3)
    rigid = np.asarray(m) @ np.array([[c, s], [-s, c]]) + [0.01, -0.02]
    np.testing.assert_allclose(np.asarray(m + one), rigid, atol=1e-6)
    np.testing.assert_allclose(np.asarray(observe.tcp_prior(m, t0, t1, jnp.zeros(2),
                                                            jnp.zeros(2))), 0.0)
    half = observe.tcp_prior(m, t0, t1, 0.5 * jnp.ones(2), 0.5 * jnp.ones(2))
    np.testing.assert_allclose(np.asarray(half), 0.5 * np.asarray(one), atol=1e-7)
