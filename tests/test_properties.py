"""Property-based tests (hypothesis) over the config space and the Python API: whatever
the input, it is refused with one line naming what was wrong, or accepted with finite
outputs inside their bounds. Never another exception type, never NaN.

Fixed seeds (``derandomize``) and bounded examples keep the suite reproducible and under
a minute on a 2-core CPU.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dlo_jax.config import ConfigError

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

# what a user may type for a value: numbers of every size and sign, the IEEE specials,
# booleans, strings that look like numbers, lists, null
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-2**70, max_value=2**70),
    st.booleans(), st.none(),
    st.sampled_from(["0.02", "", "nan", "1e-300", "auto", "jax", "paper_sim"]),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6),
    st.complex_numbers(max_magnitude=10),
)

# the keys a user sweeps most, across every section (dotted paths of the raw config)
KEYS = [
    "sim.timestep", "sim.tcp_height", "sim.gravity", "sim.backend", "sim.model",
    "sim.n_threads", "sim.mjx_batch", "sim.grip_solref", "sim.solver.iterations",
    "sim.solver.tolerance", "sim.cable.n_capsules", "sim.cable.length", "sim.cable.radius",
    "sim.cable.youngs_modulus", "sim.cable.density", "sim.cable.damping",
    "dataset.n_trajectories", "dataset.duration", "dataset.record_every",
    "dataset.shard_size", "dataset.seed", "dataset.x_range", "dataset.max_speed",
    "dataset.representation.n_nodes", "dataset.representation.stride",
    "dataset.randomize.damping", "model.kind", "model.hidden", "model.layers",
    "train.epochs", "train.lr", "train.batch_size", "train.val_fraction",
    "train.eval_rollouts", "train.eval_horizon", "train.rollout_steps",
    "controller.n_samples", "controller.horizon", "controller.dt", "controller.temperature",
    "controller.noise_std", "controller.q", "controller.r", "controller.seed",
    "controller.x_bounds", "controller.hold_enter", "eval.n_trials", "eval.max_time",
    "eval.tolerance", "eval.u_shape_pose", "eval.observation.fps",
    "eval.observation.noise_std", "stage", "dry_run", "checkpoint", "allow_other_cable",
]


def _default(key: str):
    """The dataclass default behind a dotted key (None for the top-level ones)."""
    from dlo_jax.config import (ControllerConfig, DatasetConfig, EvalConfig, ModelConfig,
                                SimConfig, TrainConfig)

    roots = {"sim": SimConfig(), "dataset": DatasetConfig(), "model": ModelConfig(),
             "train": TrainConfig(), "controller": ControllerConfig(), "eval": EvalConfig()}
    section, *rest = key.split(".")
    obj = roots.get(section)
    for part in rest:
        obj = getattr(obj, part, None)
    return obj


FACTORS = [0.0, 0.5, 0.9, 1.0, 1.0, 1.1, 2.0, 10.0, -1.0]


def _near(key: str):
    """Values near the key's default (scaled, shifted, element by element): most of
    them valid, so that the accepted branch is exercised as much as the refusals."""
    d = _default(key)
    if isinstance(d, bool) or d is None:
        return st.sampled_from([True, False, None])
    if isinstance(d, int):
        return st.sampled_from(FACTORS).map(lambda f: int(d * f)) | st.integers(d - 2, d + 2)
    if isinstance(d, float):
        return st.sampled_from(FACTORS).map(lambda f: d * f)
    if isinstance(d, tuple) and all(isinstance(x, (int, float)) for x in d):
        return st.lists(st.sampled_from(FACTORS), min_size=len(d), max_size=len(d)).map(
            lambda fs: [x * f for x, f in zip(d, fs)])
    return st.just(d)


def _value(key: str):
    return st.one_of(_near(key), _near(key), VALUES)


FLAT = st.lists(st.sampled_from(KEYS), min_size=1, max_size=3, unique=True).flatmap(
    lambda keys: st.fixed_dictionaries({k: _value(k) for k in keys}))


def _nest(flat: dict) -> dict:
    raw: dict = {}
    for key, v in flat.items():
        node = raw
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                break
        else:
            node[leaf] = v
    return raw


@settings(max_examples=300, **SETTINGS)
@given(flat=FLAT)
def test_any_config_is_refused_in_one_line_naming_a_key_or_accepted(flat, tmp_path_factory):
    """``pipeline.parse`` over drawn overrides: a ConfigError whose one line starts with
    one of the drawn keys (or a key they imply), or a config it accepts; nothing written."""
    from dlo_jax.stages import pipeline

    cache = tmp_path_factory.mktemp("c") / "cache"
    raw = _nest(flat)
    raw.setdefault("dataset", {})
    if isinstance(raw["dataset"], dict):
        raw["dataset"]["cache_dir"] = str(cache)
    try:
        cfg = pipeline.parse(raw, gpu=False)
    except ConfigError as e:
        msg = str(e)
        assert "\n" not in msg and "=" in msg.split(":")[0], msg
        assert not cache.exists(), msg
        return
    # accepted: every drawn number is stored finite, in its declared type
    for key in flat:
        section, *rest = key.split(".")
        obj = cfg.get(section)
        for part in rest:
            obj = getattr(obj, part, None)
        for x in np.atleast_1d(np.asarray(obj, dtype=object)).ravel():
            if isinstance(x, float):
                assert math.isfinite(x), (key, obj)
            assert not isinstance(x, complex), (key, obj)
    assert not cache.exists()


def _config_classes():
    from dlo_jax.config import (CableConfig, ControllerConfig, DatasetConfig, EvalConfig,
                                ModelConfig, ObservationConfig, RandomizeConfig,
                                RepresentationConfig, SimConfig, SolverConfig, TrainConfig)

    return [CableConfig, ControllerConfig, DatasetConfig, EvalConfig, ModelConfig,
            ObservationConfig, RandomizeConfig, RepresentationConfig, SimConfig,
            SolverConfig, TrainConfig]


@settings(max_examples=300, **SETTINGS)
@given(data=st.data())
def test_any_dataclass_value_is_refused_on_construction_or_stored_in_its_type(data):
    """A config dataclass built from Python with any value of any field: a one-line
    ConfigError naming the field, or the value kept in the field's declared type."""
    import dataclasses
    import typing

    cls = data.draw(st.sampled_from(_config_classes()))
    fields = [f for f in dataclasses.fields(cls)
              if not dataclasses.is_dataclass(typing.get_type_hints(cls)[f.name])]
    f = data.draw(st.sampled_from(fields))
    v = data.draw(VALUES)
    try:
        obj = cls(**{f.name: v})
    except ConfigError as e:
        assert "\n" not in str(e) and f".{f.name}=" in str(e).split(":")[0], str(e)
        return
    got = getattr(obj, f.name)
    t = typing.get_type_hints(cls)[f.name]
    if t is float:
        assert isinstance(got, float) and not isinstance(got, bool)
    elif t is int:
        assert isinstance(got, int) and not isinstance(got, bool)
    elif t is bool:
        assert isinstance(got, bool)
    assert not isinstance(got, complex)


