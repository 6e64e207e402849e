"""MPPI over (x, y, z, psi) for the spatial model: z bounds and the reach ball (the
optimum of a rigid toy in 3D, through the loop: tests/eval/test_closed_loop.py)."""
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import ControllerConfig
from dlo_jax.control.mppi import make_mppi
from dlo_jax.model.dynamics import ModelState

H0 = 0.15


def _rigid(params, s, tcp_next):  # nodes rigid with the TCP: absolute = rel + tcp xyz
    return ModelState(s.pos, jnp.zeros_like(s.vel), tcp_next)


CFG = ControllerConfig(n_samples=64, horizon=4, dt=0.04, noise_std=(0.05, 0.05, 0.05, 0.0),
                       noise_window=8, r=(0.0,), q=(150.0,), temperature_mode="adaptive",
                       warm_start="hold", z_bounds=(0.12, 0.19), max_speed=1.0)


def test_clip_holds_z_in_its_bounds_and_the_tcp_in_the_reach_ball():
    m = make_mppi(CFG, _rigid, {}, 3, 0.02, H0, (0.4, 0.0), 0.3, dim=3, clamp_z=0.2)
    u = np.asarray(m.clip(jnp.asarray([[0.2, 0.0, 0.5, 0.0], [0.2, 0.0, 0.0, 0.0],
                                       [0.0, 0.2, 0.15, 0.0]])))
    np.testing.assert_allclose(u[:2, 2], [0.19, 0.12], atol=1e-7)
    # (0, 0.2, 0.15): sqrt(0.16 + 0.04 + 0.0025) = 0.45 from the clamp (0.4, 0, 0.2), so
    # pulled onto the 0.3 m sphere along that direction
    d = np.array([-0.4, 0.2, -0.05])
    np.testing.assert_allclose(u[2, :3], [0.4, 0.0, 0.2] + 0.3 * d / np.linalg.norm(d), atol=1e-6)
    # planar: z stays at the TCP height whatever z_bounds says (they need sim.model=spatial)
    p = make_mppi(CFG, _rigid, {}, 3, 0.02, H0, (0.4, 0.0), 0.3)
    assert float(p.clip(jnp.asarray([0.2, 0.0, 0.5, 0.0]))[2]) == pytest.approx(H0)
    with pytest.raises(ValueError, match="clamp_z"):
        make_mppi(CFG, _rigid, {}, 3, 0.02, H0, dim=3)
