"""Target shapes for closed-loop trials, simulated so that they are reachable.

* U-shape: the cable's equilibrium with the TCP held at ``eval.u_shape_pose`` = (x, y,
  psi), whatever the dataset's protocol or duration: C MuJoCo moves the TCP there
  (minimum-jerk, 2 s) and holds it until the remaining motion, extrapolated from the decay
  of the last seconds' motion, is below 0.1 mm (the paper cable relaxes with d / (EI/L) =
  5 s, so this takes ~23 s of simulated time). The default
  (0.3, 0, 1 rad) brings the TCP 0.19 m towards the clamp, so the 0.5 m cable buckles into
  a U bulging to +y. A pose that breaks the grip, or whose equilibrium is the start shape,
  is refused naming ``eval.u_shape_pose``.
* random goals: final shapes of trajectories of the paper protocol (one target, reached
  along a minimum-jerk path; the dataset's own ``move_time`` if its protocol is
  ``target``, else the paper's 2 s) in the dataset's box, drawn with their own seed
  (``eval.goal_seed``) and ids from 10^6 on, so none of them is in a training set (held
  out by construction), every one was reached by the simulator, and models trained on
  other protocols are judged on the same goals.
* the paper's failure modes (its section 5), each a settled ``equilibrium`` like the U,
  with the grip held and the poses in the controller's box (``check_task_poses``):
  ``against_prebend`` (the U or its mirror, whichever bends against
  ``sim.cable.rest_curvature``), ``wrong_start`` (the U from a start settled under
  ``eval.start_pose``, bulging to the other side), ``large_deformation`` (the equilibrium
  under ``eval.large_deformation_pose``, moving a node farther than the U does);
  ``task_setup`` picks by ``eval.task``. docs/lab_scenarios.md.
Both return absolute node positions [B, n, 2] and the TCP poses [B, 4] that made them.
"""
from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from dlo_jax.config import (ConfigError, ControllerConfig, DatasetConfig, EvalConfig,
                            RepresentationConfig, SimConfig)
from dlo_jax.sim.model import node_dim
from dlo_jax.sim import tcp_path
from dlo_jax.sim.backends import make_simulator
from dlo_jax.sim.model import build_model, capsule_centers, chain

HELD_OUT_ID0 = 1_000_000
SETTLE_TOL = 1e-4  # [m] remaining motion to the equilibrium
MAX_SETTLE_TIME = 180.0  # [s] of simulated time
GRIP_TOL = 0.005  # [m] the gripped capsule's centre off the TCP: the grip broke


def _final_nodes(sim: SimConfig, ds: DatasetConfig, waypoints: np.ndarray):
    qpos = make_simulator(sim, dataclasses.replace(ds, n_trajectories=len(waypoints))).simulate(waypoints)
    c = capsule_centers(np.asarray(qpos[:, -1], np.float64), chain(sim))
    idx = np.asarray(ds.representation.node_indices())
    return c[:, idx, :node_dim(sim.model)].astype(np.float32)


@dataclasses.dataclass(frozen=True)
class UTarget:
    """A settled equilibrium of the cable under a held TCP pose (a target or a start)."""

    nodes: np.ndarray  # [1, n, 2] absolute node positions
    pose: np.ndarray  # [1, 4] the TCP pose (x, y, z, psi) that holds them
    capsules: np.ndarray  # [n_capsules, 3] every capsule centre
    qpos: np.ndarray  # [nq] the joint positions (C MuJoCo's)
    settle_time_s: float  # simulated time until settled
    last_second_motion_mm: float  # max capsule motion over the last simulated second
    remaining_motion_mm: float  # extrapolated motion still to come (geometric decay)

    def info(self) -> dict:
        return {"pose": self.pose[0].tolist(), "nodes": self.nodes[0].tolist(),
                "settle_time_s": self.settle_time_s,
                "last_second_motion_mm": self.last_second_motion_mm,
                "remaining_motion_mm": self.remaining_motion_mm}


def _check_pose(key: str, pose, ctrl: ControllerConfig, given=None) -> None:
    """``pose`` in the controller's box; ``given``: the pose the user wrote when ``pose`` is
    derived from it (its mirror), so the refusal names what was typed."""
    x, y, psi = pose
    what = f"{key}={list(pose)}" if given is None else (
        f"{key}={list(given)}: its mirror {list(pose)}")
    for v, (lo, hi), name in ((x, ctrl.x_bounds, "x"), (y, ctrl.y_bounds, "y"),
                              (psi, ctrl.psi_bounds, "psi")):
        if not lo <= v <= hi:
            raise ConfigError(f"{what}: {name}={v:g} is "
                              f"outside controller.{name}_bounds={[lo, hi]}: no action reaches it")


