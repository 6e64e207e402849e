"""Models of D = 3 coordinates per node (the spatial representation) beside the planar."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import ModelConfig
from dlo_jax.model.dynamics import ModelState, init_params, make_dynamics
from dlo_jax.model.networks import Normalizer
from dlo_jax.model.pretrained import load_pretrained


def _norm(dim):
    z, o = jnp.zeros(dim), jnp.ones(dim)
    return Normalizer(z, o, z, o, jnp.zeros(8), jnp.ones(8), z, 0.5 * o)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_biLSTM_takes_2d_plus_8_features_and_predicts_d(dim):
    cfg = ModelConfig(hidden=4, layers=1)
    params = jax.eval_shape(lambda k: init_params(cfg, 3, _norm(dim), k), jax.random.PRNGKey(0))
    assert params["net"]["head"]["kernel"].shape == (8, dim)
    assert params["net"]["bilstm0"]["wx"].shape == (2, 2 * dim + 8, 16)


def test_a_3d_model_steps_in_xyz():
    cfg = ModelConfig(kind="mlp", hidden=4, layers=1)
    params = init_params(cfg, 3, _norm(3), jax.random.PRNGKey(0))
    assert params["net"]["head"]["kernel"].shape == (4, 9)
    assert params["net"]["dense0"]["kernel"].shape == (3 * 14, 4)  # 2 D + 8 features per node
    velocity, step, _ = make_dynamics(cfg, 3, 0.02, dim=3)
    rng = np.random.default_rng(0)
    s = ModelState(jnp.asarray(rng.normal(size=(5, 3, 3)), jnp.float32),
                   jnp.asarray(rng.normal(size=(5, 3, 3)), jnp.float32),
                   jnp.asarray(rng.normal(size=(5, 8)), jnp.float32))
    tcp = jnp.asarray(rng.normal(size=(5, 8)), jnp.float32)
    v = velocity(params, s.pos, s.vel, tcp)
    n = step(params, s, tcp)
    assert v.shape == (5, 3, 3)
    np.testing.assert_allclose(n.pos, s.pos + 0.02 * v, rtol=1e-6)  # Euler in xyz
    # the TCP's z is an input: moving it alone changes the prediction
    v2 = velocity(params, s.pos, s.vel, tcp.at[:, 2].add(1.0))
    assert np.abs(np.asarray(v2 - v)).max() > 1e-4


def test_the_shipped_planar_models_stay_2d():
    m = load_pretrained("bilstm_tracking")
    assert m.dim == 2 and m.params["net"]["head"]["kernel"].shape[-1] == 2
