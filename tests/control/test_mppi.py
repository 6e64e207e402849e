"""The cable MPPI: the cost-weighted update, warm starts, a linear-quadratic optimum, the
action box, non-finite samples, bad settings (toy plants, CPU); for the spatial model
(x, y, z, psi), the z bounds and the reach ball."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import ConfigError, ControllerConfig
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.model.dynamics import ModelState
from dlo_jax.sim import tracking
from tests.toys import DT, REL, N, cfg, nan_step, obs0, rigid_step


def test_update_is_the_cost_weighted_average_of_the_samples():
    c = cfg()
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15))
    st = mp.init(jax.random.PRNGKey(0))
    target = REL + jnp.asarray([0.2, 0.1])
    u0, st1, info = mp.command(st, obs0(), target)
    # by hand: the first H noise steps, clipped, weighted by exp(-(s - min s) / lambda)
    eps = st.noise[:, :c.horizon] * jnp.asarray(c.noise_std)
    V = mp.clip(st.U[None] + eps)
    s = np.asarray(mp.costs(obs0(), target, V), np.float64)
    w = np.exp(-(s - s.min()) / c.temperature)
    w /= w.sum()
    U_new = mp.clip(st.U + jnp.einsum("k,khd->hd", jnp.asarray(w, jnp.float32), V - st.U[None]))
    np.testing.assert_allclose(u0, U_new[0], atol=1e-6)
    np.testing.assert_allclose(st1.U[:-1], U_new[1:], atol=1e-6)  # warm start: shifted
    np.testing.assert_allclose(st1.U[-1], U_new[-1], atol=1e-6)  # hold
    assert int(st1.t) == c.horizon and float(info["cost_min"]) == pytest.approx(s.min(), rel=1e-5)


def test_zero_warm_start_fills_the_zero_pose():
    mp = make_mppi(cfg(warm_start="zero"), rigid_step, {}, Scene(N, DT, 0.15))
    st = mp.init(jax.random.PRNGKey(1))
    _, st1, _ = mp.command(st, obs0(), REL + 0.1)
    # the zero pose, pulled inside the reach disk (the straight cable is at full reach)
    np.testing.assert_allclose(st1.U[-1], mp.clip(jnp.zeros(4)), atol=1e-7)
    assert float(st1.U[-1][0]) < 0.01 and float(st1.U[-1][2]) == pytest.approx(0.15)


def test_nominal_sample_keeps_a_plan_no_sample_beats():
    """At the optimum (the TCP on the plan, the target where the plan holds the nodes, no
    action cost) every noisy sample costs more than the plan: with the plan among the
    samples the command is the plan itself; without it the update moves off it."""
    moved = {}
    for nominal in (True, False):
        mp = make_mppi(cfg(nominal_sample=nominal, temperature=1e-5), rigid_step, {},
                       Scene(N, DT, 0.15))
        st = mp.init(jax.random.PRNGKey(4))
        hold = st.U[0]
        ob = ModelState(REL, jnp.zeros_like(REL), obs0().tcp.at[:4].set(hold))
        u, st1, info = mp.command(st, ob, REL + hold[:2])
        moved[nominal] = float(jnp.abs(u - hold).max())
        if nominal:
            assert float(info["cost_min"]) == pytest.approx(0.0, abs=1e-9)
            np.testing.assert_allclose(st1.U[:-1], st.U[1:], atol=1e-6)
    assert moved[True] < 1e-6 and moved[False] > 1e-3, moved


def test_closed_loop_reaches_the_known_optimum_of_a_linear_quadratic_problem():
    """Cost = 1/2 q sum |REL + p - target|^2 is minimal at p* = (0.2, 0.1): MPPI finds it."""
    c = cfg(noise_beta=0.0)
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15))
    track = tracking.law(c, DT, jnp)
    target = REL + jnp.asarray([0.2, 0.1])
    st, ob = mp.init(jax.random.PRNGKey(2)), obs0()
    command = jax.jit(mp.command)
    for _ in range(60):
        u, st, _ = command(st, ob, target)
        for _ in range(round(c.dt / DT)):
            ob = ModelState(ob.pos, ob.vel, track(ob.tcp, u))
    np.testing.assert_allclose(ob.tcp[:2], [0.2, 0.1], atol=0.01)


def test_actions_stay_in_the_box_and_within_reach():
    c = cfg(noise_std=(5.0, 5.0, 1.0, 50.0), x_bounds=(0.0, 0.35), y_bounds=(-0.2, 0.2))
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15, clamp_xy=(0.485, 0.0), reach=0.48))
    st = mp.init(jax.random.PRNGKey(3))
    for i in range(5):
        u, st, _ = mp.command(st, obs0(), REL + jnp.asarray([-1.0, 1.0]) * i)
        assert 0.0 <= float(u[0]) <= 0.35 and -0.2 <= float(u[1]) <= 0.2
        assert float(u[2]) == pytest.approx(0.15) and -1.0 <= float(u[3]) <= 1.0
        assert np.hypot(float(u[0]) - 0.485, float(u[1])) <= 0.48 + 1e-6


def test_nonfinite_samples_get_zero_weight_and_all_nonfinite_keeps_the_plan():
    c = cfg(noise_beta=0.0)
    mp = make_mppi(c, nan_step, {"x": jnp.asarray(0.02)}, Scene(N, DT, 0.15))
    st = mp.init(jax.random.PRNGKey(4))
    u, st1, info = mp.command(st, obs0(), REL + 0.1)
    assert 0 < int(info["n_nonfinite"]) < c.n_samples and not bool(info["all_nonfinite"])
    assert np.isfinite(np.asarray(u)).all() and np.isfinite(np.asarray(st1.U)).all()
    mp_all = make_mppi(c, nan_step, {"x": jnp.asarray(-10.0)}, Scene(N, DT, 0.15))
    st = mp_all.init(jax.random.PRNGKey(4))
    u, st1, info = mp_all.command(st, obs0(), REL + 0.1)
    assert bool(info["all_nonfinite"]) and int(info["n_nonfinite"]) == c.n_samples
    np.testing.assert_allclose(u, st.U[0])  # the previous nominal sequence is kept


@pytest.mark.parametrize("kw, key", [
    ({"n_samples": 0}, "controller.n_samples"), ({"horizon": 0}, "controller.horizon"),
    ({"temperature": 0.0}, "controller.temperature"),
    ({"temperature": -1.0}, "controller.temperature"),
    ({"noise_std": (0.1, -0.1, 0.0, 0.0)}, "controller.noise_std"),
    ({"noise_std": (0.1, 0.1)}, "controller.noise_std"),
    ({"noise_beta": -1.0}, "controller.noise_beta"), ({"warm_start": "x"}, "controller.warm_start"),
    ({"nominal_sample": 1}, "controller.nominal_sample"),
    ({"temperature_mode": "hot"}, "controller.temperature_mode"),
    ({"r": (1.0, 2.0)}, "controller.r"), ({"noise_window": 2}, "controller.noise_window"),
    ({"psi_bounds": (-4.0, 1.0)}, "controller.psi_bounds"),
    ({"model_dtype": "float16"}, "controller.model_dtype"),
])
def test_bad_controller_values_name_the_key(kw, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        ControllerConfig.from_dict(kw)


def test_control_dt_must_be_a_multiple_of_the_model_step_and_q_per_node():
    with pytest.raises(ConfigError, match=r"controller\.dt"):
        ControllerConfig(dt=0.03).check_against(0.02, 10)
    with pytest.raises(ConfigError, match=r"controller\.q"):
        ControllerConfig(q=(1.0, 2.0)).check_against(0.02, 10)


H0 = 0.15


CFG = ControllerConfig(n_samples=64, horizon=4, dt=0.04, noise_std=(0.05, 0.05, 0.05, 0.0),
                       noise_window=8, r=(0.0,), q=(150.0,), temperature_mode="adaptive",
                       warm_start="hold", z_bounds=(0.12, 0.19), max_speed=1.0)


def test_clip_holds_z_in_its_bounds_and_the_tcp_in_the_reach_ball():
    m = make_mppi(CFG, rigid_step, {}, Scene(3, 0.02, H0, (0.4, 0.0), 0.3, dim=3, clamp_z=0.2))
    u = np.asarray(m.clip(jnp.asarray([[0.2, 0.0, 0.5, 0.0], [0.2, 0.0, 0.0, 0.0],
                                       [0.0, 0.2, 0.15, 0.0]])))
    np.testing.assert_allclose(u[:2, 2], [0.19, 0.12], atol=1e-7)
    # (0, 0.2, 0.15): sqrt(0.16 + 0.04 + 0.0025) = 0.45 from the clamp (0.4, 0, 0.2), so
    # pulled onto the 0.3 m sphere along that direction
    d = np.array([-0.4, 0.2, -0.05])
    np.testing.assert_allclose(u[2, :3], [0.4, 0.0, 0.2] + 0.3 * d / np.linalg.norm(d), atol=1e-6)
    # planar: z stays at the TCP height whatever z_bounds says (they need sim.model=spatial)
    p = make_mppi(CFG, rigid_step, {}, Scene(3, 0.02, H0, (0.4, 0.0), 0.3))
    assert float(p.clip(jnp.asarray([0.2, 0.0, 0.5, 0.0]))[2]) == pytest.approx(H0)
    with pytest.raises(ValueError, match="clamp_z"):
        make_mppi(CFG, rigid_step, {}, Scene(3, 0.02, H0, dim=3))
