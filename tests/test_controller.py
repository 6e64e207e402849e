"""dlo_jax.ShapeController and the presets read without Hydra; the README snippet."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest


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
    from dlo_jax.env.scene import Scene
    from dlo_jax.model.dynamics import ModelState

    sim = toy.sim
    target = REL3 + [0.2, 0.1]
    mp = make_mppi(small_cfg(), drift_step, None,
                   Scene(3, 0.02, sim.tcp_height, (sim.clamp_vertex_x, 0.0), 0.99 * sim.reach_xy))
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


def test_a_step_whose_samples_all_fail_holds_the_last_safe_command():
    """A model that predicts NaN: the robot stays where it is (the measured TCP pose, then
    the last command), with a warning that names the cause, a flag and a counter; never
    NaN and never the plan's rest pose."""
    import dlo_jax
    from dlo_jax.model.dynamics import ModelState

    def nan_step(params, s, tcp_next):
        return ModelState(s.pos * jnp.nan, s.vel, tcp_next)

    ctrl = dlo_jax.ShapeController(nan_step, small_cfg(), n_nodes=3, dt=0.02)
    ctrl.reset(REL3 + [0.05, 0.0])
    tcp = np.array([0.05, 0.01, 0.15, 0.2])
    for k in range(3):
        with pytest.warns(RuntimeWarning, match="every sample's predicted cost was non-finite"):
            u = ctrl.step(REL3 + [0.05, 0.0], tcp, 0.02 * k)
        np.testing.assert_array_equal(u, tcp)  # inside the box: held as measured
        assert bool(ctrl.last_info["all_nonfinite"]) and ctrl.last_info["held_safe"]
    assert ctrl.n_held_safe == 3


