"""The quasi-static outer loop's pose: the TCP pose that holds a target shape at rest,
from the learned model's own equilibrium condition.

A target shape is an equilibrium (or close to one: a random goal is the shape a few
seconds after the TCP stopped) under some TCP pose p*. The cable hangs on the gripper, so
p* is nearly fixed by the target's first nodes: the TCP is the gripped capsule, ``arc`` m
of cable before node 0. What the geometry leaves open (the tangent at the gripper bends
sharply: the U's is 0.5 rad off its first chord) the model decides: at p* with the cable
at rest in the target, the model must predict no motion. So

    p* = argmin_p |f(target - p_xy, 0, (p, 0)) velocities|^2

over poses whose TCP lies ``arc`` (times 0.9 .. 1) from node 0 on a grid of directions
and headings psi inside the controller's bounds, refined once on a finer grid around the
best. One batched model step per candidate: [G] evaluations, no rollout. The controller
(``control.mppi``, ``controller.pose_prior_weight``) uses p* to end its plans near the
pose whose equilibrium is the target: it picks the basin of a multistable cable (the U
buckles to either side) and gives the hold mode the pose to settle at.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from dlo_jax.model.dynamics import ModelState


def make_pose_estimator(step: Callable, tcp_height: float, psi_bounds, arc: float,
                        n_dir: int = 49, n_psi: int = 41, dir_span: float = 1.2,
                        radii=(0.9, 0.95, 1.0)) -> Callable:
    """-> ``estimate(params, target [n, 2], cond=None) -> (pose [4], residual)``: the
    equilibrium pose
(x, y, tcp_height, psi) of the planar model ``step(params, ModelState, tcp_next)``
    (``cond``: a conditioned model's cable values) and its residual (the summed squared predicted node velocity [m^2/s^2] there).

    ``arc``: the cable length from the gripped capsule's centre to node 0 [m]; candidate
    TCPs lie ``radii`` x ``arc`` from node 0, their direction within ``dir_span`` rad of
    the chord node 0 -> node 1 (the TCP behind node 0), psi within ``psi_bounds``; n_dir x n_psi x len(radii)
    candidates, then as many again on the grid one coarse step around the best."""
    lo, hi = float(psi_bounds[0]), float(psi_bounds[1])
    radii = jnp.asarray(radii, jnp.float32)

    def residual(params, target, pose, cond):  # pose [4] -> predicted speed^2 at rest there
        tcp = jnp.concatenate([pose, jnp.zeros((4,), pose.dtype)])
        s = ModelState(target - pose[None, :2], jnp.zeros_like(target), tcp, cond)
        return jnp.sum(step(params, s, tcp).vel ** 2)

    def candidates(target, phi, psi, rad):  # grids [a], [b], [c] -> poses [a b c, 4]
        P, S, R = jnp.meshgrid(phi, psi, rad, indexing="ij")
        xy = target[0][None] - (arc * R.reshape(-1))[:, None] * jnp.stack(
            [jnp.cos(P.reshape(-1)), jnp.sin(P.reshape(-1))], -1)
        z = jnp.full((xy.shape[0], 1), tcp_height, jnp.float32)
        return jnp.concatenate([xy, z, S.reshape(-1, 1)], -1)

    def best(params, target, poses, cond):
        r = jax.vmap(residual, in_axes=(None, None, 0, None))(params, target, poses, cond)
        r = jnp.where(jnp.isfinite(r), r, jnp.inf)
        i = jnp.argmin(r)
        return poses[i], r[i]

    def estimate(params, target, cond=None):
        target = jnp.asarray(target, jnp.float32)
        # the cable's heading at node 0 (one node: the straight cable's, +x): the TCP is behind
        d = target[1] - target[0] if target.shape[0] > 1 else jnp.asarray([1.0, 0.0])
        chord = jnp.arctan2(d[1], d[0])
        dphi, dpsi = 2 * dir_span / (n_dir - 1), (hi - lo) / (n_psi - 1)
        phi = chord + jnp.linspace(-dir_span, dir_span, n_dir)
        pose, _ = best(params, target, candidates(target, phi, jnp.linspace(lo, hi, n_psi),
                                                  radii), cond)
        # the coarse best's direction and heading, refined on a grid one step around them
        rel = target[0, :2] - pose[:2]
        phi0 = jnp.arctan2(rel[1], rel[0])
        fine_phi = phi0 + jnp.linspace(-dphi, dphi, 9)
        fine_psi = jnp.clip(pose[3] + jnp.linspace(-dpsi, dpsi, 9), lo, hi)
        fine_rad = jnp.linspace(radii.min(), radii.max(), 5)
        return best(params, target, candidates(target, fine_phi, fine_psi, fine_rad), cond)

    return estimate
