"""The batched spatial ``jax`` plant against the C MuJoCo plant (3D nodes, z moving)."""
import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax.config import CableConfig, RepresentationConfig, SimConfig
from dlo_jax.env.plant import MujocoPlant, SpatialJaxPlant
from dlo_jax.sim import tracking
from dlo_jax.sim.model import capsule_centers, chain

SIM = SimConfig(model="spatial", gravity=9.81, clamp_height=0.01,
                cable=CableConfig(n_capsules=6, length=0.06, damping=0.01))
REP = RepresentationConfig(n_nodes=2, stride=2, offset=1)
DT = 0.02


def _tcp_sequence(n=15):
    """TCP states [n, 8] along the tracking law to a target off the plane, moving z."""
    tcp = np.array([0.0, 0.0, 0.15, 0.0, 0, 0, 0, 0])
    out = []
    for _ in range(n):
        tcp = tracking.tcp_next(tcp, np.array([0.02, 0.008, 0.16, 0.4]), DT, 0.1, 0.4, 1.5,
                                move_z=True)
        out.append(tcp)
    return np.stack(out)


def test_the_spatial_jax_plant_is_the_c_plant_in_3d():
    seq = _tcp_sequence()
    assert np.ptp(seq[:, 2]) > 5e-3  # z moves
    c = MujocoPlant(SIM, REP, DT)
    ps_c = c.advance(c.init(1), seq[None])
    j = SpatialJaxPlant(SIM, REP, DT)

    @jax.jit
    def run(ps, tcps):
        def body(ps, t):
            ps = j.advance(ps, t)
            return ps, j.absolute_nodes(ps)
        return jax.lax.scan(body, ps, tcps)

    ps_j, nodes = run(j.init(), jnp.asarray(seq, jnp.float32))
    assert j.dim == c.dim == 3 and ps_c.rel.shape == (1, 2, 3)
    assert bool(ps_j.ok) and ps_c.ok.all()
    # float32 against C (float64): the 0.2 mm of tests/test_backends.py's 3D paths
    np.testing.assert_allclose(np.asarray(ps_j.rel), ps_c.rel[0], atol=2e-4)
    np.testing.assert_allclose(np.asarray(nodes[-1]), c.absolute_nodes(ps_c)[0], atol=2e-4)
    np.testing.assert_allclose(np.asarray(ps_j.vel), ps_c.vel[0], atol=1e-2)
    np.testing.assert_allclose(np.asarray(ps_j.tcp), seq[-1], atol=1e-6)
    assert np.abs(ps_c.rel[0, :, 2]).max() > 1e-3  # relative in xyz: off the TCP's height


def test_the_spatial_plants_start_at_a_given_rest_state():
    """``start`` (here the qpos after 0.3 s of a 3D TCP move, the TCP back at (0, 0, h, 0))
    is where both start, and their nodes are xyz relative to the TCP's start."""
    seq = _tcp_sequence()
    c = MujocoPlant(SIM, REP, DT)
    moved = c.advance(c.init(1), seq[None]).theta[0, 1:1 + c.nq]
    start = (moved, [0.0, 0.0, SIM.tcp_height, 0.0])
    ps_c = MujocoPlant(SIM, REP, DT, start).init(1)
    ps_j = SpatialJaxPlant(SIM, REP, DT, start).init()
    np.testing.assert_allclose(np.asarray(ps_j.theta), moved, atol=1e-7)
    np.testing.assert_allclose(np.asarray(ps_j.rel), ps_c.rel[0], atol=1e-6)
    assert np.abs(ps_c.rel - c.init(1).rel).max() > 1e-3
    assert c.dim == 3 and ps_c.rel.shape == (1, 2, 3)
    idx = REP.node_indices()
    np.testing.assert_allclose(ps_c.rel[0], capsule_centers(moved, chain(SIM))[idx]
                               - [0.0, 0.0, 0.15], atol=1e-12)