def test_a_non_finite_or_out_of_box_command_is_never_sent(toy):
    """The last guard: whatever the compiled step returns, a command that is not finite or
    leaves the box is replaced by the last safe one."""
    ctrl = toy
    ctrl.reset(REL3 + [0.05, 0.0])
    tcp = np.array([0.05, 0.0, 0.15, 0.0])
    good = ctrl.step(REL3 + [0.05, 0.0], tcp, 0.0)
    assert not ctrl.last_info["held_safe"] and np.isfinite(good).all()
    real, n0 = ctrl._command, ctrl.n_held_safe
    lo, hi = ctrl._box
    try:
        for k, bad in enumerate(([np.nan, 0.0, 0.15, 0.0], hi + [1.0, 0.0, 0.0, 0.0])):
            def forged(*a, _bad=np.asarray(bad, np.float32)):
                u, st, info = real(*a)
                return jnp.asarray(_bad), st, info
            ctrl._command = forged
            with pytest.warns(RuntimeWarning, match="not finite or left the controller's box"):
                u = ctrl.step(REL3 + [0.05, 0.0], tcp, 0.02 * (k + 1))
            np.testing.assert_array_equal(u, good)
    finally:
        ctrl._command = real  # the fixture is shared
    assert ctrl.n_held_safe == n0 + 2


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
    from dlo_jax.config import ConfigError, SimConfig

    ok_nodes, tcp = REL3 + [0.05, 0.0], np.array([0.0, 0.0, 0.15, 0.0])
    for bad, match in ((REL3[:2], r"target_nodes: shape \[2, 2\], expected \[3, 2\]"),
                       (np.where(REL3 > 0.25, np.nan, REL3), "target_nodes: non-finite"),
                       (REL3 - [1.0, 0.0], "target_nodes: a node .* reaches")):
        with pytest.raises(dlo_jax.InputError if "shape" in match or "non-finite" in match
                           else ConfigError, match=match):
            toy.reset(bad)
    toy.reset(ok_nodes)
    for kw, match in (({"sim": SimConfig(model="spatial")}, "sim.model='spatial'"),
                      ({"controller": small_cfg(z_bounds=(0.1, 0.2))}, "controller.z_bounds")):
        with pytest.raises(ConfigError, match=match):  # before any compiling
            dlo_jax.ShapeController(drift_step, **({"controller": small_cfg()} | kw),
                                    n_nodes=3, dt=0.02, params={"decay": jnp.asarray(0.5)})
    cases = [((REL3.T, tcp, 0.0), r"observation: shape \[2, 3\], expected \[3, 2\]"),
             ((np.where(REL3 > 0.25, np.inf, REL3), tcp, 0.0), r"observation: non-finite value at index \[2, 0\]"),
             ((ok_nodes, tcp[:3], 0.0), r"tcp_pose: shape \[3\], expected \[4\] or \[8\]"),
             ((ok_nodes, [0, 0, np.nan, 0], 0.0), "tcp_pose: non-finite"),
             ((ok_nodes, tcp, float("nan")), "t: nan"),
             ((ok_nodes, "x", 0.0), "tcp_pose: not an array of numbers"),
             ((ok_nodes + 0j, tcp, 0.0), "observation: complex values"),
             ((ok_nodes, tcp, True), "t: True"),
             # a frame or unit slip (mm for m, another origin), a TCP no arm can move
             ((ok_nodes + [1e6, 0.0], tcp, 0.0), r"observation: node 2 is 1e\+06 m from "
              r"the clamp at \[0.485, 0.0\], beyond 0.75 m"),
             ((ok_nodes, [1e3, 0.0, 0.15, 0.0], 0.0), r"tcp_pose: \(x, y\) is 1e\+03 m"),
             ((ok_nodes, np.r_[tcp, 1e30, 0, 0, 0], 0.0), "tcp_pose: velocity 1e\\+30 m/s")]
    for args, match in cases:
        with pytest.raises(dlo_jax.InputError, match=match):
            toy.step(*args)
    toy.step(ok_nodes, tcp, 1.0)
    with pytest.raises(dlo_jax.InputError, match="t: 1.0 is not after"):
        toy.step(ok_nodes, tcp, 1.0)
    # 0.1 ms after the last one (the toy's model step is 20 ms): refused, not divided by
    with pytest.raises(dlo_jax.InputError, match=r"t: 1.0001 is 0.1 ms after .* under half "
                       r"the model step \(20 ms\)"):
        toy.step(ok_nodes, tcp, 1.0001)
    toy.step(ok_nodes, tcp, 1.01)  # half the model step: accepted
    with pytest.raises(ConfigError, match="model='no_such_model': neither a shipped model"):
        dlo_jax.ShapeController("no_such_model")
    with pytest.raises(ConfigError, match="n_nodes= and dt="):
        dlo_jax.ShapeController(drift_step, small_cfg())
    with pytest.raises(ConfigError, match="controller='fast'"):
        dlo_jax.ShapeController(drift_step, "fast", n_nodes=3, dt=0.02)
    # the API as strict as the CLI: each refused before anything compiles
    nan = float("nan")
    for kw, match in (({"controller": small_cfg(temperature=1e-46)},
                       "controller.temperature=1e-46: .*float32's normal range"),
                      ({"sim": SimConfig(tcp_height=nan)}, "sim.tcp_height"),
                      ({"sim": {"tcp_height": 0.15}}, "sim=.*expected a SimConfig"),
                      ({"seed": 1.7}, "seed=1.7: must be an integer"),
                      ({"seed": True}, "seed=True"),
                      ({"seed": 2**64}, "seed=18446744073709551616"),
                      ({"dt": "0.02"}, "dt='0.02': must be a finite number"),
                      ({"n_nodes": True}, "n_nodes=True")):
        args = {"controller": small_cfg(), "n_nodes": 3, "dt": 0.02} | kw
        with pytest.raises(ConfigError, match=match):
            dlo_jax.ShapeController(drift_step, **args)
    with pytest.raises(ConfigError, match="neither a shipped model"):  # no path out
        dlo_jax.ShapeController("../pretrained/bilstm_paper")


