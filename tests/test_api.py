"""The controller API: the generic MPPI core, the cable instance's golden commands,
presets without Hydra, ShapeController, the 1 kHz interpolator, the README snippet."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests import mppi_golden


@pytest.mark.parametrize("name", sorted(mppi_golden.SCENARIOS))
def test_cable_mppi_gives_the_recorded_commands_bit_for_bit(name):
    """Commands recorded from the code path before the generic core (fixed seeds); on the
    CPU they must come back bit-identical, elsewhere to float32 round-off."""
    want = np.load(mppi_golden.GOLDEN)
    got = mppi_golden.run(name)
    exact = jax.default_backend() == "cpu" and str(want["jax_version"]) == jax.__version__
    for k, v in got.items():
        if exact:
            np.testing.assert_array_equal(v, want[f"{name}/{k}"], err_msg=k)
        else:
            np.testing.assert_allclose(v, want[f"{name}/{k}"], rtol=1e-5, atol=1e-6, err_msg=k)


# -- the generic core on a system that is not a cable ---------------------------------------

DI_DT = 0.1
GOAL = jnp.asarray([1.0, -0.5])


def di_dynamics(x, u, args):
    """2D double integrator, exact zero-order-hold discretisation; state a pytree."""
    return {"p": x["p"] + DI_DT * x["v"] + 0.5 * DI_DT**2 * u, "v": x["v"] + DI_DT * u}


def di_running(x, u, h, goal):
    e = x["p"] - goal
    return jnp.sum(e * e) + 0.1 * jnp.sum(x["v"] ** 2) + 0.01 * jnp.sum(u * u)


def di_terminal(x, goal):
    e = x["p"] - goal
    return 10.0 * (jnp.sum(e * e) + jnp.sum(x["v"] ** 2))


def di_mppi(**kw):
    from dlo_jax.control.generic import MPPIConfig, box, make_generic_mppi

    cfg = MPPIConfig(**({"n_samples": 256, "horizon": 15, "noise_std": (0.6,), "noise_beta": 1.0,
                         "noise_window": 60, "temperature_mode": "adaptive", "warm_start": "hold"} | kw))
    return make_generic_mppi(di_dynamics, di_running, di_terminal, cfg, jnp.zeros(2),
                             clip=box([-1.0, -1.0], [1.0, 1.0]))


def test_generic_costs_are_the_hand_rolled_sum():
    mp = di_mppi()
    x0 = {"p": jnp.asarray([0.2, 0.1]), "v": jnp.asarray([0.0, 0.3])}
    V = jax.random.uniform(jax.random.PRNGKey(0), (3, 15, 2), minval=-1.0, maxval=1.0)
    got = np.asarray(mp.costs(x0, GOAL, V), np.float64)
    g = np.asarray(GOAL, np.float64)
    for k in range(3):
        p, v, s = np.array([0.2, 0.1]), np.array([0.0, 0.3]), 0.0
        for u in np.asarray(V[k], np.float64):
            p, v = p + DI_DT * v + 0.5 * DI_DT**2 * u, v + DI_DT * u
            s += np.sum((p - g) ** 2) + 0.1 * np.sum(v**2) + 0.01 * np.sum(u**2)
        s += 10.0 * (np.sum((p - g) ** 2) + np.sum(v**2))
        assert got[k] == pytest.approx(s, rel=1e-5)


def test_generic_mppi_drives_a_double_integrator_to_its_goal():
    """|u_i| <= 1 from rest: the minimum time to stop at distance d is 2 sqrt(d) (bang-bang:
    2 s for x's 1 m, 1.41 s for y's 0.5 m). MPPI must get there and stay, within 3 x that,
    and never leave the box."""
    mp = di_mppi()

    def loop(key):
        def body(carry, i):
            x, st = carry
            u, st, info = mp.command(st, x, GOAL, i)
            return (di_dynamics(x, u, None), st), (x["p"], u)

        x0 = {"p": jnp.zeros(2), "v": jnp.zeros(2)}
        (x, _), (ps, us) = jax.lax.scan(body, (x0, mp.init(key)), jnp.arange(70))
        return x, ps, us

    x, ps, us = jax.jit(loop)(jax.random.PRNGKey(0))
    ps, us = np.asarray(ps), np.asarray(us)
    t_min = 2 * np.sqrt(np.abs(np.asarray(GOAL)))  # [2.0, 1.41] s
    late = slice(int(round(3 * t_min.max() / DI_DT)), None)  # from 6 s to 7 s
    np.testing.assert_array_less(np.abs(ps[late] - np.asarray(GOAL)).max(0), 0.05)
    np.testing.assert_array_less(np.abs(np.asarray(x["v"])), 0.1)
    assert np.abs(us).max() <= 1.0 + 1e-6
    # no faster than physics allows: after 1 s from rest, |p_i| <= 1/2 a t^2 = 0.5
    assert np.abs(ps[10]).max() <= 0.5 + 1e-6


@pytest.mark.parametrize("kw, key", [({"n_samples": 0}, "mppi.n_samples"),
                                     ({"noise_window": 4}, "mppi.noise_window"),
                                     ({"temperature": 0.0}, "mppi.temperature"),
                                     ({"warm_start": "x"}, "mppi.warm_start"),
                                     ({"noise_std": (0.1, 0.2, 0.3)}, "mppi.noise_std")])
def test_generic_mppi_refuses_bad_settings_naming_the_key(kw, key):
    from dlo_jax.config import ConfigError

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        di_mppi(**kw)


# -- presets without Hydra --------------------------------------------------------------------

def test_presets_read_without_hydra_equal_hydras_composition():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    import dlo_jax
    from dlo_jax.config import CONTROLLER_PRESETS_DIR, ConfigError, ControllerConfig

    names = dlo_jax.controller_presets()
    assert {"paper_sim", "paper_exp", "tuned"} <= set(names)
    with initialize_config_dir(config_dir=str(CONTROLLER_PRESETS_DIR.parent), version_base=None):
        for name in names:
            c = compose("config", overrides=[f"controller={name}"])
            want = ControllerConfig.from_dict(OmegaConf.to_container(c.controller, resolve=True))
            assert dlo_jax.controller_preset(name) == want, name
    assert dlo_jax.controller_preset("paper_exp").n_samples == 200  # the paper's experiment
    assert dlo_jax.controller_preset("tuned").temperature_mode == "adaptive"
    with pytest.raises(ConfigError, match="controller='nope'.*paper_sim"):
        dlo_jax.controller_preset("nope")


# -- ShapeController ---------------------------------------------------------------------------

REL3 = np.asarray([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]])


def drift_step(params, s, tcp_next):
    """Nodes ride with the TCP and drift at their observed velocity (so the estimate of
    the velocity matters to the command)."""
    from dlo_jax.model.dynamics import ModelState

    return ModelState(s.pos + 0.02 * s.vel, s.vel * params["decay"], tcp_next)


def small_cfg(**kw):
    from dlo_jax.config import ControllerConfig

    return ControllerConfig(**({"n_samples": 64, "horizon": 4, "dt": 0.04, "r": (0.0,),
                                "noise_std": (0.05, 0.05, 0.0, 0.0), "q": (100.0,),
                                "temperature": 0.01, "warm_start": "hold",
                                "noise_beta": 0.0} | kw))


@pytest.fixture(scope="module")
def toy():
    import dlo_jax

    return dlo_jax.ShapeController(drift_step, small_cfg(), n_nodes=3, dt=0.02,
                                   params={"decay": jnp.asarray(0.5)})


def test_step_is_mppi_on_the_observation_it_was_given(toy):
    """Two steps against make_mppi called by hand: positions relative to the TCP, velocities
    the difference of the two observations over their time gap, the call index."""
    from dlo_jax.control.mppi import make_mppi
    from dlo_jax.model.dynamics import ModelState

    sim = toy.sim
    target = REL3 + [0.2, 0.1]
    mp = make_mppi(small_cfg(), drift_step, None, 3, 0.02, sim.tcp_height,
                   (sim.clamp_vertex_x, 0.0), 0.99 * sim.reach_xy)
    params = {"decay": jnp.asarray(0.5)}
    tcp1, tcp2 = np.array([0.0, 0.0, 0.15, 0.0]), np.array([0.01, 0.0, 0.15, 0.1])
    nodes1, nodes2 = REL3 + tcp1[:2], REL3 + tcp2[:2] + [[0.0, 0.002]] * 3
    toy.reset(target)
    got = [toy.step(nodes1, tcp1, 10.0), toy.step(nodes2, tcp2, 10.05)]
    st = mp.init(jax.random.PRNGKey(toy.seed))
    f = np.float32
    obs1 = ModelState(jnp.asarray(REL3, f), jnp.zeros((3, 2), f), jnp.asarray(np.r_[tcp1, 0, 0, 0, 0], f))
    rel2 = nodes2 - tcp2[:2]
    obs2 = ModelState(jnp.asarray(rel2, f), jnp.asarray((rel2 - REL3) / 0.05, f),
                      jnp.asarray(np.r_[tcp2, (tcp2 - tcp1) / 0.05], f))
    want = []
    for i, ob in enumerate((obs1, obs2)):
        u, st, _ = jax.jit(mp.command)(st, ob, jnp.asarray(target, f), params, jnp.int32(i))
        want.append(np.asarray(u))
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)
    assert got[0].shape == (4,) and got[0].dtype == np.float64
    np.testing.assert_allclose(toy.plan, np.asarray(st.U), atol=1e-6)


def test_shape_controller_reaches_the_known_optimum_of_a_rigid_toy(toy):
    """Nodes rigid with the TCP (absolute = REL3 + tcp xy): the shape cost is minimal with
    the TCP at (0.2, 0.1); the tracking law moves the TCP between steps."""
    from dlo_jax.sim import tracking

    c, ctrl = small_cfg(), toy  # the nodes never move relative to the TCP: no drift
    track = tracking.law(c, 0.02, np)
    ctrl.reset(REL3 + [0.2, 0.1])
    tcp = np.array([0.0, 0.0, 0.15, 0.0, 0, 0, 0, 0])
    for k in range(60):
        u = ctrl.step(REL3 + tcp[:2], tcp[:4], k * c.dt)
        for _ in range(2):
            tcp = track(tcp, u)
    np.testing.assert_allclose(tcp[:2], [0.2, 0.1], atol=0.01)


def test_bad_inputs_name_the_argument(toy):
    import dlo_jax
    from dlo_jax.config import ConfigError

    ok_nodes, tcp = REL3 + [0.05, 0.0], np.array([0.0, 0.0, 0.15, 0.0])
    for bad, match in ((REL3[:2], r"target_nodes: shape \[2, 2\], expected \[3, 2\]"),
                       (np.where(REL3 > 0.25, np.nan, REL3), "target_nodes: non-finite"),
                       (REL3 - [1.0, 0.0], "target_nodes: a node .* reaches")):
        with pytest.raises(dlo_jax.InputError if "shape" in match or "non-finite" in match
                           else ConfigError, match=match):
            toy.reset(bad)
    toy.reset(ok_nodes)
    cases = [((REL3.T, tcp, 0.0), r"observation: shape \[2, 3\], expected \[3, 2\]"),
             ((np.where(REL3 > 0.25, np.inf, REL3), tcp, 0.0), r"observation: non-finite value at index \[2, 0\]"),
             ((ok_nodes, tcp[:3], 0.0), r"tcp_pose: shape \[3\], expected \[4\] or \[8\]"),
             ((ok_nodes, [0, 0, np.nan, 0], 0.0), "tcp_pose: non-finite"),
             ((ok_nodes, tcp, float("nan")), "t: nan"),
             ((ok_nodes, "x", 0.0), "tcp_pose: not an array of numbers")]
    for args, match in cases:
        with pytest.raises(dlo_jax.InputError, match=match):
            toy.step(*args)
    toy.step(ok_nodes, tcp, 1.0)
    with pytest.raises(dlo_jax.InputError, match="t: 1.0 is not after"):
        toy.step(ok_nodes, tcp, 1.0)
    with pytest.raises(ConfigError, match="model='no_such_model': neither a shipped model"):
        dlo_jax.ShapeController("no_such_model")
    with pytest.raises(ConfigError, match="n_nodes= and dt="):
        dlo_jax.ShapeController(drift_step, small_cfg())
    with pytest.raises(ConfigError, match="controller='fast'"):
        dlo_jax.ShapeController(drift_step, "fast", n_nodes=3, dt=0.02)


def test_shipped_model_controller_commands_what_the_pipeline_would():
    """``ShapeController("mlp_tracking", "paper_exp")`` against the control stage's own
    construction (load_pretrained + controller_step + make_mppi with the sim's geometry)."""
    import dlo_jax
    from dlo_jax.config import DatasetConfig
    from dlo_jax.control.mppi import make_mppi
    from dlo_jax.stages.control import controller_step
    from dlo_jax.model.dynamics import ModelState

    ctrl = dlo_jax.ShapeController("mlp_tracking", "paper_exp")
    m = dlo_jax.load_pretrained("mlp_tracking")
    c, sim = dlo_jax.controller_preset("paper_exp"), ctrl.sim
    mp = make_mppi(c, controller_step(m, c), m.params, m.n_nodes, m.dt, sim.tcp_height,
                   (sim.clamp_vertex_x, 0.0), DatasetConfig().reach_margin * sim.reach_xy)
    assert (ctrl.n_nodes, ctrl.dt, ctrl.model_dt) == (10, 0.02, m.dt)
    target = np.asarray(README_U, np.float32)
    nodes = np.stack([np.linspace(0.02, 0.47, 10), np.zeros(10)], -1)
    tcp = np.array([0.0, 0.0, 0.15, 0.0])
    with pytest.raises(RuntimeError, match="reset"):
        ctrl.step(nodes, tcp, 0.0)
    ctrl.reset(target)
    got = ctrl.step(nodes, tcp, 0.0)
    obs = ModelState(jnp.asarray(nodes, jnp.float32), jnp.zeros((10, 2)), jnp.zeros(8).at[2].set(0.15))
    u, _, _ = jax.jit(mp.command)(mp.init(jax.random.PRNGKey(0)), obs, jnp.asarray(target),
                                  m.params, jnp.int32(0))
    np.testing.assert_allclose(got, np.asarray(u), rtol=0, atol=1e-6)


README_U = [[0.308, 0.018], [0.311, 0.068], [0.305, 0.117], [0.314, 0.166], [0.352, 0.195],
            [0.398, 0.181], [0.421, 0.137], [0.426, 0.087], [0.437, 0.039], [0.471, 0.004]]


# -- the 1 kHz interpolator --------------------------------------------------------------------

def test_linear_segment_hits_the_target_at_constant_velocity():
    from dlo_jax.control.interpolate import interpolate_segment

    p0, p1 = np.array([0.1, -0.05, 0.15, 0.3]), np.array([0.103, -0.049, 0.15, 0.29])
    seg, v = interpolate_segment(p0, np.zeros(4), p1, 0.02, method="linear")
    assert seg.shape == (20, 4)
    np.testing.assert_array_equal(seg[-1], p1)
    vel = np.diff(np.vstack([p0, seg]), axis=0) * 1000.0
    np.testing.assert_allclose(vel, np.broadcast_to((p1 - p0) / 0.02, vel.shape), atol=1e-9)
    np.testing.assert_allclose(v, (p1 - p0) / 0.02)


def test_cubic_is_velocity_continuous_and_peaks_at_four_thirds_of_the_mean():
    """From rest to d with leaving slope d/dt: p(s) = d (2 s^2 - s^3), whose velocity peaks
    at s = 2/3 with 4/3 d/dt (by hand)."""
    from dlo_jax.control.interpolate import interpolate

    d = 0.004
    tg = np.array([[0.0], [d], [2 * d], [2 * d]])
    sp = interpolate(tg, 0.02, start=np.zeros(1))  # [80, 1]
    assert sp.shape == (80, 1)
    np.testing.assert_array_equal(sp[[19, 39, 59, 79], 0], tg[:, 0])  # exact at every end
    vel = np.diff(np.vstack([[0.0], sp]), axis=0)[:, 0] * 1000.0
    # the first segment starts from the first target (0): at rest throughout
    np.testing.assert_allclose(sp[:20], 0.0)
    peak = vel[20:40].max()
    assert 4 / 3 * d / 0.02 * 0.97 <= peak <= 4 / 3 * d / 0.02 + 1e-9
    assert abs(vel[40] - vel[39]) < 0.05 * d / 0.02  # no velocity jump at a segment end
    np.testing.assert_array_equal(sp[60:, 0], 2 * d)  # a held target: held, no overshoot
    # a reversal: no segment leaves the range between its start and its target
    sp = interpolate(np.array([[0.0], [d], [2 * d], [0.0]]), 0.02)
    assert sp.max() <= 2 * d and sp[60:].min() >= 0.0


def test_velocity_limit_is_never_exceeded_and_the_target_is_reached_later():
    from dlo_jax import TargetInterpolator

    vmax = np.array([0.4, 0.4, 0.4, 1.5])
    it = TargetInterpolator(0.02, 1000.0, "cubic", max_velocity=vmax)
    it.reset([0.0, 0.0, 0.15, 0.0])
    target = np.array([0.05, -0.02, 0.15, 0.2])  # 0.05 m: 125 ms at 0.4 m/s, not 20
    sp = np.vstack([it.push(target) for _ in range(15)])  # 300 ms
    vel = np.diff(np.vstack([[0.0, 0.0, 0.15, 0.0], sp]), axis=0) * 1000.0
    assert (np.abs(vel) <= vmax + 1e-9).all()
    first = np.argmax((sp == target).all(1))
    assert (sp[first:] == target).all() and first + 1 >= 0.05 / 0.4 * 1000  # not before 125 ms
    with pytest.raises(ValueError, match="whole number"):
        TargetInterpolator(0.0205)
    with pytest.raises(RuntimeError, match="reset"):
        TargetInterpolator(0.02).push(target)


def test_readme_snippet_runs():
    """The README's "Using the controller from your own loop" example, as written there."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    sec = text[text.index("### Using the controller from your own loop"):]
    code = re.search(r"```python\n(.*?)```", sec, re.S).group(1)
    ns: dict = {}
    exec(compile(code, "README.md", "exec"), ns)
    assert ns["setpoints"].shape == (20, 4)
    np.testing.assert_allclose(ns["setpoints"][:, 2], 0.15, atol=1e-6)  # z: the TCP height
