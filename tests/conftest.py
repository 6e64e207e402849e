"""Tiny fixtures: a 6-capsule cable, sub-second trajectories, a temporary cache."""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

import dlo_jax  # noqa: F401  (sets the CPU XLA flags before JAX starts)
from dlo_jax.config import CableConfig, DatasetConfig, RepresentationConfig, SimConfig

ROOT = Path(__file__).resolve().parents[1]

# The same tiny setup as CLI overrides, for subprocess tests.
TINY_OVERRIDES = [
    "sim.cable.n_capsules=6", "sim.cable.length=0.06",
    "dataset.n_trajectories=6", "dataset.shard_size=4", "dataset.duration=0.4",
    "dataset.move_time=0.3", "dataset.x_range=[0.01,0.03]", "dataset.y_range=[-0.01,0.01]",
    "dataset.representation.n_nodes=2", "dataset.representation.stride=2",
    "dataset.representation.offset=1", "eval.u_shape_pose=[0.02,0.005,0.3]",
]


def tiny_sim(**kw) -> SimConfig:
    return SimConfig(cable=CableConfig(n_capsules=6, length=0.06), **kw)


def tiny_ds(cache_dir, **kw) -> DatasetConfig:
    base = dict(name="tiny", n_trajectories=6, shard_size=4, duration=0.4, move_time=0.3,
                x_range=(0.01, 0.03), y_range=(-0.01, 0.01),
                representation=RepresentationConfig(n_nodes=2, stride=2, offset=1),
                cache_dir=str(cache_dir))
    base.update(kw)
    return DatasetConfig(**base)


@pytest.fixture
def cache(tmp_path) -> Path:
    return tmp_path / "cache"


def run_cli(args, cwd, env_extra=None, timeout=600):
    import subprocess

    env = dict(os.environ)
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-m", "dlo_jax.main", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=timeout)
