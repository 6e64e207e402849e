"""Markers seen in 3D for the spatial model: the estimator's nodes in xyz."""
import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax.config import ObservationConfig
from dlo_jax.eval.observe import make_observer
from dlo_jax.eval.plant import MujocoPlant
from dlo_jax.sim.model import build_model, capsule_centers, chain
from tests.eval.test_plant import DT, REP, SIM, _tcp_sequence

CAM = ObservationConfig(kind="markers", n_markers=3, noise_std=0.0, latency_frames=0)


def _estimate(dim, caps, tcp):
    obs = make_observer(CAM, SIM, REP, DT, dim)
    return obs.estimate(obs.init(jax.random.PRNGKey(0), jnp.asarray(caps), jnp.asarray(tcp)),
                        jnp.asarray(tcp))


def test_3d_markers_give_the_nodes_of_the_inclined_start_exactly():
    """The straight start rising to the raised clamp: a line, which the clamped cubic
    through the markers, with the end tangents of the inclined cable, reproduces."""
    caps = capsule_centers(build_model(SIM).qpos0.copy(), chain(SIM))
    tcp = np.array([0.0, 0.0, SIM.tcp_height, 0.0, 0, 0, 0, 0], np.float32)
    est = _estimate(3, caps, tcp)
    want = caps[REP.node_indices()] - tcp[:3]
    assert est.pos.shape == (2, 3) and abs(want[:, 2]).min() > 1e-3
    np.testing.assert_allclose(np.asarray(est.pos), want, atol=1e-6)


def test_the_xy_of_the_3d_estimate_is_the_planar_estimate():
    """Interpolation along the arc is linear per coordinate, so projecting a 3D estimate
    gives the 2D observer's estimate of the same cable (a 3D shape after a move)."""
    c = MujocoPlant(SIM, REP, DT)
    seq = _tcp_sequence()
    ps = c.advance(c.init(1), seq[None])
    caps = c.capsules(ps)[0]
    e3, e2 = _estimate(3, caps, seq[-1]), _estimate(2, caps, seq[-1])
    np.testing.assert_allclose(np.asarray(e3.pos[:, :2]), np.asarray(e2.pos), atol=1e-6)
    # and close to the true nodes (3 markers on a 5 cm cable: within a millimetre)
    np.testing.assert_allclose(np.asarray(e3.pos), ps.rel[0], atol=1e-3)