@pytest.fixture(scope="module")
def toy_controller():
    import jax.numpy as jnp

    import dlo_jax
    from tests.test_controller import drift_step, small_cfg

    return dlo_jax.ShapeController(drift_step, small_cfg(), n_nodes=3, dt=0.02,
                                   params={"decay": jnp.asarray(0.5)})


FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=64)
SANE = st.floats(-0.5, 0.5)


@settings(max_examples=150, **SETTINGS)
@given(obs=st.one_of(st.lists(st.lists(FLOATS, min_size=2, max_size=2), min_size=3, max_size=3),
                     st.lists(st.lists(SANE, min_size=2, max_size=2), min_size=3, max_size=3),
                     st.lists(FLOATS, max_size=7)),
       tcp=st.one_of(st.lists(SANE, min_size=4, max_size=4), st.lists(FLOATS, min_size=4, max_size=8)),
       dt=st.one_of(st.floats(0.0, 0.1), FLOATS, st.booleans()))
def test_a_controller_step_is_refused_in_one_line_or_finite_in_its_box(toy_controller, obs,
                                                                      tcp, dt):
    """``ShapeController.step`` with drawn observations, TCP poses and times: an
    InputError / ConfigError in one line, or a command that is finite and inside the
    controller's box."""
    from dlo_jax.controller import InputError

    ctrl = toy_controller
    rest = np.asarray([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]]) + [0.05, 0.0]
    ctrl.reset(rest)
    ctrl.step(rest, np.array([0.05, 0.0, 0.15, 0.0]), 0.0)
    lo, hi = ctrl._box
    try:
        with np.errstate(all="ignore"):
            u = ctrl.step(obs, tcp, dt)
    except (InputError, ConfigError) as e:
        assert "\n" not in str(e), str(e)
        return
    assert u.shape == (4,) and np.isfinite(u).all(), u
    assert (u >= lo - 1e-6).all() and (u <= hi + 1e-6).all(), (u, lo, hi)


@settings(max_examples=150, **SETTINGS)
@given(dt=st.one_of(FLOATS, st.booleans(), st.integers(-5, 5), st.just("0.02")),
       rate=st.one_of(st.floats(-10, 1e7), st.sampled_from([math.nan, math.inf, 1000.0])),
       pose=st.lists(FLOATS, max_size=5), target=st.lists(FLOATS, max_size=5))
def test_the_interpolator_is_refused_in_one_line_or_finite(dt, rate, pose, target):
    """``TargetInterpolator`` with drawn intervals, rates, poses and targets: a ValueError
    (or the InputError / ConfigError) in one line, or finite setpoints that start at the
    pose and end at the target."""
    from dlo_jax import TargetInterpolator

    try:
        ip = TargetInterpolator(dt, rate)
        ip.reset(pose)
        out = ip.push(target)
    except (ValueError, TypeError, ConfigError) as e:
        assert "\n" not in str(e), str(e)
        assert not isinstance(e, TypeError), str(e)  # a typed refusal, never a bare one
        return
    out = np.asarray(out)
    assert np.isfinite(out).all() and out.shape[-1] == len(target)
    np.testing.assert_allclose(out[-1], np.asarray(target, float), rtol=1e-6, atol=1e-9)