def check_u_pose(ev: EvalConfig, ctrl: ControllerConfig, sim: SimConfig) -> None:
    """The U pose must be one the controller can command (its box; a spatial model's pose
    with z: ``check_spatial_pose``)."""
    if len(ev.u_shape_pose) == 4 or sim.model == "spatial":
        return check_spatial_pose(ev.u_shape_pose, ctrl, sim)
    _check_pose("eval.u_shape_pose", ev.u_shape_pose, ctrl)


def mirror(pose) -> tuple:
    """(x, y, psi) -> (x, -y, -psi): the mirror image about the straight cable's axis."""
    x, y, psi = pose
    return (x, 0.0 - y, 0.0 - psi)


def check_task_poses(ev: EvalConfig, ctrl: ControllerConfig, sim: SimConfig) -> None:
    """Every pose the task may hold lies in the controller's box (before any work); the
    failure modes are planar (``EvalConfig.validate`` refuses them for the spatial model)."""
    if ev.task == "random_goals":
        return
    check_u_pose(ev, ctrl, sim)
    if ev.task == "against_prebend":
        _check_pose("eval.u_shape_pose", mirror(ev.u_shape_pose), ctrl, ev.u_shape_pose)
    if ev.task == "wrong_start":
        _check_pose("eval.start_pose", ev.start_pose, ctrl)
        _check_pose("eval.start_pose", mirror(ev.start_pose), ctrl, ev.start_pose)
    if ev.task == "large_deformation":
        _check_pose("eval.large_deformation_pose", ev.large_deformation_pose, ctrl)


def _settle(sim: SimConfig, target, label: str, move_time: float):
    """C MuJoCo: the TCP moved (minimum-jerk, ``move_time``) from the rest pose (0, 0, h, 0)
    to ``target`` (x, y, z, psi) and held until the cable settles (the remaining motion,
    extrapolated from the decay of the last seconds, below ``SETTLE_TOL``); ``label`` names
    the pose in the refusals (a grip that breaks, a cable that does not settle).
    -> (capsule centres [N, 3] at the start and settled, qpos, settle time [s], the last
    second's motion [m], the remaining motion [m])."""
    m = build_model(dataclasses.replace(sim, backend="mujoco"))
    d = mujoco.MjData(m)
    ch = chain(sim)
    start = capsule_centers(m.qpos0.copy(), ch)
    wp = np.array([[[0.0, 0.0, sim.tcp_height, 0.0], target]])
    per_s = int(round(1.0 / m.opt.timestep))
    last, moves = start, []
    for second in range(int(MAX_SETTLE_TIME)):
        t = (second * per_s + np.arange(1, per_s + 1)) * m.opt.timestep
        p_t, _ = tcp_path.pose_and_velocity(t, wp, move_time)
        for p in p_t[0]:
            d.mocap_pos[0] = p[:3]
            d.mocap_quat[0] = tcp_path.mocap_quat(p[3])
            mujoco.mj_step(m, d)
        c = capsule_centers(d.qpos.copy(), ch)
        if not np.isfinite(c).all() or np.linalg.norm(c[0] - p_t[0, -1, :3]) > GRIP_TOL:
            raise ConfigError(f"{label}: the grip breaks while the TCP moves there (the gripped "
                              f"capsule leaves the TCP by > {1e3 * GRIP_TOL:g} mm): not a "
                              "shape the cable can hold")
        moves.append(float(np.linalg.norm(c - last, axis=-1).max()))
        last = c
        if second + 1 < move_time + 3:
            continue
        ratio = min(moves[-1] / max(moves[-2], 1e-300), 0.999)
        remaining = moves[-1] * ratio / (1 - ratio)
        if moves[-1] <= SETTLE_TOL and remaining <= SETTLE_TOL:
            break
    else:
        raise ConfigError(f"{label}: the cable did not settle within {MAX_SETTLE_TIME:g} s "
                          f"(still moving {1e3 * moves[-1]:.3f} mm/s)")
    return start, c, d.qpos.copy(), float(second + 1), moves[-1], remaining


