"""The controller API: the generic MPPI core, the cable instance's golden commands,
presets without Hydra, ShapeController, the 1 kHz interpolator, the README snippet."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests import mppi_golden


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
