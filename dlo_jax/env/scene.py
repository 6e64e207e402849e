"""The cell, derived once from the configuration: what every plant, target, controller and
report reads about the geometry, instead of each deriving it from ``SimConfig`` again.

    scene = Scene.from_config(sim, dataset)
    lo, hi = scene.action_box(controller)      # [4] (x, y, z, psi) bounds of a TCP command
    clip = scene.clipper(controller)           # u [..., 4] -> inside the box and the reach

* ``dim``: coordinates per node, 2 (planar: xy, z held at the TCP height) or 3 (spatial);
* ``n_nodes``, ``sample_dt``: the model state's node count and interval [s];
* ``clamp_xy``, ``clamp_z``: the clamped capsule's inner vertex, where the free cable starts;
* ``reach``: commands farther than this from the vertex are pulled onto the disk (planar,
  in the TCP's plane) or the ball (spatial) of that radius: ``dataset.reach_margin`` times
  the straight cable's reach, so a command never overstretches the cable;
* ``grip_arc``: the cable from the gripped capsule's centre to node 0 [m], where the
  equilibrium pose search puts the TCP (``control.equilibrium``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import jax.numpy as jnp

from dlo_jax.config import ControllerConfig, DatasetConfig, SimConfig
from dlo_jax.sim.model import node_dim

# the planar paper cable's (0.5 m, 50 capsules, clamp at the TCP height): the defaults of
# a scene built by hand for a toy model
_PAPER_VERTEX_X = 0.485


@dataclass(frozen=True)
class Scene:
    n_nodes: int
    sample_dt: float  # [s] the model interval
    tcp_height: float  # [m] the TCP's z at rest (planar: always)
    clamp_xy: tuple[float, float] = (_PAPER_VERTEX_X, 0.0)
    reach: float = _PAPER_VERTEX_X * DatasetConfig.reach_margin
    dim: int = 2
    clamp_z: float | None = None  # [m] the vertex's height (spatial: the reach ball's centre)
    grip_arc: float | None = None  # [m] None: no equilibrium pose search

    def __post_init__(self):
        if self.dim not in (2, 3):
            raise ValueError(f"Scene: dim={self.dim}: 2 (xy) or 3 (xyz)")
        if self.dim == 3 and self.clamp_z is None:
            raise ValueError("Scene: dim=3 needs clamp_z, the clamp vertex's height")

    @property
    def spatial(self) -> bool:
        return self.dim == 3

    @classmethod
    def from_config(cls, sim: SimConfig, ds: DatasetConfig) -> "Scene":
        dim = node_dim(sim.model)
        x, z = sim.clamp_vertex
        return cls(n_nodes=ds.representation.n_nodes,
                   sample_dt=ds.record_every * sim.timestep, tcp_height=sim.tcp_height,
                   clamp_xy=(x, 0.0),
                   reach=ds.reach_margin * (sim.reach if dim == 3 else sim.reach_xy),
                   dim=dim, clamp_z=z if dim == 3 else None,
                   # the gripped capsule's centre to the first tracked node (capsule
                   # representation.offset): where the pose search puts the TCP
                   grip_arc=ds.representation.offset * sim.cable.length / sim.cable.n_capsules)

    def action_box(self, ctrl: ControllerConfig) -> tuple[tuple, tuple]:
        """-> (lo [4], hi [4]): the controller's box on (x, y, z, psi); z is the TCP
        height unless the scene is spatial and ``controller.z_bounds`` gives a range."""
        zlo, zhi = ((ctrl.z_bounds or (self.tcp_height,) * 2) if self.spatial
                    else (self.tcp_height,) * 2)
        return ((ctrl.x_bounds[0], ctrl.y_bounds[0], zlo, ctrl.psi_bounds[0]),
                (ctrl.x_bounds[1], ctrl.y_bounds[1], zhi, ctrl.psi_bounds[1]))

    def clipper(self, ctrl: ControllerConfig) -> Callable:
        """-> clip(u [..., 4]): the controller's box, then the reach disk (planar) or
        ball (spatial) around the clamp's vertex; both convex, so a TCP path between two
        admissible commands stays admissible."""
        lo, hi = (jnp.asarray(b, jnp.float32) for b in self.action_box(ctrl))
        k = 3 if self.spatial else 2
        centre = jnp.asarray((tuple(self.clamp_xy) + (self.clamp_z or 0.0,))[:k], jnp.float32)
        reach = self.reach

        def clip(u):
            u = jnp.clip(u, lo, hi)
            d = u[..., :k] - centre
            n = jnp.sqrt(jnp.sum(d * d, -1, keepdims=True))
            p = centre + d * jnp.minimum(1.0, reach / jnp.maximum(n, 1e-12))
            return jnp.concatenate([p, u[..., k:]], -1)

        return clip
