"""The batch axis over every local device: a 1-D mesh, no special case for one device.

Generation (``sim.backend=jax|mjx``) and batched closed-loop trials put their batch (waypoints,
or trial keys and targets) on ``batch_sharding()`` and the model parameters on
``replicated()``; ``jit`` then partitions the vmapped program along the batch, each device
simulating its share. Batches are padded to a multiple of the device count.
"""
from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def mesh() -> Mesh:
    return Mesh(np.asarray(jax.local_devices()), ("batch",))


def n_devices() -> int:
    return len(jax.local_devices())


def batch_sharding() -> NamedSharding:
    return NamedSharding(mesh(), PartitionSpec("batch"))


def replicated() -> NamedSharding:
    return NamedSharding(mesh(), PartitionSpec())


def round_up(n: int) -> int:
    """The smallest multiple of the device count >= n."""
    k = n_devices()
    return -(-n // k) * k


def put_batch(tree):
    """Every leaf [B, ...] split along B over the devices (B a multiple of their count)."""
    return jax.device_put(tree, batch_sharding())


def put_replicated(tree):
    return jax.device_put(tree, replicated())
