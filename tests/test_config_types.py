"""The config dataclasses check their own field types on construction: the Python API
refuses what the command line refuses (a string, bool or complex as a number, a float
as an integer or seed, a seed outside [0, 2^32 - 1]), with a ConfigError naming the key,
and stores what it accepts in the declared type."""
from __future__ import annotations

import dataclasses
import typing

import numpy as np
import pytest

from dlo_jax.config import (ConfigError, ControllerConfig, DatasetConfig, EvalConfig, ModelConfig,
                            SimConfig, TrainConfig)
from dlo_jax.config.data import RandomizeConfig, RepresentationConfig
from dlo_jax.config.evaluation import ObservationConfig
from dlo_jax.config.sim import CableConfig, SolverConfig

CLASSES = [(ControllerConfig, "controller"), (SimConfig, "sim"), (CableConfig, "sim.cable"),
           (SolverConfig, "sim.solver"), (DatasetConfig, "dataset"),
           (RepresentationConfig, "dataset.representation"),
           (RandomizeConfig, "dataset.randomize"), (ModelConfig, "model"),
           (TrainConfig, "train"), (EvalConfig, "eval"),
           (ObservationConfig, "eval.observation")]

# wrong values by declared type: each must be refused whatever the field means
BAD = {float: ["1.0", True, 1j, None], int: [1.5, True, "3", None], bool: [1, "yes", None],
       str: [3, None, b"x"], "numbers": ["0.1", [0.1, "a"], 5, [True]],
       "ints": [[1.5], "1", [True]], "names": ["radius", [1]]}


def _kind(t):
    if typing.get_origin(t) is tuple:
        return {str: "names", int: "ints"}.get(typing.get_args(t)[0], "numbers")
    return t


def _cases():
    for cls, prefix in CLASSES:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            for v in BAD.get(_kind(hints[f.name]), []):
                yield pytest.param(cls, f.name, v, f"{prefix}.{f.name}",
                                   id=f"{prefix}.{f.name}={v!r}")


CASES = list(_cases())


def test_the_cases_cover_every_typed_field():
    # hundreds of bad inputs, none silently skipped: every field of a checked type has some
    n = sum(1 for cls, _ in CLASSES for f in dataclasses.fields(cls)
            if _kind(typing.get_type_hints(cls)[f.name]) in BAD)
    assert n >= 150 and len(CASES) >= 3 * n


@pytest.mark.parametrize("cls, name, value, key", CASES)
def test_a_wrong_type_is_refused_naming_the_key(cls, name, value, key):
    with pytest.raises(ConfigError) as e:
        cls(**{name: value})
    assert str(e.value).startswith(f"{key}=") and "\n" not in str(e.value)


@pytest.mark.parametrize("cls, prefix", CLASSES)
def test_the_defaults_construct_and_keep_their_types(cls, prefix):
    cfg = cls()
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        v, t = getattr(cfg, f.name), hints[f.name]
        if t in (float, int, bool, str):
            assert type(v) is t, f"{prefix}.{f.name}"
        elif typing.get_origin(t) is tuple:
            assert isinstance(v, tuple), f"{prefix}.{f.name}"


def test_accepted_values_are_stored_in_the_declared_type():
    c = ControllerConfig(dt=1, noise_std=[0.5, 0.5, 0, 3], hold_ramps=[np.int64(2), 5],
                         seed=np.int32(7), nominal_sample=np.bool_(True))
    assert type(c.dt) is float and c.noise_std == (0.5, 0.5, 0.0, 3.0)
    assert c.hold_ramps == (2, 5) and type(c.hold_ramps[0]) is int
    assert type(c.seed) is int and c.seed == 7 and c.nominal_sample is True
    # frozen and hashable as before: a list given is a tuple kept
    assert hash(c) == hash(dataclasses.replace(c))
    assert ModelConfig(condition=["radius"]).condition == ("radius",)


@pytest.mark.parametrize("cls, key", [(ControllerConfig, "controller.seed"),
                                      (DatasetConfig, "dataset.seed"),
                                      (TrainConfig, "train.seed"),
                                      (EvalConfig, "eval.goal_seed"),
                                      (ObservationConfig, "eval.observation.seed")])
@pytest.mark.parametrize("seed", [-1, 2**32, 2**64])
def test_a_seed_outside_32_bits_is_refused(cls, key, seed):
    name = key.rsplit(".", 1)[1]
    with pytest.raises(ConfigError, match=rf"^{key}={seed}: a seed must be"):
        cls(**{name: seed})
    assert getattr(cls(**{name: 2**32 - 1}), name) == 2**32 - 1
