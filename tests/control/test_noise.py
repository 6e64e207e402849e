"""Colored (pink) noise: its spectrum and the per-window buffer, also under vmap."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.control.noise import colored_noise, spectral_slope
from tests.toys import DT, REL, N, cfg, obs0, rigid_step


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_noise_spectrum_has_the_requested_slope(beta):
    x = colored_noise(jax.random.PRNGKey(5), beta, (128, 512, 2))
    assert float(x.std()) == pytest.approx(1.0, abs=0.05)
    assert spectral_slope(jnp.moveaxis(x, -2, -1)) == pytest.approx(-beta, abs=0.1)


def test_noise_buffer_is_consumed_across_calls_then_redrawn():
    """H-step windows of one long buffer: concatenated they are the buffer (1/f over L)."""
    c = cfg(horizon=4, noise_window=12, n_samples=8)
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15))
    st = mp.init(jax.random.PRNGKey(6))
    buf = st.noise
    for k in range(3):
        assert int(st.t) == 4 * k
        _, st, _ = mp.command(st, obs0(), REL)
        np.testing.assert_array_equal(st.noise, buf)
    _, st, _ = mp.command(st, obs0(), REL)  # exhausted: a fresh buffer
    assert int(st.t) == 4 and not np.allclose(st.noise, buf)


def test_noise_buffer_is_drawn_once_per_window_under_vmap():
    """Vmapped over trials, the call index i keeps the redraw a real cond (drawn only when
    a window is used up); from the batched per-trial counter it is a select that draws on
    every call. The schedule and every result are the same either way."""
    c = cfg(horizon=4, noise_window=12, n_samples=8)
    mp = make_mppi(c, rigid_step, {}, Scene(N, DT, 0.15))
    B = 3
    st = jax.vmap(mp.init)(jax.random.split(jax.random.PRNGKey(6), B))
    obs = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (B,) + x.shape), obs0())
    tgt = jnp.broadcast_to(REL, (B,) + REL.shape)
    by_index = jax.vmap(mp.command, in_axes=(0, 0, 0, None, None))
    by_counter = jax.vmap(mp.command, in_axes=(0, 0, 0, None))

    def conds(fn, *args):
        return str(jax.make_jaxpr(fn)(st, obs, tgt, *args)).count("cond[")

    assert conds(by_index, None, jnp.int32(0)) == 1
    assert conds(by_counter, None) == 0  # the predicate is batched: both branches run
    a, b = st, st
    run_index, run_counter = jax.jit(by_index, static_argnums=3), jax.jit(by_counter,
                                                                          static_argnums=3)
    for i in range(5):  # across a redraw (calls 3 and later use a fresh window)
        ua, a, _ = run_index(a, obs, tgt, None, jnp.int32(i))
        ub, b, _ = run_counter(b, obs, tgt, None)
        np.testing.assert_allclose(ua, ub, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(a.noise, b.noise, rtol=1e-5, atol=1e-6)
        np.testing.assert_array_equal(a.t, b.t)
