"""The regulation terms of the cable MPPI (``controller=hold``), on the rigid toy plant:
the hold mode's hysteresis, the noise annealing, the settled-shape look-ahead and the
terminal velocity cost against hand-computed costs, and several updates per step."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import ConfigError, ControllerConfig
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.model.dynamics import ModelState
from dlo_jax.sim import tracking
from tests.toys import DT, REL, N, cfg, obs0, rigid_step


def _at(offset):
    """The toy's observation with every node ``offset`` [m] in x off the target REL + 0."""
    o = obs0()
    return ModelState(REL + jnp.asarray([offset, 0.0]), o.vel, o.tcp)


def test_hold_mode_latches_at_hold_enter_and_releases_only_past_hold_exit():
    c = cfg(hold_enter=0.01, hold_exit=0.03, hold_noise_scale=0.2)
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15))
    st = mp.init(jax.random.PRNGKey(0))
    target = REL + jnp.asarray([0.0, 0.0]) + obs0().tcp[None, :2]
    seen = []
    # errors 5 cm (free), 0.8 cm (latches), 2 cm (between: stays latched), 4 cm (releases),
    # 2 cm (between, now free: stays free)
    for e in (0.05, 0.008, 0.02, 0.04, 0.02):
        _, st, info = mp.command(st, _at(e), target)
        seen.append((bool(info["latched"]), float(info["noise_scale"])))
    assert seen == [(False, 1.0), (True, pytest.approx(0.2)), (True, pytest.approx(0.2)),
                    (False, 1.0), (False, 1.0)]


def test_annealed_noise_scales_with_the_observed_error_between_its_floor_and_one():
    c = cfg(noise_anneal_err=0.1, noise_min_scale=0.05)
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15))
    st = mp.init(jax.random.PRNGKey(0))
    target = REL + obs0().tcp[None, :2]
    for e, want in ((0.5, 1.0), (0.05, 0.5), (0.002, 0.05)):
        _, _, info = mp.command(st, _at(e), target)
        assert float(info["noise_scale"]) == pytest.approx(want, rel=1e-5)
    # the scale multiplies sigma: with uniform weights (a huge temperature) and no clipping
    # the update is the mean perturbation, so it shrinks by exactly the scale
    u0 = jnp.asarray([0.15, 0.0, 0.15, 0.0])
    moves = []
    for kw in ({}, {"noise_anneal_err": 0.1, "noise_min_scale": 0.05}):
        m = make_mppi(cfg(temperature=1e6, noise_std=(0.01, 0.01, 0.0, 0.0), **kw), rigid_step, {},
                      Scene(N, DT, 0.15))
        s0 = m.init(jax.random.PRNGKey(3), u0)
        u, _, _ = m.command(s0, _at(0.002), target)  # anneal: scale 0.05
        moves.append(np.asarray(u - u0))
    np.testing.assert_allclose(moves[1], 0.05 * moves[0], rtol=1e-3, atol=1e-8)
    assert np.abs(moves[0]).max() > 1e-4


def test_settle_cost_adds_the_shape_cost_of_the_last_state_rolled_on_with_its_action():
    """Hand-computed: the toy's nodes ride with the TCP, so the settled state is the TCP
    moved on by the tracking law for settle_steps model steps towards the last action."""
    c = cfg(settle_steps=7, settle_weight=2.5)
    mp, mp0 = (make_mppi(x, rigid_step, {}, Scene(N, DT, 0.15)) for x in (c, cfg()))
    V = jnp.asarray(np.random.default_rng(0).uniform(0.0, 0.2, (5, c.horizon, 4)), jnp.float32)
    V = mp.clip(V)
    target = REL + jnp.asarray([0.15, 0.05])
    track = tracking.law(c, DT, np)
    want = []
    for v in np.asarray(V, np.float64):
        tcp = np.asarray(obs0().tcp, np.float64)
        for u in v:  # the horizon: dt / DT model steps per control step
            for _ in range(round(c.dt / DT)):
                tcp = track(tcp, u)
        for _ in range(c.settle_steps):
            tcp = track(tcp, v[-1])
        e = np.asarray(REL) + tcp[:2] - np.asarray(target)
        want.append(2.5 * 0.5 * 100.0 * np.sum(e * e))
    got = np.asarray(mp.costs(obs0(), target, V)) - np.asarray(mp0.costs(obs0(), target, V))
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-6)


