"""The Gymnasium adapter: Gymnasium's own checker, the plant it steps, the vector env."""
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from dlo_jax.config import ConfigError, ControllerConfig, EvalConfig, SimConfig
from dlo_jax.env.gym import DLOEnv, DLOVectorEnv
from dlo_jax.sim import tracking
from tests.conftest import tiny_ds, tiny_sim

# the tiny cable (the adapter's own behaviour, not the paper cable's); 1 s trials
SIM, DS = tiny_sim(), tiny_ds("unused")
EV = EvalConfig(max_time=1.0, u_shape_pose=(0.02, 0.005, 0.3))
KW = dict(sim=SIM, dataset=DS, eval=EV)


@pytest.fixture(scope="module")
def env():
    return DLOEnv("random_goals", 4, **KW)


def test_gymnasiums_checker_passes(env):
    check_env(env, skip_render_check=True)


def test_a_step_is_one_control_interval_of_the_plant(env):
    """The observation after a step equals the plant advanced by hand through the
    tracking law; the reward is minus the largest node error."""
    obs, info = env.reset(seed=3)
    b = env.unwrapped._b
    target = b.targets[info["target_index"]]
    n = target.shape[0]
    assert obs.shape == (6 * n + 8,) and np.allclose(obs[-2 * n:], target.ravel())
    a = np.float32([0.05, 0.02, 0.3])
    obs1, r, term, trunc, info1 = env.step(a)
    plant, ctrl = b.env.plant, ControllerConfig()
    ps = plant.init()
    law = tracking.law(ctrl, plant.sample_dt, np)
    u = np.array([0.05, 0.02, SIM.tcp_height, 0.3])
    for _ in range(round(ctrl.dt / plant.sample_dt)):
        ps = plant.advance(ps, np.asarray(law(np.asarray(ps.tcp, np.float64), u), np.float32))
    np.testing.assert_allclose(obs1[:2 * n], np.asarray(ps.rel).ravel(), atol=1e-6)
    err = np.linalg.norm(np.asarray(plant.absolute_nodes(ps)) - target, axis=-1).max()
    assert r == pytest.approx(-err, abs=1e-6) and info1["max_err"] == pytest.approx(err, abs=1e-6)
    assert not term and not trunc and info1["success"] == (err <= EV.success_tol)


def test_truncation_at_max_time_and_actions_held_in_the_box(env):
    env.reset(seed=0)
    steps = env.unwrapped._b.max_steps
    assert steps == round(EV.max_time / ControllerConfig().dt)
    for k in range(steps):
        obs, r, term, trunc, info = env.step(np.float32([0.02, 0.0, 0.3]))
        assert np.isfinite(obs).all() and not term
        assert trunc == (k == steps - 1)
    # far outside the box: the command is clipped to the box and pulled onto the reach disk
    obs, _ = env.reset(seed=0)
    scene, n = env.unwrapped._b.env.scene, DS.representation.n_nodes
    for _ in range(steps):
        obs, *_ = env.step(env.action_space.high * 10)
        tcp = obs[4 * n:4 * n + 8]
        assert np.hypot(*(tcp[:2] - scene.clamp_xy)) <= scene.reach + 1e-6
        assert tcp[3] <= env.action_space.high[2] + 1e-6


def test_the_vector_env_steps_trials_as_the_single_env_does():
    v = DLOVectorEnv("random_goals", 3, n_targets=4, **KW)
    obs, info = v.reset(seed=3)
    assert obs.shape == (3,) + v.single_observation_space.shape
    single = DLOEnv("random_goals", 4, **KW)
    o1, _ = single.reset(seed=0)
    single._target = single._target * 0 + v._target[:1]  # the vector env's first target
    a = np.tile(np.float32([0.05, 0.0, 0.2]), (3, 1))
    vo, vr, vt, vtr, vi = v.step(a)
    so, sr, *_ = single.step(a[0])
    np.testing.assert_allclose(vo[0], so, atol=1e-6)
    assert vr.shape == (3,) and vt.dtype == bool and vtr.dtype == bool
    steps = v._b.max_steps
    for _ in range(steps - 1):
        vo, vr, vt, vtr, vi = v.step(a)
    assert vtr.all()  # every trial ends at max_time and starts again, in Gymnasium's layout
    assert vi["_final_obs"].all() and vi["final_obs"][0].shape == obs.shape[1:]
    assert vi["final_info"]["_max_err"].all() and vi["_target_index"].all()
    assert vi["max_err"].shape == (3,) and vi["_max_err"].all()
    n = v._b.targets.shape[1]
    assert np.allclose(vo[:, :2 * n], vo[0, :2 * n])  # all back at the straight start


def test_the_adapter_refuses_what_it_cannot_run():
    with pytest.raises(ConfigError, match="sim.model=spatial"):
        DLOEnv("u_shape", sim=SimConfig(model="spatial", gravity=9.81))