def equilibrium(sim: SimConfig, pose, key: str, rep: RepresentationConfig, success_tol: float,
                move_time: float = 2.0) -> UTarget:
    """The cable's settled equilibrium under the TCP pose (x, y, psi), reached from the
    straight start along a minimum-jerk move (see the module docstring); ``key`` names
    the config key that chose the pose in every refusal."""
    x, y, psi = pose
    key = f"{key}={list(pose)}"
    target = np.array([x, y, sim.tcp_height, psi])
    start, c, qpos, t_settle, last, remaining = _settle(sim, target, key, move_time)
    idx = np.asarray(rep.node_indices())
    nodes = c[idx, :2]
    if np.linalg.norm(nodes - start[idx, :2], axis=-1).max() <= success_tol:
        raise ConfigError(f"{key}: its equilibrium is the straight start shape (every node "
                          f"within eval.success_tol={success_tol:g} m): nothing to control")
    return UTarget(nodes[None].astype(np.float32), target[None], c, qpos, t_settle,
                   1e3 * last, 1e3 * remaining)


def u_shape_equilibrium(sim: SimConfig, ev: EvalConfig, rep: RepresentationConfig,
                        move_time: float = 2.0) -> UTarget:
    """The cable's equilibrium under ``eval.u_shape_pose`` (see the module docstring)."""
    return equilibrium(sim, ev.u_shape_pose, "eval.u_shape_pose", rep, ev.success_tol, move_time)


# ----------------------------------------------------------- the paper's failure modes


def curvature(qpos: np.ndarray, sim: SimConfig) -> np.ndarray:
    """Planar model: the cable's curvature [1/m] at each joint [..., n-1], walking from the
    clamp to the TCP, counter-clockwise positive (``sim.cable.rest_curvature``'s sign): the
    hinge angle over the capsule length. Its sum times the capsule length is the gripped
    capsule's angle, i.e. the TCP's psi while the grip holds."""
    return np.asarray(qpos)[..., :sim.cable.n_capsules - 1] * sim.cable.n_capsules / sim.cable.length


def bulge(capsules: np.ndarray, tcp_xy) -> float:
    """Mean signed distance [m] of the capsule centres [n, 3] from the chord TCP -> clamp,
    positive on its left (+y for the straight start's chord along +x)."""
    c = np.asarray(capsules)[:, :2]
    a = np.asarray(tcp_xy, np.float64)[:2]
    chord = (c[-1] - a) / np.linalg.norm(c[-1] - a)
    r = c - a
    return float(np.mean(chord[0] * r[:, 1] - chord[1] * r[:, 0]))


def deformation(u: UTarget, sim: SimConfig, rep: RepresentationConfig) -> float:
    """Largest distance [m] of a node from its place in the straight start."""
    start = capsule_centers(build_model(dataclasses.replace(sim, backend="mujoco")).qpos0.copy(),
                            chain(sim))[np.asarray(rep.node_indices()), :2]
    return float(np.linalg.norm(u.nodes[0] - start, axis=-1).max())


@dataclasses.dataclass(frozen=True)
class TaskSetup:
    """What a closed-loop task's trials start from and aim at."""

    target: UTarget
    start: UTarget | None  # None: the straight cable, the TCP at the origin
    info: dict  # the measures that chose them, for control.json


def against_prebend(sim: SimConfig, ev: EvalConfig, rep: RepresentationConfig) -> TaskSetup:
    """The U (``eval.u_shape_pose``) or its mirror, whichever bends the cable against its
    pre-bend: total curvature (the sum of the hinge angles) of the sign opposite to
    ``sim.cable.rest_curvature``. A uniform pre-bend leaves a cable clamped at both ends
    with the same equilibria (its energy differs by EI k0 times the total turning, fixed
    by the ends), so the two are mirror images; the pre-bend acts on the way there and
    on the moments the grip must hold."""
    k0 = sim.cable.rest_curvature
    seg = sim.cable.length / sim.cable.n_capsules
    tried = {}
    for pose in (ev.u_shape_pose, mirror(ev.u_shape_pose)):
        t = equilibrium(sim, pose, "eval.u_shape_pose", rep, ev.success_tol)
        turn = float(curvature(t.qpos, sim).sum() * seg)
        tried[str(list(pose))] = turn
        if turn * k0 < 0 and abs(turn) > 1e-3:
            return TaskSetup(t, None, {"rest_curvature": k0, "total_turning_rad": tried,
                                       "target_pose": list(pose)})
    raise ConfigError(f"eval.u_shape_pose={list(ev.u_shape_pose)}: neither it nor its mirror "
                      f"bends the cable against sim.cable.rest_curvature={k0:g} (total "
                      f"turning {tried} rad): choose a pose with psi != 0")