def test_terminal_velocity_cost_is_the_shape_error_the_last_velocities_make_in_its_time():
    c = cfg(terminal_velocity_time=0.5)
    mp, mp0 = (make_mppi(x, rigid_step, {}, Scene(N, DT, 0.15)) for x in (c, cfg()))
    V = mp.clip(jnp.asarray(np.random.default_rng(1).uniform(0.0, 0.2, (5, c.horizon, 4)),
                            jnp.float32))
    target = REL + 0.1
    track = tracking.law(c, DT, np)
    want = []
    for v in np.asarray(V, np.float64):
        tcp = np.asarray(obs0().tcp, np.float64)
        for u in v:
            for _ in range(round(c.dt / DT)):
                tcp = track(tcp, u)
        # nodes ride with the TCP: each of the N nodes moves at the TCP's xy velocity
        w2 = np.sum(tcp[4:6] ** 2)
        want.append(0.5 * 0.25 * (N * 100.0 * w2 + N * 100.0 * w2))
    got = np.asarray(mp.costs(obs0(), target, V)) - np.asarray(mp0.costs(obs0(), target, V))
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-7)


def test_more_iterations_never_leave_a_worse_plan_with_the_nominal_sample():
    """With the plan among the samples and a near-zero temperature each update keeps the
    best of plan and samples, so three updates end at a cost <= one update's."""
    target = REL + jnp.asarray([0.2, 0.1])
    costs = {}
    for n in (1, 3):
        mp = make_mppi(cfg(n_iterations=n, nominal_sample=True, temperature=1e-6,
                           n_samples=8), rigid_step, {}, Scene(N, DT, 0.15))
        st = mp.init(jax.random.PRNGKey(5))
        u, st1, _ = mp.command(st, obs0(), target)
        U = jnp.concatenate([u[None], st1.U[:-1]])  # undo the shift: the updated plan
        costs[n] = float(mp.costs(obs0(), target, U[None])[0])
    assert costs[3] <= costs[1] + 1e-6, costs


def _hold_at(offset, **kw):
    """The toy in hold mode 1 cm in x off the pose whose shape is the target (the
    equilibrium pose set by hand: the rigid toy's every pose is one)."""
    c = cfg(hold_enter=0.02, hold_exit=0.03, hold_noise_scale=1e-3, temperature=1e-6,
            pose_prior_weight=1e-3, **kw)
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15, grip_arc=0.05))
    ref = jnp.asarray([0.1, 0.05, 0.15, 0.0])
    target = REL + ref[None, :2]
    o = obs0()
    here = o.tcp.at[:2].set(ref[:2] + jnp.asarray([offset, 0.0]))
    st = mp.init(jax.random.PRNGKey(0), here[:4], target).replace(ref=ref)
    return mp, st, ModelState(o.pos, o.vel, here), target, ref


def test_hold_ramps_let_the_hold_step_to_the_equilibrium_pose_when_the_model_says_so():
    """Entering hold mode the plan is reset to the TCP's pose and the noise is tiny: alone,
    the command stays there; with a one-step ramp among the samples (the toy's shape is
    the target exactly at the equilibrium pose) the command is that pose."""
    for ramps, want in (((), "here"), ((1,), "ref"), ((4, 1), "ref")):
        mp, st, obs, target, ref = _hold_at(0.01, hold_ramps=ramps)
        u, st1, info = mp.command(st, obs, target)
        assert bool(info["latched"])
        goal = obs.tcp[:4] if want == "here" else ref
        np.testing.assert_allclose(u, goal, atol=2e-4, err_msg=str(ramps))
    # outside hold mode (10 cm off) the ramps are not samples: the command is the one
    # without them, bit for bit
    got = []
    for ramps in ((1,), ()):
        mp, st, obs, target, ref = _hold_at(0.10, hold_ramps=ramps)
        u, _, info = mp.command(st, obs, target)
        assert not bool(info["latched"])
        got.append(np.asarray(u))
    np.testing.assert_array_equal(got[0], got[1])
    # ... unless hold_ramps_within offers them to the approach within that error: the
    # one-step ramp (straight to the pose whose shape is the target) beats the noise there
    for within, offered in ((0.11, True), (0.09, False)):
        mp, st, obs, target, ref = _hold_at(0.10, hold_ramps=(1,), hold_ramps_within=within)
        u, _, info = mp.command(st, obs, target)
        assert not bool(info["latched"])
        if offered:
            np.testing.assert_allclose(u, ref, atol=1e-6)
        else:
            np.testing.assert_array_equal(u, got[1])
    assert float(jnp.abs(got[1] - ref).max()) > 1e-3


