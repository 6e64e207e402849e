"""The generic MPPI core: the cable instance's recorded commands bit for bit, user costs and
dynamics over pytrees, a double integrator driven to its goal, bad settings."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.control import mppi_golden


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
                                     ({"nominal_sample": "yes"}, "mppi.nominal_sample"),
                                     ({"noise_std": (0.1, 0.2, 0.3)}, "mppi.noise_std")])
def test_generic_mppi_refuses_bad_settings_naming_the_key(kw, key):
    from dlo_jax.config import ConfigError

    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        di_mppi(**kw)


# -- presets without Hydra --------------------------------------------------------------------


def test_candidates_take_the_last_samples_places_only_where_used():
    """A given sequence judged beside the noise: with a near-argmin temperature the update
    returns the best candidate where ``use`` is true, and the noise alone where false."""
    mp = di_mppi(n_samples=16, temperature_mode="fixed", temperature=1e-6, noise_std=(0.05,))
    st = mp.init(jax.random.PRNGKey(0))
    x0 = {"p": jnp.zeros(2), "v": jnp.zeros(2)}
    H = st.U.shape[0]
    # bang-bang towards the goal, at rest at the horizon's end (and its mirror image)
    half = (jnp.arange(H) < H // 2)[:, None]
    good = jnp.where(half, 1.0, -1.0) * jnp.asarray([1.0, -0.5])
    Vc = jnp.stack([-good, good])
    c_good, c_bad = (float(c) for c in mp.costs(x0, GOAL, Vc[::-1]))
    u_on, _, info = mp.command(st, x0, GOAL, 0, None, None, (Vc, jnp.asarray(True)))
    u_off, _, _ = mp.command(st, x0, GOAL, 0, None, None, (Vc, jnp.asarray(False)))
    u_none, _, info_none = mp.command(st, x0, GOAL, 0)
    assert c_good < float(info_none["cost_min"]) < c_bad  # better than any noisy sample
    assert float(info["cost_min"]) == pytest.approx(c_good, rel=1e-6)
    np.testing.assert_allclose(u_on, good[0], atol=1e-6)
    np.testing.assert_array_equal(u_off, u_none)
    with pytest.raises(Exception, match="candidates: 16 sequences"):
        mp.command(st, x0, GOAL, 0, None, None, (jnp.zeros((16, H, 2)), jnp.asarray(True)))
