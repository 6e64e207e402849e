"""The paper's 2D model state (section 3.2) as a function of the raw recordings.

* nodes: every ``stride``-th capsule (``RepresentationConfig.node_indices``); the gripped
  capsule is given by the TCP and the clamped one never moves, so neither is a node;
* X_DLO [..., T, n, 2]: node xy relative to the TCP's xy;
* dX_DLO [..., T, n, 2]: difference of consecutive relative positions divided by the
  sample interval [m/s] (zero at t = 0, where every trajectory starts at rest);
* S_TCP [..., T, 8]: (x, y, z, psi, dx, dy, dz, dpsi).
"""
from __future__ import annotations

import numpy as np

from dlo_jax.config import RepresentationConfig


def node_positions(capsule_pos, tcp_pose, rep: RepresentationConfig):
    """[..., T, N, 3], [..., T, 4] -> TCP-relative node xy [..., T, n, 2]."""
    idx = np.asarray(rep.node_indices())
    return capsule_pos[..., idx, :2] - tcp_pose[..., None, :2]


def node_velocities(rel_pos, sample_dt: float):
    """[..., T, n, 2] -> [..., T, n, 2]; the first sample's velocity is zero."""
    v = np.diff(rel_pos, axis=-3) / sample_dt
    return np.concatenate([np.zeros_like(rel_pos[..., :1, :, :]), v], axis=-3)


def tcp_state(tcp_pose, tcp_vel):
    """[..., T, 4] x 2 -> S_TCP [..., T, 8]."""
    return np.concatenate([tcp_pose, tcp_vel], axis=-1)


def model_state(capsule_pos, tcp_pose, tcp_vel, rep: RepresentationConfig, sample_dt: float):
    """All three as a dict of float32 arrays: ``pos``, ``vel``, ``tcp``."""
    pos = node_positions(capsule_pos, tcp_pose, rep)
    return {
        "pos": pos.astype(np.float32),
        "vel": node_velocities(pos, sample_dt).astype(np.float32),
        "tcp": tcp_state(tcp_pose, tcp_vel).astype(np.float32),
    }