def wrong_start(sim: SimConfig, ev: EvalConfig, rep: RepresentationConfig,
                target: UTarget) -> TaskSetup:
    """The U target, from a start deformed the wrong way: the equilibrium under
    ``eval.start_pose`` or its mirror, whichever bulges (``bulge``) to the other side of
    its chord than the target does. The trial's TCP starts there, at rest."""
    b_t = bulge(target.capsules, target.pose[0])
    tried = {}
    for pose in (ev.start_pose, mirror(ev.start_pose)):
        s = equilibrium(sim, pose, "eval.start_pose", rep, ev.success_tol)
        b = bulge(s.capsules, s.pose[0])
        tried[str(list(pose))] = b
        if b * b_t < 0:
            break
    else:
        raise ConfigError(f"eval.start_pose={list(ev.start_pose)}: neither it nor its mirror "
                          f"settles bulging away from the U target (bulges {tried} m, the "
                          f"target's {b_t:.4f} m)")
    gap = float(np.linalg.norm(s.nodes - target.nodes, axis=-1).max())
    if gap <= ev.success_tol:
        raise ConfigError(f"eval.start_pose={list(ev.start_pose)}: the start is within "
                          f"eval.success_tol={ev.success_tol:g} m of the target already")
    return TaskSetup(target, s, {"start_pose": s.pose[0].tolist(), "start_bulge_m": b,
                                 "target_bulge_m": b_t, "start_target_max_gap_m": gap})


def large_deformation(sim: SimConfig, ev: EvalConfig, rep: RepresentationConfig,
                      u: UTarget) -> TaskSetup:
    """The equilibrium under ``eval.large_deformation_pose``; refused unless it moves some
    node farther from the straight start (``deformation``) than the U target ``u`` does."""
    t = equilibrium(sim, ev.large_deformation_pose, "eval.large_deformation_pose", rep,
                    ev.success_tol)
    d_t, d_u = deformation(t, sim, rep), deformation(u, sim, rep)
    if d_t <= d_u:
        raise ConfigError(f"eval.large_deformation_pose={list(ev.large_deformation_pose)}: "
                          f"its largest node displacement {d_t:.3f} m is not beyond the U "
                          f"target's {d_u:.3f} m: not a large deformation")
    return TaskSetup(t, None, {"deformation_m": d_t, "u_deformation_m": d_u,
                               "max_abs_curvature": float(np.abs(curvature(t.qpos, sim)).max()),
                               "u_max_abs_curvature": float(np.abs(curvature(u.qpos, sim)).max())})


def task_setup(sim: SimConfig, ev: EvalConfig, rep: RepresentationConfig) -> TaskSetup:
    """The target (and start) of every task but ``random_goals``."""
    if ev.task == "against_prebend":
        return against_prebend(sim, ev, rep)
    u = u_shape_equilibrium(sim, ev, rep)
    if ev.task == "wrong_start":
        return wrong_start(sim, ev, rep, u)
    if ev.task == "large_deformation":
        return large_deformation(sim, ev, rep, u)
    return TaskSetup(u, None, {})


def u_shape(sim: SimConfig, ds: DatasetConfig, ev: EvalConfig):
    """-> (nodes [1, n, 2], TCP pose [1, 4]) of ``u_shape_equilibrium`` (only the dataset's
    representation is used)."""
    u = u_shape_equilibrium(sim, ev, ds.representation)
    return u.nodes, u.pose


def random_goals(sim: SimConfig, ds: DatasetConfig, ev: EvalConfig, n: int):
    ds1 = dataclasses.replace(ds, seed=ev.goal_seed)
    if ds.protocol != "target":
        ds1 = dataclasses.replace(ds1, protocol="target", n_waypoints=1,
                                  move_time=DatasetConfig.move_time)
    wp = tcp_path.sample_waypoints(ds1, sim, HELD_OUT_ID0 + np.arange(n))
    return _final_nodes(sim, ds1, wp), wp[:, -1]


