"""The cable's parameters as model inputs (``model.condition``, docs/model.md, "Conditioned
on the cable").

A conditioned model is told, beside the state, the parameters of the cable it predicts:
the ``dataset.randomize`` keys named in ``model.condition`` (raw values, SI units, as
``config.cable_values`` gives them). Its features are the log of the keys drawn
log-uniformly (radius, EI, damping, density: they span orders of magnitude) and the
values of the others, standardised with the training split's per-trajectory mean and std
(``Normalizer.cond_*``).

    features(cond [..., P], names) -> [..., P]
    fit(values [N, P], names) -> the Normalizer's cond_* statistics (numpy)
    cable_cond(names, sim) -> [P] float32: the raw values of ``sim``'s cable
    out_of_range(norm, names, values [P]) -> warnings naming the key and its training range
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from dlo_jax.config import RANDOMIZE_KEYS, SimConfig, cable_values


def is_log(name: str) -> bool:
    """Whether the key's feature is its log (it is drawn log-uniformly)."""
    return RANDOMIZE_KEYS[name][1]


def features(cond, names, xp=jnp):
    """Raw values ``cond [..., P]`` -> features [..., P] (log where ``is_log``)."""
    cols = [xp.log(cond[..., j]) if is_log(k) else cond[..., j] for j, k in enumerate(names)]
    return xp.stack(cols, -1)


def fit(values: np.ndarray, names) -> dict:
    """The statistics of the training split's per-trajectory values ``[N, P]``: mean and
    std of the features (a constant one: std 1, as the other inputs), min and max of the
    raw values; float32, as the Normalizer holds them."""
    v = np.asarray(values, np.float64)
    if v.ndim != 2 or v.shape[1] != len(names):
        raise ValueError(f"conditioning.fit: values of shape {list(v.shape)}, expected "
                         f"[N, {len(names)}] for {list(names)}")
    for j, k in enumerate(names):
        if is_log(k) and not (v[:, j] > 0).all():
            raise ValueError(f"model.condition: {k} takes its log, but the training data "
                             f"hold {k}={v[:, j].min():g}")
    f = features(v, names, np)
    std = f.std(0)
    as32 = (lambda a: jnp.asarray(a, jnp.float32))  # noqa: E731
    return {"cond_mean": as32(f.mean(0)), "cond_std": as32(np.where(std > 1e-8, std, 1.0)),
            "cond_min": as32(v.min(0)), "cond_max": as32(v.max(0))}


def cable_cond(names, sim: SimConfig):
    """[P] float32 raw values of ``sim``'s cable for ``names``; None if ``names`` is empty
    (an unconditioned model)."""
    if not names:
        return None
    vals = cable_values(sim, names)
    return jnp.asarray([vals[k] for k in names], jnp.float32)


def out_of_range(norm, names, values) -> list[str]:
    """One line per key whose value lies outside the training split's range (beyond a
    relative 1e-6, float32's rounding): the model extrapolates there."""
    out = []
    lo, hi = np.asarray(norm.cond_min, np.float64), np.asarray(norm.cond_max, np.float64)
    for j, k in enumerate(names):
        v = float(values[j])
        tol = 1e-6 * max(abs(lo[j]), abs(hi[j]), 1e-30)
        if not lo[j] - tol <= v <= hi[j] + tol:
            out.append(f"model.condition: {k}={v:.4g} lies outside the training range "
                       f"[{lo[j]:.4g}, {hi[j]:.4g}]: the model extrapolates")
    return out
