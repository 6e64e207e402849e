"""``Dataset.cable_values``: each trajectory's cable parameters for a conditioned model, from
its stored draws and the dataset's sim (manifests built by hand: no simulation)."""
import math

import numpy as np
import pytest

from dlo_jax.config import CableConfig, DatasetConfig, SimConfig, to_dict
from dlo_jax.data.generate import content_configs
from dlo_jax.data.store import Dataset


def _ds(sim, names=(), params=None, n=3):
    man = {"config": content_configs(sim, DatasetConfig())}
    if names:
        man["param_names"] = list(names)
    z = np.zeros((n, 1))
    return Dataset(None, man, np.arange(n), z, z, z, z, params)


def test_cable_values_are_the_draws_else_the_cable_simulated():
    sim = SimConfig(backend="mujoco", cable=CableConfig(radius=0.003, youngs_modulus=2.0e7,
                                                        damping=6.4e-3))
    # radius and damping drawn, E kept: EI follows each trajectory's radius
    draws = np.array([[0.001, 0.1], [0.002, 0.2], [0.004, 0.3]])
    ds = _ds(sim, ("radius", "damping"), draws)
    v = ds.cable_values(["damping", "bending_stiffness", "density", "radius"])
    np.testing.assert_array_equal(v[:, 0], draws[:, 1])
    np.testing.assert_array_equal(v[:, 3], draws[:, 0])
    np.testing.assert_allclose(v[:, 1], 2.0e7 * math.pi * draws[:, 0] ** 4 / 4, rtol=1e-12)
    np.testing.assert_array_equal(v[:, 2], 1000.0)  # not drawn: the sim's
    assert ds.sim.cable.radius == 0.003
    # an unrandomized dataset: constant columns, the sim's values
    plain = _ds(sim).cable_values(["radius", "bending_stiffness"])
    np.testing.assert_allclose(plain, [[0.003, 2.0e7 * math.pi * 0.003**4 / 4]] * 3, rtol=1e-12)
    assert to_dict(ds.sim.cable) == to_dict(sim.cable)
    with pytest.raises(ValueError, match="unknown keys"):
        ds.cable_values(["stiffness"])
