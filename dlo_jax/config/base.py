"""The shared rules of every config: the error type, typed construction from a mapping
(``from_dict``), number and seed checks, and the stable hash of configs."""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import numbers
import typing
from typing import Any, Mapping

import numpy as np




class ConfigError(ValueError):
    """A config value is invalid; the message starts with the offending key."""


def _fail(key: str, value: Any, allowed: str) -> None:
    raise ConfigError(f"{key}={value!r}: {allowed}")


def _from_dict(cls, data: Mapping[str, Any] | None, prefix: str):
    """Builds dataclass ``cls`` from a mapping, recursing into nested dataclasses."""
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        _fail(f"{prefix}.{unknown[0]}", data[unknown[0]], f"unknown key (known: {sorted(names)})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        v, t = data[f.name], hints[f.name]
        key = f"{prefix}.{f.name}"
        if dataclasses.is_dataclass(t):
            if not isinstance(v, Mapping):
                _fail(key, v, f"expected a mapping for {t.__name__}")
            v = _from_dict(t, v, key)
        else:
            v = coerce(t, v, key)
        kwargs[f.name] = v
    return cls(**kwargs)


def coerce(t, v: Any, key: str) -> Any:
    """``v`` as a value of the field type ``t`` (a list becomes a tuple, an int a float
    where a float is due), else a ConfigError naming ``key``: no bool as a number, no
    string or complex as one, no float as an integer."""
    if typing.get_origin(t) is tuple and typing.get_args(t)[0] is str:
        if isinstance(v, (str, bytes, Mapping)) or not hasattr(v, "__iter__"):
            _fail(key, v, "expected a list of names")
        v = list(v)
        bad = [x for x in v if not isinstance(x, str)]
        if bad:
            _fail(key, v, f"expected a list of names ({bad[0]!r} is not one)")
        return tuple(v)
    if typing.get_origin(t) is tuple and typing.get_args(t)[0] is int:
        if isinstance(v, (str, bytes, Mapping)) or not hasattr(v, "__iter__"):
            _fail(key, v, "expected a list of integers")
        v = list(v)
        bad = [x for x in v if isinstance(x, bool) or not isinstance(x, numbers.Integral)]
        if bad:
            _fail(key, v, f"expected a list of integers ({bad[0]!r} is not one)")
        return tuple(int(x) for x in v)
    if typing.get_origin(t) is tuple:
        if isinstance(v, (str, bytes, Mapping)) or not hasattr(v, "__iter__"):
            _fail(key, v, "expected a list")
        v = list(v)
        # every other list key holds numbers: a string item (sim.grip_solref=[a,b]) would
        # otherwise reach the validators' comparisons as a TypeError traceback
        bad = [x for x in v if not is_number(x)]
        if bad:
            _fail(key, v, f"expected a list of numbers ({bad[0]!r} is not one)")
        return tuple(float(x) for x in v)
    if t is float:
        if not is_number(v):
            _fail(key, v, "expected a number (not a string, bool or complex)")
        return float(v)
    if t is int:
        if isinstance(v, bool) or not isinstance(v, numbers.Integral):
            _fail(key, v, "expected an integer (not a float, bool or string)")
        return int(v)
    if t is bool:
        if not isinstance(v, (bool, np.bool_)):
            _fail(key, v, "expected true or false")
        return bool(v)
    if t is str:
        if not isinstance(v, str):
            _fail(key, v, "expected a string")
    return v


def check_types(cfg, prefix: str) -> None:
    """A config dataclass's ``__post_init__``: every field coerced to its declared type
    (``coerce``) and every seed range-checked, so that the Python API is as strict as
    the command line (``ControllerConfig(dt="0.02")`` or ``seed=1.7`` raise here, naming
    the key, instead of a TypeError deep inside a stage)."""
    for name, t, nested, seed in _field_types(type(cfg)):
        v = getattr(cfg, name)
        if type(v) is t and not seed:  # the common case, already of its type
            continue
        key = f"{prefix}.{name}"
        if nested:
            if not isinstance(v, t):
                _fail(key, v, f"expected a {t.__name__}")
            continue
        c = coerce(t, v, key)
        if seed:
            check_seed(key, c)
        if c is not v:
            object.__setattr__(cfg, name, c)


@functools.lru_cache(maxsize=None)
def _field_types(cls) -> tuple:
    """((name, type, nested dataclass?, seed?), ...) of a dataclass, resolved once:
    ``get_type_hints`` costs ~1 ms."""
    hints = typing.get_type_hints(cls)
    return tuple((f.name, hints[f.name], dataclasses.is_dataclass(hints[f.name]),
                  f.name == "seed" or f.name.endswith("_seed"))
                 for f in dataclasses.fields(cls))


def is_number(x: Any) -> bool:
    """A real number (numpy's scalars too), not a bool or a string."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


# the smallest normal float32: XLA:CPU flushes smaller (subnormal) values to 0, so a
# temperature of 1e-46 became a division 0 / 0 and the controller commanded NaN
F32_TINY, F32_MAX = 1.1754944e-38, 3.4028235e38


def _positive(key: str, v: float) -> None:
    if not is_number(v):
        _fail(key, v, "must be a number (not a string, bool or complex)")
    if not (math.isfinite(v) and F32_TINY <= v <= F32_MAX):
        _fail(key, v, f"must be a finite number > 0, within float32's normal range "
              f"[{F32_TINY:.4g}, {F32_MAX:.4g}]")


# seeds feed numpy's SeedSequence (refuses negatives) and jax.random.PRNGKey (keeps the
# low 32 bits of larger ones: two different seeds would give the same draws)
MAX_SEED = 2**32 - 1


def check_seed(key: str, v: int) -> None:
    """An integer seed in [0, MAX_SEED], else a ConfigError naming ``key``."""
    if isinstance(v, bool) or not isinstance(v, numbers.Integral):
        _fail(key, v, "must be an integer seed (not a float, bool or string)")
    if not 0 <= v <= MAX_SEED:
        _fail(key, v, f"a seed must be an integer in [0, {MAX_SEED}] (2^32 - 1)")


def _finite_list(key: str, v: tuple, what: str) -> None:
    if not all(math.isfinite(x) for x in v):
        _fail(key, list(v), f"every item must be finite: {what}")


def _range(key: str, r: tuple, lo: float = -math.inf, hi: float = math.inf) -> None:
    if len(r) != 2 or not all(is_number(x) and math.isfinite(x) for x in r) or r[0] > r[1]:
        _fail(key, list(r), "must be [low, high] with finite low <= high")
    if r[0] < lo or r[1] > hi:
        _fail(key, list(r), f"must lie within [{lo:g}, {hi:g}]")


def to_dict(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def config_hash(*parts) -> str:
    """Short stable hash of configs (dataclasses or plain JSON values)."""
    blob = json.dumps([to_dict(p) if dataclasses.is_dataclass(p) else p for p in parts],
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