def test_hold_tolerance_cost_is_the_worst_nodes_error_past_hold_tol_in_hold_mode_only():
    """Hand-computed on the toy: every node is off by the TCP's offset, so the worst node's
    error is |tcp xy - ref xy| after each control step of the tracking law."""
    mp, st, obs, target, ref = _hold_at(0.01, hold_tol_weight=300.0, hold_tol=0.004)
    mp0, *_ = _hold_at(0.01)
    c = cfg(hold_enter=0.02, hold_exit=0.03)
    V = mp.clip(jnp.asarray(np.random.default_rng(1).uniform(0.05, 0.15, (6, c.horizon, 4)),
                            jnp.float32))
    track = tracking.law(c, DT, np)
    want = []
    for v in np.asarray(V, np.float64):
        tcp, w = np.asarray(obs.tcp, np.float64), 0.0
        for u in v:
            for _ in range(round(c.dt / DT)):
                tcp = track(tcp, u)
            over = max(np.linalg.norm(tcp[:2] - np.asarray(ref[:2])) - 0.004, 0.0)
            w += 0.5 * 300.0 * over * over
        want.append(w)
    latched = st.replace(latched=jnp.asarray(True))
    got = np.asarray(mp.costs(obs, target, V, state=latched)) - np.asarray(
        mp0.costs(obs, target, V, state=latched))
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-7)
    assert max(want) > 1e-3  # the samples do pass the tolerance
    free = np.asarray(mp.costs(obs, target, V, state=st)) - np.asarray(
        mp0.costs(obs, target, V, state=st))
    np.testing.assert_allclose(free, 0.0, atol=1e-7)


@pytest.mark.parametrize("kw, key", [
    ({"hold_ramps": [3]}, "controller.hold_ramps"),  # no hold mode, no equilibrium pose
    ({"hold_enter": 0.02, "hold_exit": 0.03, "pose_prior_weight": 1.0, "hold_ramps": [0]},
     "controller.hold_ramps"),
    ({"hold_enter": 0.02, "hold_exit": 0.03, "pose_prior_weight": 1.0, "hold_ramps": [2.5]},
     "controller.hold_ramps"),
    ({"hold_enter": 0.02, "hold_exit": 0.03, "pose_prior_weight": 1.0, "n_samples": 3,
      "hold_ramps": [1, 2, 3]}, "controller.hold_ramps"),
    ({"hold_tol_weight": 10.0}, "controller.hold_tol_weight"),
    ({"hold_ramps_within": -0.1}, "controller.hold_ramps_within"),
    ({"hold_ramps_within": 0.05}, "controller.hold_ramps_within"),  # without hold_ramps
    ({"hold_enter": 0.02, "hold_exit": 0.03, "hold_tol_weight": 1.0, "hold_tol": -0.01},
     "controller.hold_tol"),
])
def test_bad_hold_library_values_name_the_key(kw, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        ControllerConfig.from_dict(kw)


@pytest.mark.parametrize("kw, key", [
    ({"n_iterations": 0}, "controller.n_iterations"),
    ({"noise_anneal_err": -0.1}, "controller.noise_anneal_err"),
    ({"noise_min_scale": 0.0}, "controller.noise_min_scale"),
    ({"hold_noise_scale": 1.5}, "controller.hold_noise_scale"),
    ({"hold_enter": 0.02, "hold_exit": 0.01}, "controller.hold_exit"),
    ({"settle_steps": -1}, "controller.settle_steps"),
    ({"settle_weight": float("nan")}, "controller.settle_weight"),
    ({"terminal_velocity_time": float("inf")}, "controller.terminal_velocity_time"),
])
def test_bad_regulation_values_name_the_key(kw, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        ControllerConfig.from_dict(kw)