def check_target(target: np.ndarray, n_nodes: int, sim: SimConfig, what: str = "target") -> None:
    """A clear error for a target the cable cannot take: shape, finiteness, reach (xy, or
    xyz for the spatial model, ``sim.model.node_dim``)."""
    t = np.asarray(target)
    D = node_dim(sim.model)
    if t.ndim != 3 or t.shape[1:] != (n_nodes, D):
        raise ConfigError(f"{what}: shape {list(t.shape)}, expected [trials, {n_nodes}, {D}] "
                          f"(the model's {n_nodes} nodes, {'xyz' if D == 3 else 'xy'})")
    if not np.isfinite(t).all():
        raise ConfigError(f"{what}: holds non-finite node positions")
    cx, cz = sim.clamp_vertex
    clamp, reach = (np.array([cx, 0.0, cz]), sim.reach) if D == 3 else (
        np.array([sim.clamp_vertex_x, 0.0]), sim.reach_xy)
    far = np.linalg.norm(t - clamp, axis=-1).max()
    if far > reach:
        raise ConfigError(f"{what}: a node {far:.3f} m from the clamp; the cable reaches "
                          f"{reach:.3f} m")


# ------------------------------------------------------------------ 3D (spatial model)


def spatial_pose(sim: SimConfig, pose) -> np.ndarray:
    """``eval.u_shape_pose`` as the TCP pose (x, y, z, psi): three values (x, y, psi) hold
    z at ``sim.tcp_height``, four give z."""
    p = tuple(pose)
    return np.array(p if len(p) == 4 else (p[0], p[1], sim.tcp_height, p[2]), np.float64)


def check_spatial_pose(pose, ctrl: ControllerConfig, sim: SimConfig,
                       key: str = "eval.u_shape_pose") -> None:
    """A 3D target pose must be one the controller can command: its box, z included
    (``controller.z_bounds``; none: z held at ``sim.tcp_height``), and the reach ball."""
    x, y, z, psi = spatial_pose(sim, pose)
    zb = ctrl.z_bounds or (sim.tcp_height, sim.tcp_height)
    for v, (lo, hi), name in ((x, ctrl.x_bounds, "x"), (y, ctrl.y_bounds, "y"),
                              (z, zb, "z"), (psi, ctrl.psi_bounds, "psi")):
        if not lo - 1e-12 <= v <= hi + 1e-12:
            why = "" if ctrl.z_bounds or name != "z" else " (empty: held at sim.tcp_height)"
            raise ConfigError(f"{key}={list(pose)}: {name}={v:g} is outside controller."
                              f"{name}_bounds={list(zb) if name == 'z' else [lo, hi]}{why}: "
                              "no action reaches it")
    cx, cz = sim.clamp_vertex
    far = math.dist((x, y, z), (cx, 0.0, cz))
    if far > sim.reach:
        raise ConfigError(f"{key}={list(pose)}: {far:.3f} m from the clamp; the cable reaches "
                          f"{sim.reach:.3f} m")


def spatial_equilibrium(sim: SimConfig, pose, rep: RepresentationConfig,
                        ctrl: ControllerConfig | None = None, start=None,
                        success_tol: float = 0.0, key: str = "eval.u_shape_pose",
                        move_time: float = 2.0) -> UTarget:
    """The spatial cable's settled equilibrium, under ``sim.gravity`` and on the platform
    (``sim.clamp_height``), with the TCP moved (minimum-jerk, ``move_time``) from the rest
    pose (0, 0, h, 0) to ``pose`` (x, y, z, psi; or (x, y, psi): z = h) and held; C MuJoCo.

    The same guarantees as ``u_shape_equilibrium``, in 3D: settled (the remaining motion,
    extrapolated from the decay of the last seconds, below ``SETTLE_TOL``), the grip held
    throughout (the gripped capsule's centre within ``GRIP_TOL`` of the TCP in 3D), the
    pose inside ``ctrl``'s box, z included (if given), and, given ``start`` (the nodes
    [n, 3] of the start's own equilibrium), a shape farther than ``success_tol`` from it.
    Nodes are xyz: ``nodes [1, n, 3]``; ``qpos`` seeds trials started at rest."""
    if sim.model != "spatial":
        raise ValueError("spatial_equilibrium needs sim.model=spatial")
    target = spatial_pose(sim, pose)
    if ctrl is not None:
        check_spatial_pose(pose, ctrl, sim, key)
    label = f"{key}={list(pose)}"
    _, c, qpos, t_settle, last, remaining = _settle(sim, target, label, move_time)
    nodes = c[np.asarray(rep.node_indices())]
    if start is not None and np.linalg.norm(nodes - start, axis=-1).max() <= success_tol:
        raise ConfigError(f"{label}: its equilibrium is the start's (every node within "
                          f"eval.success_tol={success_tol:g} m of it): nothing to control")
    return UTarget(nodes[None].astype(np.float32), target[None], c, qpos, t_settle,
                   1e3 * last, 1e3 * remaining)
