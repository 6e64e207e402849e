"""The paper's model state (section 3.2) as a function of the raw recordings.

* nodes: every ``stride``-th capsule (``RepresentationConfig.node_indices``); the gripped
  capsule is given by the TCP and the clamped one never moves, so neither is a node;
* X_DLO [..., T, n, D]: node positions relative to the TCP's, D = ``dlo_jax.sim.model.node_dim(sim.model)``:
  xy (D = 2) for the planar model, the paper's; xyz (D = 3) for the spatial one, whose
  cable leaves the TCP's plane (gravity sag, a raised clamp, TCP moves in z);
* dX_DLO [..., T, n, D]: difference of consecutive relative positions divided by the
  sample interval [m/s] (zero at t = 0, where every trajectory starts at rest);
* S_TCP [..., T, 8]: (x, y, z, psi, dx, dy, dz, dpsi), the TCP's z and dz included.
"""
from __future__ import annotations

import numpy as np

from dlo_jax.config import RepresentationConfig


def node_positions(capsule_pos, tcp_pose, rep: RepresentationConfig, dim: int = 2):
    """[..., T, N, 3], [..., T, 4] -> TCP-relative node positions [..., T, n, dim]."""
    idx = np.asarray(rep.node_indices())
    return capsule_pos[..., idx, :dim] - tcp_pose[..., None, :dim]


def node_velocities(rel_pos, sample_dt: float):
    """[..., T, n, D] -> [..., T, n, D]; the first sample's velocity is zero."""
    v = np.diff(rel_pos, axis=-3) / sample_dt
    return np.concatenate([np.zeros_like(rel_pos[..., :1, :, :]), v], axis=-3)


def tcp_state(tcp_pose, tcp_vel):
    """[..., T, 4] x 2 -> S_TCP [..., T, 8]."""
    return np.concatenate([tcp_pose, tcp_vel], axis=-1)


def model_state(capsule_pos, tcp_pose, tcp_vel, rep: RepresentationConfig, sample_dt: float,
                dim: int = 2):
    """All three as a dict of float32 arrays: ``pos``, ``vel`` [..., T, n, dim], ``tcp``."""
    pos = node_positions(capsule_pos, tcp_pose, rep, dim)
    return {
        "pos": pos.astype(np.float32),
        "vel": node_velocities(pos, sample_dt).astype(np.float32),
        "tcp": tcp_state(tcp_pose, tcp_vel).astype(np.float32),
    }