def test_shipped_model_controller_commands_what_the_pipeline_would():
    """``ShapeController("mlp_tracking", "paper_exp")`` against the control stage's own
    construction (load_pretrained + controller_step + make_mppi with the sim's geometry)."""
    import dlo_jax
    from dlo_jax.config import DatasetConfig
    from dlo_jax.control.mppi import make_mppi
    from dlo_jax.env.scene import Scene
    from dlo_jax.model.dynamics import ModelState
    from dlo_jax.stages.control import controller_step

    ctrl = dlo_jax.ShapeController("mlp_tracking", "paper_exp")
    m = dlo_jax.load_pretrained("mlp_tracking")
    c, sim = dlo_jax.controller_preset("paper_exp"), ctrl.sim
    mp = make_mppi(c, controller_step(m, c), m.params,
                   Scene(m.n_nodes, m.dt, sim.tcp_height, (sim.clamp_vertex_x, 0.0),
                         DatasetConfig().reach_margin * sim.reach_xy))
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


@pytest.mark.parametrize("model,psi_tol", [("mlp_tracking_h512", 0.3), ("mlp_tracking", 0.45)])
def test_hold_preset_finds_the_targets_pose_at_reset_and_holds_it_still(model, psi_tol):
    """``ShapeController(model, "hold")``: reset searches the pose whose equilibrium is the
    target (for the README's U, made by the TCP at (0.3, 0, psi 1): within 2 cm and
    ``psi_tol`` of it; the 128-unit MLP's equilibrium condition is flatter in psi: 0.575
    against the 512-unit one's 0.81, RESULTS.md "Session 18"); observed at rest in the
    target with the TCP there, the controller is in hold mode after its first step and then
    commands poses within 1 cm / 0.06 rad of each other (its plan is a sample and hold
    mode's sigma is 0.005 x))."""
    import dlo_jax

    ctrl = dlo_jax.ShapeController(model, "hold")
    target = np.asarray(README_U)
    ctrl.reset(target)
    ref = np.asarray(ctrl._state.ref)
    assert np.hypot(*(ref[:2] - [0.3, 0.0])) < 0.02 and abs(ref[3] - 1.0) < psi_tol, ref
    tcp = np.array([0.3, 0.0, 0.15, 1.0])
    outs = [ctrl.step(target, tcp, 0.1 * k) for k in range(4)]
    assert bool(ctrl.last_info["latched"])
    assert float(ctrl.last_info["noise_scale"]) == pytest.approx(0.005)
    moves = np.abs(np.diff(outs, axis=0))
    assert moves[:, :2].max() < 0.01 and moves[:, 3].max() < 0.06, moves


# -- the 1 kHz interpolator --------------------------------------------------------------------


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


def test_a_conditioned_model_is_told_the_controllers_cable():
    """A model conditioned on the radius gets ``sim``'s (its compiled step would refuse an
    observation without it); a cable outside its training range warns and still runs."""
    import dlo_jax
    from dlo_jax.config import CableConfig, ModelConfig, SimConfig
    from dlo_jax.model.dynamics import LoadedModel, init_params, make_dynamics
    from dlo_jax.model.train import fit_normalizer

    rng = np.random.default_rng(0)
    x = (rng.normal(size=(20, 3, 2)) * 0.01).astype(np.float32)
    names = ("radius",)
    norm = fit_normalizer(x, x, np.zeros((20, 8), np.float32),
                          np.geomspace(0.002, 0.006, 20)[:, None], names)
    cfg = ModelConfig(kind="mlp", hidden=8, layers=1, condition=names)
    velocity, step, rollout = make_dynamics(cfg, 3, 0.02)
    m = LoadedModel(init_params(cfg, 3, norm, jax.random.PRNGKey(0)), cfg, 3, 0.02, step,
                    rollout, velocity, {"source": "tiny conditioned"})
    sim = SimConfig(cable=CableConfig(radius=0.001))
    with pytest.warns(UserWarning, match=r"radius=0\.001 lies outside the training range"):
        ctrl = dlo_jax.ShapeController(m, small_cfg(n_samples=8, horizon=2, noise_window=4),
                                       sim=sim)
    np.testing.assert_allclose(np.asarray(ctrl.cond), [0.001], rtol=1e-6)
    assert len(ctrl.cond_warnings) == 1
    ctrl.reset(REL3 + [0.2, 0.1])
    u = ctrl.step(REL3, np.array([0.0, 0.0, 0.15, 0.0]), 0.0)
    assert u.shape == (4,) and np.isfinite(u).all()
