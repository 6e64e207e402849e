"""Plain frozen configs: what Hydra composes becomes these before any work starts.

Each ``from_dict`` rejects unknown keys and each ``validate`` rejects bad values with a
``ConfigError`` naming the full key (``sim.timestep``), so a run fails before it writes
anything. Library code only ever sees these objects, never an OmegaConf node.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import numbers
import os
import re
import typing
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, Mapping

import yaml

# The arm's kinematics (numpy only, imports nothing of the project): whether a base
# placement reaches the TCP box is a config rule, checked before any work.
from dlo_jax import panda_kinematics

log = logging.getLogger(__name__)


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
        elif typing.get_origin(t) is tuple and typing.get_args(t)[0] is str:
            if isinstance(v, (str, bytes, Mapping)) or not hasattr(v, "__iter__"):
                _fail(key, v, "expected a list of names")
            v = list(v)
            bad = [x for x in v if not isinstance(x, str)]
            if bad:
                _fail(key, v, f"expected a list of names ({bad[0]!r} is not one)")
            v = tuple(v)
        elif typing.get_origin(t) is tuple:
            if isinstance(v, (str, bytes, Mapping)) or not hasattr(v, "__iter__"):
                _fail(key, v, "expected a list")
            v = list(v)
            # every other list key holds numbers: a string item (sim.grip_solref=[a,b]) would
            # otherwise reach the validators' comparisons as a TypeError traceback
            bad = [x for x in v if not is_number(x)]
            if bad:
                _fail(key, v, f"expected a list of numbers ({bad[0]!r} is not one)")
            v = tuple(float(x) for x in v)
        elif t is float:
            if not is_number(v):
                _fail(key, v, "expected a number")
            v = float(v)
        elif t is int:
            if isinstance(v, bool) or not isinstance(v, int):
                _fail(key, v, "expected an integer")
        elif t is bool:
            if not isinstance(v, bool):
                _fail(key, v, "expected true or false")
        elif t is str:
            if not isinstance(v, str):
                _fail(key, v, "expected a string")
        kwargs[f.name] = v
    return cls(**kwargs)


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


# ----------------------------------------------------------------------------- sim


@dataclass(frozen=True)
class CableConfig:
    n_capsules: int = 50
    length: float = 0.5  # [m]
    radius: float = 0.005  # [m], diameter 1 cm
    youngs_modulus: float = 4e6  # [Pa]
    shear_modulus: float = 1e6  # [Pa]
    damping: float = 1.0  # [Nms/rad] per joint
    density: float = 1000.0  # [kg/m^3]
    # [kg m^2] per dof. Not in the paper: MuJoCo's constraint solver sees the mass
    # matrix without the implicit damping h*D (1e-3 here, against capsule inertias of
    # 4e-8), so with no armature the grip weld cannot transmit torque and the gripped
    # end turns like a pin. 1e-4 makes the grip hold (< 1 deg); see docs/simulation.md.
    armature: float = 1e-4
    # [1/m] the unloaded cable's curvature in the xy plane (a pre-bent wire), positive
    # counter-clockwise seen from +z walking from the clamp to the TCP; the cable still
    # starts straight (held by the clamp and the grip). planar model only
    rest_curvature: float = 0.0

    # largest rest angle per joint: beyond it the capsules are too long for the curve
    MAX_REST_ANGLE = 0.2  # [rad]

    def validate(self, p: str = "sim.cable") -> None:
        if self.n_capsules < 3:
            _fail(f"{p}.n_capsules", self.n_capsules, "must be an integer >= 3")
        for k in ("length", "radius", "youngs_modulus", "shear_modulus", "density"):
            _positive(f"{p}.{k}", getattr(self, k))
        for k in ("damping", "armature"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                _fail(f"{p}.{k}", v, "must be a finite number >= 0")
        if 2 * self.radius > self.length / self.n_capsules * 1.5:
            _fail(f"{p}.radius", self.radius, "capsules this thick overlap their neighbours")
        if not math.isfinite(self.rest_curvature):
            _fail(f"{p}.rest_curvature", self.rest_curvature, "must be finite")
        per_joint = abs(self.rest_curvature) * self.length / self.n_capsules
        if per_joint > self.MAX_REST_ANGLE:
            _fail(f"{p}.rest_curvature", self.rest_curvature,
                  f"bends {per_joint:.3f} rad per joint, more than {self.n_capsules} capsules "
                  f"can hold (at most {self.MAX_REST_ANGLE} rad: raise sim.cable.n_capsules)")


# MuJoCo's default is 100 (ours 4 / 8): with tolerance 0 every step runs all of them
MAX_SOLVER_ITERATIONS = 10_000


@dataclass(frozen=True)
class SolverConfig:
    name: str = "Newton"
    iterations: int = 4
    ls_iterations: int = 8
    tolerance: float = 1e-10
    jacobian: str = "dense"

    def validate(self, p: str = "sim.solver") -> None:
        if self.name not in ("Newton", "CG"):
            _fail(f"{p}.name", self.name, "allowed: Newton, CG")
        for k in ("iterations", "ls_iterations"):
            if not 1 <= getattr(self, k) <= MAX_SOLVER_ITERATIONS:  # each one every step
                _fail(f"{p}.{k}", getattr(self, k),
                      f"must be an integer in [1, {MAX_SOLVER_ITERATIONS}]")
        if not self.tolerance >= 0:
            _fail(f"{p}.tolerance", self.tolerance, "must be >= 0")
        if self.jacobian not in ("dense", "sparse", "auto"):
            _fail(f"{p}.jacobian", self.jacobian, "allowed: dense, sparse, auto")


MODELS = ("planar", "spatial")
MAX_THREADS_PER_CORE = 4
BACKENDS = ("mujoco", "mjx", "jax", "auto")
ROBOTS = ("none", "panda")
# the backends that can simulate the arm
ROBOT_BACKENDS = ("mujoco", "auto", "jax")  # jax: closed loop only, one-way (docs/robot.md)
ROBOT_SERVOS = ("model", "ideal")
# the IK closes sigma^2 / (sigma^2 + damping) of its error per step: at the box's smallest
# singular value 0.11 and damping 1e-2 only half, beyond that it lags by several steps
IK_DAMPING_MAX = 1e-2
# the posture task pulls the TCP off its target by about cost^2 |q_home - q| / sigma^2:
# the default 1e-3 gives 0.010 mm over the box (benchmarks/RESULTS.md, Panda through IK),
# so 3e-3 ~0.1 mm and 1e-2 ~1 mm (scaled)
IK_POSTURE_MAX = 3e-3
INTEGRATORS = ("Euler", "implicitfast")


@dataclass(frozen=True)
class SimConfig:
    model: str = "planar"
    # auto: jax on a GPU, else mujoco (see backends.resolve_backend)
    backend: str = "auto"
    timestep: float = 0.001  # [s]
    tcp_height: float = 0.15  # [m]
    # [m/s^2] along -z; 0 = none, as the paper's simulation (the lab's cable sags: 9.81)
    gravity: float = 0.0
    # [m] the clamped capsule's centre above the TCP's start (the lab's 7 cm platform:
    # 0.07); the cable starts straight between them, inclined. spatial model only
    clamp_height: float = 0.0
    integrator: str = "Euler"
    # A stiff grip: see docs/simulation.md, "The grip". timeconst 2 ms = 2 steps, MuJoCo's floor.
    grip_solref: tuple[float, ...] = (0.002, 1.0)
    grip_solimp: tuple[float, ...] = (0.9999, 0.9999, 0.001, 0.5, 2.0)
    solver: SolverConfig = field(default_factory=SolverConfig)
    cable: CableConfig = field(default_factory=CableConfig)
    n_threads: int = 0  # C backend threads; 0 = all cores
    mjx_batch: int = 4096  # trajectories per compiled call (mjx and jax backends)
    # none: the ideal mocap TCP; panda: a Franka Panda holds the cable (docs/robot.md),
    # the mocap TCP is its differential IK's target
    robot: str = "none"
    robot_base: tuple[float, ...] = panda_kinematics.DEFAULT_BASE  # [m] link0 in the world
    robot_base_yaw: float = panda_kinematics.DEFAULT_BASE_YAW  # [rad] about z
    robot_ik_damping: float = 1e-4  # Levenberg-Marquardt damping of the IK's QP
    robot_ik_posture: float = 1e-3  # cost of the posture task (the redundant dof) [1/rad]
    # the one-way jax arm plant's joint servos (closed loop with sim.backend=jax): model
    # (implicit PD with the start posture's inertia, torque limits) | ideal (q = q_cmd)
    robot_servo: str = "model"

    def validate(self, p: str = "sim") -> None:
        if self.model not in MODELS:
            _fail(f"{p}.model", self.model, f"allowed: {', '.join(MODELS)}")
        if self.backend not in BACKENDS:
            _fail(f"{p}.backend", self.backend, f"allowed: {', '.join(BACKENDS)}")
        if self.integrator not in INTEGRATORS:
            _fail(f"{p}.integrator", self.integrator, f"allowed: {', '.join(INTEGRATORS)}")
        _positive(f"{p}.timestep", self.timestep)
        self.cable.validate(f"{p}.cable")
        if not math.isfinite(self.tcp_height):
            _fail(f"{p}.tcp_height", self.tcp_height, "must be finite")
        if not (math.isfinite(self.gravity) and self.gravity >= 0):
            _fail(f"{p}.gravity", self.gravity, "must be a finite number >= 0 [m/s^2]")
        if self.gravity > 0 and self.model == "planar":
            _fail(f"{p}.gravity", self.gravity,
                  "gravity pulls along -z, out of the planar model's plane: use sim.model=spatial")
        span = (self.cable.n_capsules - 1) * self.cable.length / self.cable.n_capsules
        if not (math.isfinite(self.clamp_height) and abs(self.clamp_height) < 0.9 * span):
            _fail(f"{p}.clamp_height", self.clamp_height,
                  f"must be finite and within 0.9 x the straight cable's {span:.3f} m of the "
                  "TCP's height: a platform out of reach")
        if self.clamp_height and self.model == "planar":
            _fail(f"{p}.clamp_height", self.clamp_height,
                  "a raised clamp inclines the cable out of the planar model's plane: "
                  "use sim.model=spatial")
        if self.cable.rest_curvature and self.model != "planar":
            _fail(f"{p}.cable.rest_curvature", self.cable.rest_curvature,
                  "the spatial model's cable plugin takes its rest shape from the straight "
                  "start: pre-bent cables need sim.model=planar")
        # MuJoCo silently swaps a NaN or non-positive item for its default (weak) weld
        _finite_list(f"{p}.grip_solref", self.grip_solref, "[timeconst > 0, dampratio > 0]")
        if len(self.grip_solref) != 2 or not (self.grip_solref[0] > 0 and self.grip_solref[1] > 0):
            _fail(f"{p}.grip_solref", list(self.grip_solref),
                  "must be [timeconst > 0, dampratio > 0]")
        if self.grip_solref[0] < 2 * self.timestep:
            _fail(f"{p}.grip_solref", list(self.grip_solref),
                  f"timeconst below 2*timestep ({2 * self.timestep:g} s) is clamped by MuJoCo")
        _finite_list(f"{p}.grip_solimp", self.grip_solimp, "[dmin, dmax, width(, mid, power)]")
        imp = self.grip_solimp
        if len(imp) not in (3, 5) or not all(0 < v < 1 for v in imp[:2]) or not imp[2] > 0 or (
                len(imp) == 5 and not (0 < imp[3] < 1 and imp[4] >= 1)):
            _fail(f"{p}.grip_solimp", list(imp),
                  "must be [dmin, dmax, width(, mid, power)] with 0 < dmin, dmax < 1, "
                  "width > 0, 0 < mid < 1, power >= 1")
        if self.n_threads < 0:
            _fail(f"{p}.n_threads", self.n_threads, "must be >= 0 (0 = all cores)")
        cores = os.cpu_count() or 1
        if self.n_threads > MAX_THREADS_PER_CORE * cores:
            # each thread holds its own MjData: tens of thousands only exhaust the machine
            _fail(f"{p}.n_threads", self.n_threads,
                  f"at most {MAX_THREADS_PER_CORE} x the {cores} cores here (0 = all cores)")
        if self.mjx_batch < 1:
            _fail(f"{p}.mjx_batch", self.mjx_batch, "must be an integer >= 1")
        self.solver.validate(f"{p}.solver")
        self._validate_robot(p)

    def _validate_robot(self, p: str) -> None:
        if self.robot not in ROBOTS:
            _fail(f"{p}.robot", self.robot, f"allowed: {', '.join(ROBOTS)}")
        if len(self.robot_base) != 3 or not all(is_number(v) and math.isfinite(v)
                                                for v in self.robot_base):
            _fail(f"{p}.robot_base", list(self.robot_base), "must be 3 finite numbers [m]")
        if not math.isfinite(self.robot_base_yaw):
            _fail(f"{p}.robot_base_yaw", self.robot_base_yaw, "must be finite [rad]")
        for k, hi in (("robot_ik_damping", IK_DAMPING_MAX), ("robot_ik_posture", IK_POSTURE_MAX)):
            v = getattr(self, k)
            if not (math.isfinite(v) and 0 <= v <= hi):
                _fail(f"{p}.{k}", v, f"must be in [0, {hi:g}]")
        if self.robot_servo not in ROBOT_SERVOS:
            _fail(f"{p}.robot_servo", self.robot_servo, f"allowed: {', '.join(ROBOT_SERVOS)}")
        if self.robot == "none":
            return
        if self.integrator != "implicitfast":
            _fail(f"{p}.integrator", self.integrator,
                  f"sim.robot={self.robot} needs implicitfast: Euler integrates the arm's "
                  "servo damping explicitly, which rings at the 1 ms step (docs/robot.md)")
        if self.backend not in ROBOT_BACKENDS:
            _fail(f"{p}.backend", self.backend,
                  f"sim.robot={self.robot} runs on C MuJoCo (or, closed loop only, the "
                  "one-way jax plant): allowed "
                  f"{', '.join(ROBOT_BACKENDS)}")
        why = panda_kinematics.box_problem(self.robot_base, self.robot_base_yaw)
        if why is not None:
            _fail(f"{p}.robot_base", list(self.robot_base),
                  f"with sim.robot_base_yaw={self.robot_base_yaw:g}: {why}")
        lo, hi = panda_kinematics.BOX_Z
        if not lo <= self.tcp_height <= hi:
            _fail(f"{p}.tcp_height", self.tcp_height,
                  f"with sim.robot={self.robot} the TCP starts in the box the arm is checked "
                  f"over: z in [{lo:g}, {hi:g}]")

    @classmethod
    def from_dict(cls, d: Mapping | None, prefix: str = "sim") -> "SimConfig":
        cfg = _from_dict(cls, d, prefix)
        if cfg.robot == "panda" and cfg.integrator == "Euler":  # the one it cannot run
            log.info(f"{prefix}.robot=panda: {prefix}.integrator=implicitfast (Euler rings "
                     "with the arm's servo damping at the 1 ms step; docs/robot.md)")
            cfg = dataclasses.replace(cfg, integrator="implicitfast")
        cfg.validate(prefix)
        return cfg

    @classmethod
    def from_content(cls, d: Mapping, prefix: str = "sim") -> "SimConfig":
        """A dataset manifest's sim (``content_configs``' form: validated when it was
        generated, its thread and batch counts zeroed), for its physics, unvalidated."""
        return _from_dict(cls, d, prefix)

    @property
    def cable_direction(self) -> tuple:
        """Unit vector from the TCP along the straight start cable to the clamp (x, z)."""
        span = (self.cable.n_capsules - 1) * self.cable.length / self.cable.n_capsules
        sz = self.clamp_height / span
        return (math.sqrt(1.0 - sz * sz), sz)

    @property
    def clamp_vertex(self) -> tuple:
        """(x, z) of the inner vertex of the clamped capsule, where the free cable starts."""
        seg = self.cable.length / self.cable.n_capsules
        cx, cz = self.cable_direction
        r = (self.cable.n_capsules - 1.5) * seg
        return (r * cx, self.tcp_height + r * cz)

    @property
    def clamp_vertex_x(self) -> float:
        """x of the clamp vertex (see ``clamp_vertex``)."""
        return self.clamp_vertex[0]

    @property
    def reach(self) -> float:
        """Largest possible distance TCP point -> clamp vertex in 3D (the straight cable)."""
        return (self.cable.n_capsules - 1.5) * self.cable.length / self.cable.n_capsules

    @property
    def reach_xy(self) -> float:
        """The same in the TCP's plane (z = tcp_height) around the clamp vertex's xy: less
        than ``reach`` when the clamp is raised."""
        dz = self.clamp_vertex[1] - self.tcp_height
        return math.sqrt(self.reach**2 - dz * dz)

    def grip_arc(self, rep: "RepresentationConfig") -> float:
        """[m] the cable from the gripped capsule's centre to the first tracked node
        (capsule ``rep.offset``): where the equilibrium pose search puts the TCP."""
        return rep.offset * self.cable.length / self.cable.n_capsules


# ------------------------------------------------------------------------- dataset


PROTOCOLS = ("target", "waypoints", "tracking")
_NAME = re.compile(r"[A-Za-z0-9_+-][A-Za-z0-9_.+-]*")


MAX_NODES = 1000  # tracked nodes of a model


@dataclass(frozen=True)
class RepresentationConfig:
    """The paper's reduced 2D state (section 3.2): every ``stride``-th capsule."""

    n_nodes: int = 10
    stride: int = 5
    offset: int = 2  # nodes are capsules offset, offset+stride, ...: 2, 7, ..., 47

    def node_indices(self) -> list[int]:
        return [self.offset + self.stride * k for k in range(self.n_nodes)]

    def validate(self, n_capsules: int, p: str = "dataset.representation") -> None:
        if not 1 <= self.n_nodes <= MAX_NODES:  # what a checkpoint may declare
            _fail(f"{p}.n_nodes", self.n_nodes, f"must be an integer in [1, {MAX_NODES}]")
        if self.stride < 1:
            _fail(f"{p}.stride", self.stride, "must be an integer >= 1")
        if self.offset < 1:
            _fail(f"{p}.offset", self.offset,
                  "must be >= 1: capsule 0 is the gripped one, given by the TCP state")
        last = self.node_indices()[-1]
        if last > n_capsules - 2:
            _fail(f"{p}.n_nodes", self.n_nodes,
                  f"node capsule {last} is the clamped one or beyond (sim.cable.n_capsules="
                  f"{n_capsules}); lower n_nodes, stride or offset")


# the keys of ``dataset.randomize``: (SimConfig field it sets, drawn log-uniformly, the
# models it acts in). The order is the draw order: every trajectory draws all of them,
# so randomizing one more key leaves the others' draws as they were
RANDOMIZE_KEYS = {
    "radius": ("cable.radius", True, MODELS),
    "bending_stiffness": ("cable.youngs_modulus", True, MODELS),
    "shear_ratio": ("cable.shear_modulus", False, ("spatial",)),
    "damping": ("cable.damping", True, MODELS),
    "density": ("cable.density", True, MODELS),
    "rest_curvature": ("cable.rest_curvature", False, ("planar",)),
    "gravity": ("gravity", False, ("spatial",)),
    "clamp_height": ("clamp_height", False, ("spatial",)),
}


@dataclass(frozen=True)
class RandomizeConfig:
    """Domain randomization (docs/data.md, "Domain randomization"): each trajectory draws
    its cable from these [low, high] ranges; an empty range keeps the ``sim`` value for
    every trajectory, so the default (all empty) is off. Scale parameters spanning
    orders of magnitude are drawn log-uniformly, the others uniformly."""

    radius: tuple[float, ...] = ()  # [m], log-uniform
    # EI [N m^2], log-uniform: sets sim.cable.youngs_modulus = EI / (pi r^4 / 4) for the
    # trajectory's radius, so stiffness and thickness are drawn independently
    bending_stiffness: tuple[float, ...] = ()
    # G / E, uniform; empty: sim.cable's G / E (G follows a drawn E). spatial model only
    shear_ratio: tuple[float, ...] = ()
    damping: tuple[float, ...] = ()  # [Nms/rad] per joint, log-uniform
    density: tuple[float, ...] = ()  # [kg/m^3], log-uniform
    rest_curvature: tuple[float, ...] = ()  # [1/m], uniform (the pre-bend); planar model only
    gravity: tuple[float, ...] = ()  # [m/s^2], uniform; spatial model only
    clamp_height: tuple[float, ...] = ()  # [m], uniform; spatial model only

    @property
    def enabled(self) -> bool:
        return any(getattr(self, k) for k in RANDOMIZE_KEYS)

    def drawn(self) -> list[str]:
        """The keys with a range, in draw order."""
        return [k for k in RANDOMIZE_KEYS if getattr(self, k)]

    def validate(self, sim: "SimConfig", ds: "DatasetConfig", p: str = "dataset.randomize") -> None:
        """Each range ordered and physical, the model's, and both its ends (with the
        ``sim`` value for every other key) a valid config: the draws lie between them."""
        if not self.enabled:
            return
        if sim.robot != "none":
            _fail(f"{p}.{self.drawn()[0]}", list(getattr(self, self.drawn()[0])),
                  f"domain randomization runs without an arm (sim.robot={sim.robot})")
        if sim.backend == "mjx" or (sim.backend == "jax" and sim.model != "planar"):
            _fail(f"{p}.{self.drawn()[0]}", list(getattr(self, self.drawn()[0])),
                  f"sim.backend={sim.backend} with sim.model={sim.model} takes one cable per "
                  "call: use sim.backend=mujoco (or jax with sim.model=planar)")
        for k in self.drawn():
            r = getattr(self, k)
            key = f"{p}.{k}"
            _, log, models = RANDOMIZE_KEYS[k]
            _range(key, r)
            if log and not r[0] > 0:
                _fail(key, list(r), "must be > 0 (drawn log-uniformly)")
            if k == "shear_ratio" and not r[0] > 0:
                _fail(key, list(r), "must be > 0 (G = shear_ratio * E)")
            if k == "gravity" and r[0] < 0:
                _fail(key, list(r), "must be >= 0 [m/s^2] (gravity pulls along -z)")
            if sim.model not in models and r != (0.0, 0.0):
                _fail(key, list(r), f"acts only in sim.model={' or '.join(models)} "
                      f"(sim.model={sim.model})")
            ends = sorted(set(r) | ({0.0} if k == "clamp_height" and r[0] < 0 < r[1] else set()))
            for v in ends:
                at = randomized_sim(sim, {k: v})
                try:
                    at.validate()
                    dataclasses.replace(ds, randomize=RandomizeConfig()).validate(at)
                except ConfigError as e:
                    _fail(key, list(r), f"at {v:g}: {e}")


def randomized_sim(sim: "SimConfig", values: Mapping[str, float]) -> "SimConfig":
    """``sim`` with the drawn ``values`` (``dataset.randomize`` keys -> values) applied:
    the config a trajectory with these draws is simulated with. The radius is applied
    before the bending stiffness (E = EI / (pi r^4 / 4)), G follows E by ``shear_ratio`` or
    by ``sim``'s own G / E."""
    c = sim.cable
    values = {k: float(v) for k, v in values.items()}  # numpy scalars' repr is not MJCF's
    radius = values.get("radius", c.radius)
    E = c.youngs_modulus
    if "bending_stiffness" in values:
        E = values["bending_stiffness"] / (math.pi * radius**4 / 4.0)
    ratio = values.get("shear_ratio", c.shear_modulus / c.youngs_modulus)
    cable = {}
    if "radius" in values:
        cable["radius"] = radius
    if "bending_stiffness" in values:
        cable["youngs_modulus"] = E
    if "bending_stiffness" in values or "shear_ratio" in values:
        cable["shear_modulus"] = ratio * E
    for k in ("damping", "density", "rest_curvature"):
        if k in values:
            cable[k] = values[k]
    top = {k: values[k] for k in ("gravity", "clamp_height") if k in values}
    return dataclasses.replace(sim, cable=dataclasses.replace(c, **cable), **top)


def cable_values(sim: "SimConfig", names=None) -> dict:
    """The inverse of ``randomized_sim``: the ``dataset.randomize`` keys' values of the
    cable and scene ``sim`` (``names``: those keys, default all, in ``RANDOMIZE_KEYS``
    order): radius, EI = E pi r^4 / 4, G / E, damping, density, rest curvature, gravity,
    clamp height. ``randomized_sim(sim, cable_values(sim2))`` carries ``sim2``'s values of
    them onto ``sim`` (to rounding: E and G come back through EI and G / E)."""
    c = sim.cable
    every = {"radius": c.radius,
             "bending_stiffness": c.youngs_modulus * math.pi * c.radius**4 / 4.0,
             "shear_ratio": c.shear_modulus / c.youngs_modulus, "damping": c.damping,
             "density": c.density, "rest_curvature": c.rest_curvature,
             "gravity": sim.gravity, "clamp_height": sim.clamp_height}
    names = list(RANDOMIZE_KEYS) if names is None else list(names)
    unknown = [k for k in names if k not in every]
    if unknown:
        raise ValueError(f"cable_values: unknown keys {unknown} (known: {list(RANDOMIZE_KEYS)})")
    return {k: float(every[k]) for k in names}


@dataclass(frozen=True)
class DatasetConfig:
    name: str = "paper"
    n_trajectories: int = 10_000
    seed: int = 0
    duration: float = 5.0  # [s] per trajectory
    record_every: int = 20  # physics steps per recorded sample (20 ms = 50 Hz)
    shard_size: int = 500  # trajectory ids per shard
    protocol: str = "target"
    n_waypoints: int = 1  # "waypoints" protocol: random poses visited in turn
    move_time: float = 2.0  # [s] per minimum-jerk segment; the TCP then holds
    x_range: tuple[float, ...] = (0.05, 0.35)
    y_range: tuple[float, ...] = (-0.2, 0.2)
    z_range: tuple[float, ...] = (0.15, 0.15)
    psi_range: tuple[float, ...] = (-1.0, 1.0)
    reach_margin: float = 0.99  # targets must stay within this fraction of the reach
    max_grip_error: float = 0.005  # [m] reject if the gripped capsule leaves the TCP
    max_speed: float = 5.0  # [m/s] reject if any capsule moves faster
    # "tracking" protocol only: the TCP follows each waypoint, held for move_time, through
    # the controller's tracking law with these constants (see dlo_jax/sim/tcp_path.py)
    track_time_constant: float = 0.1  # [s]
    track_max_speed: float = 0.4  # [m/s]
    track_max_angular_speed: float = 1.5  # [rad/s]
    representation: RepresentationConfig = field(default_factory=RepresentationConfig)
    randomize: RandomizeConfig = field(default_factory=RandomizeConfig)
    cache_dir: str = "~/.cache/dlo_jax"

    def validate(self, sim: SimConfig, p: str = "dataset") -> None:
        for k in ("n_trajectories", "record_every", "shard_size", "n_waypoints"):
            if getattr(self, k) < 1:
                _fail(f"{p}.{k}", getattr(self, k), "must be an integer >= 1")
        check_seed(f"{p}.seed", self.seed)
        if self.shard_size > self.n_trajectories:
            # a shard is simulated whole (its ids are fixed): the rest would be thrown away
            _fail(f"{p}.shard_size", self.shard_size,
                  f"larger than dataset.n_trajectories={self.n_trajectories}: the whole shard "
                  "would be simulated for them; use shard_size <= n_trajectories")
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            _fail(f"{p}.name", self.name, "must be letters, digits, '_', '-', '.' (not "
                  "starting with '.'): it names a directory inside dataset.cache_dir")
        if not self.cache_dir.strip():
            _fail(f"{p}.cache_dir", self.cache_dir,
                  "must not be empty (it would cache into the working directory)")
        for k in ("duration", "move_time", "max_grip_error", "max_speed", "track_time_constant",
                  "track_max_speed", "track_max_angular_speed"):
            _positive(f"{p}.{k}", getattr(self, k))
        if self.protocol not in PROTOCOLS:
            _fail(f"{p}.protocol", self.protocol, f"allowed: {', '.join(PROTOCOLS)}")
        if self.protocol == "target" and self.n_waypoints != 1:
            _fail(f"{p}.n_waypoints", self.n_waypoints, "protocol 'target' has exactly 1")
        if self.n_waypoints * self.move_time > self.duration + 1e-9:
            _fail(f"{p}.move_time", self.move_time,
                  f"n_waypoints * move_time exceeds duration ({self.duration:g} s)")
        n_steps = self.duration / sim.timestep
        if abs(n_steps - round(n_steps)) > 1e-6:
            _fail(f"{p}.duration", self.duration, f"must be a multiple of sim.timestep={sim.timestep}")
        if round(n_steps) % self.record_every:
            _fail(f"{p}.record_every", self.record_every,
                  f"must divide the {round(n_steps)} steps of one trajectory")
        _range(f"{p}.x_range", self.x_range)
        _range(f"{p}.y_range", self.y_range)
        _range(f"{p}.psi_range", self.psi_range, -math.pi, math.pi)
        _range(f"{p}.z_range", self.z_range)
        if sim.model == "planar" and not (self.z_range[0] == self.z_range[1] == sim.tcp_height):
            _fail(f"{p}.z_range", list(self.z_range),
                  f"sim.model=planar keeps the TCP at sim.tcp_height={sim.tcp_height}; "
                  "use sim.model=spatial for out-of-plane motion")
        if not 0 < self.reach_margin <= 1:
            _fail(f"{p}.reach_margin", self.reach_margin, "must be in (0, 1]")
        # Overstretch: the farthest corner of the box from the clamp's vertex.
        dx, dy = max(((sim.clamp_vertex_x - x, y) for x in self.x_range for y in self.y_range),
                     key=lambda c: math.hypot(*c))
        dz = max(abs(z - sim.clamp_vertex[1]) for z in self.z_range)
        far = math.hypot(dx, dy, dz)
        if far > self.reach_margin * sim.reach:
            key = "x_range" if abs(dx) >= abs(dy) else "y_range"
            _fail(f"{p}.{key}", list(getattr(self, key)),
                  f"a target {far:.3f} m from the clamp would overstretch the cable "
                  f"(reach {sim.reach:.3f} m x reach_margin {self.reach_margin})")
        self.representation.validate(sim.cable.n_capsules, f"{p}.representation")
        self.randomize.validate(sim, self, f"{p}.randomize")
        if sim.robot != "none":
            pk = panda_kinematics
            for k, box in (("x_range", pk.BOX_X), ("y_range", pk.BOX_Y), ("z_range", pk.BOX_Z),
                           ("psi_range", pk.BOX_PSI)):
                r = getattr(self, k)
                if r[0] < box[0] - 1e-12 or r[1] > box[1] + 1e-12:
                    _fail(f"{p}.{k}", list(r), f"with sim.robot={sim.robot} targets must lie in "
                          f"the box the arm's reach is checked over: {list(box)}")

    @classmethod
    def from_dict(cls, d: Mapping | None, sim: SimConfig, prefix: str = "dataset"):
        cfg = _from_dict(cls, d, prefix)
        cfg.validate(sim, prefix)
        return cfg


def n_physics_steps(ds: DatasetConfig, sim: SimConfig) -> int:
    return int(round(ds.duration / sim.timestep))


def n_samples(ds: DatasetConfig, sim: SimConfig) -> int:
    """Recorded samples per trajectory, the initial state included."""
    return n_physics_steps(ds, sim) // ds.record_every + 1


# --------------------------------------------------------------------------- model


MODEL_KINDS = ("bilstm", "mlp")


MAX_HIDDEN, MAX_LAYERS = 1 << 24, 1 << 20  # sanity; memory is the preflight's estimate


@dataclass(frozen=True)
class ModelConfig:
    """The dynamics network; the paper's best: 3 biLSTM layers, 256 units per direction."""

    kind: str = "bilstm"
    hidden: int = 256
    layers: int = 3
    # the cable parameters the model is told (``dataset.randomize`` keys, docs/model.md,
    # "Conditioned on the cable"): each becomes one more input feature of every node;
    # empty: the paper's unconditioned model
    condition: tuple[str, ...] = ()

    def __post_init__(self):  # from JSON (config.json, a card) the names come as a list
        object.__setattr__(self, "condition", tuple(self.condition))

    def validate(self, p: str = "model") -> None:
        if self.kind not in MODEL_KINDS:
            _fail(f"{p}.kind", self.kind, f"allowed: {', '.join(MODEL_KINDS)}")
        for k, hi in (("hidden", MAX_HIDDEN), ("layers", MAX_LAYERS)):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= hi:
                _fail(f"{p}.{k}", v, f"must be an integer in [1, {hi}]")
        for k in self.condition:
            if k not in RANDOMIZE_KEYS:
                _fail(f"{p}.condition", list(self.condition),
                      f"{k!r} is not a cable parameter (known: {', '.join(RANDOMIZE_KEYS)})")
        if len(set(self.condition)) != len(self.condition):
            dup = next(k for k in self.condition if self.condition.count(k) > 1)
            _fail(f"{p}.condition", list(self.condition), f"{dup!r} is named twice")

    def check_against_sim(self, sim: "SimConfig", p: str = "model") -> None:
        """Cross-field rules: every conditioning key acts in ``sim.model`` (the others are
        constant for every cable of that model: a feature that tells nothing), and a key
        whose feature is its log (drawn log-uniformly) is > 0 for ``sim``'s cable."""
        for k in self.condition:
            key, log, models = RANDOMIZE_KEYS[k]
            if sim.model not in models:
                _fail(f"{p}.condition", list(self.condition),
                      f"{k!r} acts only in sim.model={' or '.join(models)} "
                      f"(sim.model={sim.model})")
            v = cable_values(sim, [k])[k]
            if log and not v > 0:
                _fail(f"sim.{key}", v, f"{p}.condition={list(self.condition)} takes the log "
                      f"of {k!r}: it must be > 0")

    @classmethod
    def from_dict(cls, d, prefix: str = "model"):
        cfg = _from_dict(cls, d, prefix)
        cfg.validate(prefix)
        return cfg


@dataclass(frozen=True)
class TrainConfig:
    """AdamW on the MSE of normalised next-step velocities; split 80/20 by trajectory."""

    epochs: int = 50
    batch_size: int = 128
    lr: float = 1e-4
    weight_decay: float = 1e-7
    val_fraction: float = 0.2
    seed: int = 0
    rollout_steps: int = 1  # k > 1: loss over k-step open-loop rollouts
    steps_per_call: int = 200  # minibatches per jitted call (one lax.scan)
    max_val_samples: int = 100_000
    eval_rollouts: int = 100
    eval_horizon: int = 150
    # start from another model's weights and normalisation (fine-tuning): null (fresh),
    # "pretrained" (the shipped dlo_jax/pretrained/bilstm_paper) or a checkpoint directory
    init_from: typing.Optional[str] = None
    # the arithmetic of the training step's network (weights, optimizer and validation
    # stay float32): "bfloat16" trains faster on a GPU, with larger 50-150-step errors
    # (benchmarks/RESULTS.md, Dynamics model), so float32 is the default
    compute_dtype: str = "float32"

    def validate(self, p: str = "train") -> None:
        for k in ("epochs", "batch_size", "rollout_steps", "steps_per_call",
                  "max_val_samples", "eval_rollouts", "eval_horizon"):
            if getattr(self, k) < 1:
                _fail(f"{p}.{k}", getattr(self, k), "must be an integer >= 1")
        check_seed(f"{p}.seed", self.seed)
        _positive(f"{p}.lr", self.lr)
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            _fail(f"{p}.weight_decay", self.weight_decay, "must be a finite number >= 0")
        if not 0 < self.val_fraction < 1:
            _fail(f"{p}.val_fraction", self.val_fraction, "must be in (0, 1)")
        if self.init_from is not None and not isinstance(self.init_from, str):
            _fail(f"{p}.init_from", self.init_from, "null, 'pretrained' or a checkpoint directory")
        if self.compute_dtype not in MODEL_DTYPES:
            _fail(f"{p}.compute_dtype", self.compute_dtype, f"allowed: {', '.join(MODEL_DTYPES)}")

    @classmethod
    def from_dict(cls, d, prefix: str = "train"):
        cfg = _from_dict(cls, d, prefix)
        cfg.validate(prefix)
        return cfg


# ---------------------------------------------------------------------- controller


WARM_STARTS = ("zero", "hold")
TEMPERATURES = ("fixed", "adaptive")
TCP_LAWS = ("ideal", "panda")
PANDA_LAW_INPUTS = (0.1, 0.4, 1.5)  # the ideal law's constants the arm's fit is for
MODEL_DTYPES = ("float32", "bfloat16")


MAX_CONTROL_DT = 10.0  # [s] a control interval
MAX_TRIAL_S = 3600.0  # [s] a closed-loop trial


@dataclass(frozen=True)
class ControllerConfig:
    """MPPI over TCP target poses u = (x, y, z, psi); see ``dlo_jax/control/mppi.py``.

    Defaults are the paper's simulation preset (Table "MPPI parameters in simulation").
    """

    name: str = "paper_sim"
    n_samples: int = 20  # K
    horizon: int = 5  # H control steps
    dt: float = 0.2  # [s] control interval; a multiple of the model's sample interval
    temperature: float = 0.002  # lambda
    # adaptive: lambda = adaptive_scale * (mean cost - min cost) each step
    temperature_mode: str = "fixed"
    adaptive_scale: float = 0.1
    noise_std: tuple[float, ...] = (0.5, 0.5, 0.0, 3.0)  # sigma per (x, y, z, psi)
    noise_beta: float = 1.0  # 1/f^beta: 1 pink, 0 white
    noise_window: int = 256  # control steps per noise buffer (consumed across calls)
    q: tuple[float, ...] = (150.0,)  # shape weight per node (one value = every node)
    r: tuple[float, ...] = (5.0,)  # control weight per action dim (one value = all)
    terminal_weight: float = 1.0  # the last horizon step's shape cost counts this often
    warm_start: str = "zero"  # last entry after the shift: zero (paper) or hold
    nominal_sample: bool = False  # sample 0 is the current plan without noise (the paper: no)
    # Regulation (docs/mppi.md, "Arrive and hold"; all off in the paper's presets):
    n_iterations: int = 1  # MPPI updates per control step, each sampling afresh
    # sigma times clip(e / noise_anneal_err, noise_min_scale, 1), e the observed max node
    # error [m]; 0: off
    noise_anneal_err: float = 0.0
    noise_min_scale: float = 0.1
    # hold mode: latched once e <= hold_enter [m] until e > hold_exit [m], sigma times
    # hold_noise_scale while latched; hold_enter 0: off
    hold_enter: float = 0.0
    hold_exit: float = 0.0
    hold_noise_scale: float = 0.1
    hold_max_speed: float = 0.0  # [m/s] enter hold mode only with every node slower; 0: any
    hold_reset_plan: bool = True  # entering hold mode, the plan becomes the TCP's pose
    # entering hold mode, the plan becomes a ramp from the TCP's pose to the equilibrium
    # pose (pose_prior_weight > 0): the hold walks the TCP to where the shape stays
    hold_to_ref: bool = False
    # [s] the horizon's last state costs its node and TCP velocities as the shape error
    # they would make in this time (an arrival at rest); 0: off
    terminal_velocity_time: float = 0.0
    # the quasi-static look-ahead: each sample's last state is rolled on settle_steps model
    # steps with the TCP held at its last action, and that settled shape's C_S counts
    # settle_weight times (a plan is judged by the shape it leaves, not only the one it
    # passes); 0: off
    settle_steps: int = 0
    settle_weight: float = 1.0
    # the quasi-static outer loop (control/equilibrium.py): each plan's last pose costs
    # 1/2 w (|dxy|^2 + (lever dpsi)^2) from the pose whose equilibrium is the target, as
    # the learned model finds it once per episode (planar only); 0: off
    pose_prior_weight: float = 0.0
    pose_prior_lever: float = 0.1  # [m]
    # Workspace of the paper's data, in our frame (paper: x in [-0.2, 0.2] and
    # y in [0, 0.35] with its axes swapped).
    x_bounds: tuple[float, ...] = (0.0, 0.35)
    y_bounds: tuple[float, ...] = (-0.2, 0.2)
    psi_bounds: tuple[float, ...] = (-1.0, 1.0)
    # [m] absolute TCP z the actions may take (sim.model=spatial only); empty: z stays at
    # sim.tcp_height, as in the paper's planar simulation
    z_bounds: tuple[float, ...] = ()
    # Low-level TCP tracking law (plant and prediction alike): per model interval the
    # TCP moves with velocity (u - x) / time_constant, limited to these speeds.
    time_constant: float = 0.1  # [s]
    max_speed: float = 0.4  # [m/s] linear, about the data's fastest minimum-jerk move
    max_angular_speed: float = 1.5  # [rad/s]
    # the prediction's TCP law: ideal (the law above, what the plant's TCP follows) or
    # panda: fitted to the arm's measured TCP (sim/tracking.py PANDA_FIT, docs/robot.md)
    tcp_law: str = "ideal"
    # arithmetic of the K x H model rollouts (weights stay float32): bfloat16 halves
    # their memory traffic on a GPU; on a CPU it is emulated and slower
    model_dtype: str = "float32"
    seed: int = 0  # the MPPI noise: trial i draws from split(PRNGKey(seed), n_trials)[i]

    def validate(self, p: str = "controller") -> None:
        for k in ("n_samples", "horizon", "noise_window", "n_iterations"):
            if getattr(self, k) < 1:
                _fail(f"{p}.{k}", getattr(self, k), "must be an integer >= 1")
        if not (isinstance(self.settle_steps, int) and 0 <= self.settle_steps <= 10_000):
            _fail(f"{p}.settle_steps", self.settle_steps, "must be an integer in [0, 10000]")
        for k in ("noise_anneal_err", "hold_enter", "hold_exit", "hold_max_speed",
                  "terminal_velocity_time", "settle_weight", "pose_prior_weight",
                  "pose_prior_lever"):
            v = getattr(self, k)
            if not (is_number(v) and math.isfinite(v) and v >= 0):
                _fail(f"{p}.{k}", v, "must be a finite number >= 0 (0: off)")
        for k in ("noise_min_scale", "hold_noise_scale"):
            v = getattr(self, k)
            if not (is_number(v) and math.isfinite(v) and 0 < v <= 1):
                _fail(f"{p}.{k}", v, "must be a factor in (0, 1]")
        if self.hold_enter > 0 and self.hold_exit < self.hold_enter:
            _fail(f"{p}.hold_exit", self.hold_exit,
                  f"must be >= controller.hold_enter={self.hold_enter} (the hysteresis)")
        for k in ("dt", "temperature", "adaptive_scale", "time_constant", "max_speed",
                  "max_angular_speed", "terminal_weight"):
            _positive(f"{p}.{k}", getattr(self, k))
        if self.dt > MAX_CONTROL_DT:  # each control step rolls dt / model step steps out
            _fail(f"{p}.dt", self.dt, f"must be at most {MAX_CONTROL_DT:g} s (a control "
                  "interval; the cable settles within seconds)")
        check_seed(f"{p}.seed", self.seed)
        if self.temperature_mode not in TEMPERATURES:
            _fail(f"{p}.temperature_mode", self.temperature_mode,
                  f"allowed: {', '.join(TEMPERATURES)}")
        if self.tcp_law not in TCP_LAWS:
            _fail(f"{p}.tcp_law", self.tcp_law, f"allowed: {', '.join(TCP_LAWS)}")
        if self.tcp_law == "panda" and (self.time_constant, self.max_speed,
                                        self.max_angular_speed) != PANDA_LAW_INPUTS:
            # the fit is the arm's response to the mocap path these constants make
            _fail(f"{p}.tcp_law", self.tcp_law,
                  "the Panda's law was fitted with controller.time_constant, max_speed, "
                  f"max_angular_speed = {PANDA_LAW_INPUTS}: keep them")
        if self.warm_start not in WARM_STARTS:
            _fail(f"{p}.warm_start", self.warm_start, f"allowed: {', '.join(WARM_STARTS)}")
        for k in ("nominal_sample", "hold_reset_plan", "hold_to_ref"):
            if not isinstance(getattr(self, k), bool):
                _fail(f"{p}.{k}", getattr(self, k), "must be true or false")
        if self.hold_to_ref and not (self.pose_prior_weight > 0 and self.hold_enter > 0):
            _fail(f"{p}.hold_to_ref", self.hold_to_ref,
                  "needs the hold mode and the equilibrium pose (controller.hold_enter > 0 "
                  "and controller.pose_prior_weight > 0)")
        if self.model_dtype not in MODEL_DTYPES:
            _fail(f"{p}.model_dtype", self.model_dtype, f"allowed: {', '.join(MODEL_DTYPES)}")
        if len(self.noise_std) != 4 or not all(is_number(s) and math.isfinite(s) and 0 <= s <= 1e3
                                               for s in self.noise_std):
            _fail(f"{p}.noise_std", list(self.noise_std),
                  "must be 4 finite numbers in [0, 1000] for (x, y, z, psi)")
        if not (is_number(self.noise_beta) and 0 <= self.noise_beta <= 3):
            _fail(f"{p}.noise_beta", self.noise_beta, "must be in [0, 3] (0 white, 1 pink)")
        if self.noise_window < self.horizon:
            _fail(f"{p}.noise_window", self.noise_window,
                  f"must be >= controller.horizon={self.horizon}")
        for k, n in (("q", None), ("r", 4)):
            v = getattr(self, k)
            if len(v) < 1 or not all(is_number(x) and math.isfinite(x) and 0 <= x <= F32_MAX
                                     for x in v):
                _fail(f"{p}.{k}", list(v), f"must be finite weights >= 0 (<= {F32_MAX:.4g}: "
                      "float32's largest)")
            if n is not None and len(v) not in (1, n):
                _fail(f"{p}.{k}", list(v), f"one weight or {n} (x, y, z, psi)")
        _range(f"{p}.x_bounds", self.x_bounds)
        _range(f"{p}.y_bounds", self.y_bounds)
        _range(f"{p}.psi_bounds", self.psi_bounds, -math.pi, math.pi)
        if self.z_bounds:
            _range(f"{p}.z_bounds", self.z_bounds)

    def check_against_sim(self, sim: "SimConfig", p: str = "controller") -> None:
        """Cross-field rules against the scene: z actions need the spatial model, the
        equilibrium pose search the planar one."""
        if self.pose_prior_weight > 0 and sim.model != "planar":
            _fail(f"{p}.pose_prior_weight", self.pose_prior_weight,
                  "the equilibrium pose search is planar: use 0 with sim.model=spatial")
        if self.z_bounds and sim.model != "spatial":
            _fail(f"{p}.z_bounds", list(self.z_bounds),
                  "the planar model keeps the TCP at sim.tcp_height: use [] or sim.model=spatial")
        if self.z_bounds and self.z_bounds[0] < self.z_bounds[1] and self.noise_std[2] == 0:
            _fail(f"{p}.noise_std", list(self.noise_std), "its z entry is 0, so MPPI never "
                  f"samples the z range controller.z_bounds={list(self.z_bounds)}")

    def check_against(self, sample_dt: float, n_nodes: int, p: str = "controller") -> None:
        """Cross-field rules against the model: dt a multiple of its step, one q per node."""
        ratio = self.dt / sample_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            _fail(f"{p}.dt", self.dt, f"must be a multiple of the model step {sample_dt:g} s")
        if len(self.q) not in (1, n_nodes):
            _fail(f"{p}.q", list(self.q), f"one weight or one per node ({n_nodes})")

    @classmethod
    def from_dict(cls, d, prefix: str = "controller"):
        cfg = _from_dict(cls, d, prefix)
        cfg.validate(prefix)
        return cfg


OBSERVATION_KINDS = ("exact", "markers", "markerless")
MAX_FRAMES_PER_STEP = 20  # each frame is simulated, observed and filtered
INTERPOLATIONS = ("cubic", "linear")


@dataclass(frozen=True)
class ObservationConfig:
    """How the controller sees the cable in closed-loop trials (``eval.observation``); see
    ``dlo_jax/eval/observe.py`` and docs/observation.md.

    ``exact`` (default): the model's nodes as simulated, every control step (the paper's
    simulation). ``markers``: ``n_markers`` markers evenly spaced along the cable, seen by
    a camera at ``fps`` (the paper's lab: 9 markers, 40 fps) with Gaussian noise, latency
    and dropouts; ``markerless``: a noisy detected polyline (a FastDLO-like detector)
    resampled by arc length to ``n_markers`` virtual markers. A state estimator turns
    either into the model's node state; success is always judged on the true cable.
    """

    kind: str = "exact"
    n_markers: int = 9
    fps: float = 40.0  # [1/s] camera frame rate
    noise_std: float = 0.002  # [m] per coordinate of a marker (markerless: of a detected point)
    latency_frames: int = 1  # frames between capture and the estimator seeing it
    # probability that a marker is not seen in a frame (independent per marker and
    # frame); the estimator keeps its last seen position
    dropout: float = 0.0
    interpolation: str = "cubic"  # nodes from the markers along the arc: cubic | linear
    # alpha-beta filter per frame on the TCP-relative node positions (velocities from it)
    filter_alpha: float = 0.5
    filter_beta: float = 0.1
    # false: the estimate is held between frames (the last delivered frame, its age
    # ignored); true: extrapolated to the present with the filter's velocity
    predict: bool = False
    n_dense: int = 50  # markerless: points of the detected polyline
    end_offset: float = 0.01  # [m] markerless: each end of the detection falls short by U(0, this)
    seed: int = 0

    def validate(self, span: float, p: str = "eval.observation") -> None:
        """``span``: the cable's length from the gripped to the clamped capsule centre."""
        if self.kind not in OBSERVATION_KINDS:
            _fail(f"{p}.kind", self.kind, f"allowed: {', '.join(OBSERVATION_KINDS)}")
        if self.interpolation not in INTERPOLATIONS:
            _fail(f"{p}.interpolation", self.interpolation,
                  f"allowed: {', '.join(INTERPOLATIONS)}")
        if self.n_markers < 1:
            _fail(f"{p}.n_markers", self.n_markers, "must be an integer >= 1")
        _positive(f"{p}.fps", self.fps)
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0):
            _fail(f"{p}.noise_std", self.noise_std, "must be a finite number >= 0 [m]")
        if self.latency_frames < 0:
            _fail(f"{p}.latency_frames", self.latency_frames, "must be an integer >= 0")
        if not (is_number(self.dropout) and 0 <= self.dropout < 1):
            _fail(f"{p}.dropout", self.dropout, "must be in [0, 1): a probability per marker "
                  "and frame (1 would never see the cable)")
        if not (math.isfinite(self.filter_alpha) and 0 < self.filter_alpha <= 1):
            _fail(f"{p}.filter_alpha", self.filter_alpha, "must be in (0, 1]")
        if not (math.isfinite(self.filter_beta) and 0 < self.filter_beta < 4 - 2 * self.filter_alpha):
            _fail(f"{p}.filter_beta", self.filter_beta,
                  f"must be in (0, 4 - 2 filter_alpha) = (0, {4 - 2 * self.filter_alpha:g}): "
                  "outside, the alpha-beta filter is unstable")
        if self.n_dense < 2:
            _fail(f"{p}.n_dense", self.n_dense, "must be an integer >= 2")
        if not (math.isfinite(self.end_offset) and 0 <= self.end_offset < span / 4):
            _fail(f"{p}.end_offset", self.end_offset,
                  f"must be in [0, {span / 4:.3f}) m (a quarter of the cable's {span:.3f} m)")

    def check_against(self, sample_dt: float, p: str = "eval.observation") -> None:
        """Cross-field rules against the model step (see ``frame_ratio``): at most
        ``MAX_FRAMES_PER_STEP`` camera frames in one model step."""
        if self.kind == "exact":  # no camera
            return
        if self.fps * sample_dt > MAX_FRAMES_PER_STEP:
            _fail(f"{p}.fps", self.fps, f"{self.fps * sample_dt:g} frames per model step of "
                  f"{sample_dt:g} s: at most {MAX_FRAMES_PER_STEP} (a camera at "
                  f"{MAX_FRAMES_PER_STEP / sample_dt:g} fps)")
        frame_ratio(self.fps, sample_dt, f"{p}.fps")


def frame_ratio(fps: float, sample_dt: float, key: str = "eval.observation.fps"):
    """(p, q) with fps * sample_dt = p / q exactly (small integers), so the camera's frames
    can be placed in the model's intervals in integer arithmetic (eval/observe.py)."""
    x = fps * sample_dt
    r = Fraction(x).limit_denominator(1000)
    if abs(float(r) - x) > 1e-9 * max(1.0, x):
        _fail(key, fps, f"fps x the model step {sample_dt:g} s must be a ratio of small "
              "integers (e.g. 40 fps x 0.02 s = 4/5)")
    return r.numerator, r.denominator


CONTROLLER_PRESETS_DIR = Path(__file__).resolve().parent / "conf" / "controller"


def controller_presets() -> list[str]:
    """The preset names shipped in ``dlo_jax/conf/controller/`` (paper_sim, paper_exp, ...)."""
    return sorted(p.stem for p in CONTROLLER_PRESETS_DIR.glob("*.yaml"))


def _preset_dict(name: str, seen: tuple = ()) -> dict:
    """``NAME.yaml`` as Hydra composes a config group option: the presets named in its
    ``defaults`` first (in order, recursively), then its own keys (``_self_`` last)."""
    p = CONTROLLER_PRESETS_DIR / f"{name}.yaml"
    if not p.is_file():
        raise ConfigError(f"controller={name!r}: no such preset (shipped: "
                          f"{', '.join(controller_presets())})")
    if name in seen:
        raise ConfigError(f"controller={name!r}: its defaults loop back to it ({list(seen)})")
    own = yaml.safe_load(p.read_text()) or {}
    out: dict = {}
    for base in own.pop("defaults", []):
        if base == "_self_":
            continue
        if not isinstance(base, str):
            raise ConfigError(f"controller={name!r}: defaults entry {base!r}: only names of "
                              "other controller presets are supported")
        out.update(_preset_dict(base, seen + (name,)))
    return {**out, **own}


def controller_preset(name: str) -> "ControllerConfig":
    """A shipped controller preset as a validated ``ControllerConfig``, without Hydra."""
    return ControllerConfig.from_dict(_preset_dict(name))


# u_shape, random_goals: the paper's simulation; against_prebend, wrong_start,
# large_deformation: the failure modes its lab names (env/targets.py, docs/lab_scenarios.md)
TASKS = ("u_shape", "random_goals", "against_prebend", "wrong_start", "large_deformation")
FAILURE_TASKS = ("against_prebend", "wrong_start", "large_deformation")
# the paper's lab scenarios (section 5): a lab run tables its figures against theirs
SCENARIOS = ("none", "lab_2d_cable", "lab_3d_platform", "lab_wire")
MODEL_SOURCES = ("auto", "train", "pretrained")
CPU_MODELS = ("mlp", "same")


@dataclass(frozen=True)
class EvalConfig:
    """Closed-loop trials: the simulator is the plant, the learned model plans."""

    task: str = "u_shape"
    n_trials: int = 100
    n_trials_cpu: int = 2  # trials when JAX has no GPU (0 = n_trials); the output says so
    max_time: float = 30.0  # [s] a trial fails if not within tolerance by then
    success_tol: float = 0.02  # [m] every tracked node within this of its target
    # a trial within tolerance this long (or diverged) is not simulated further (held
    # success is judged up to there): the C plant stops a batch once all have; the jax
    # plant stops each trial and shrinks its batch (closed_loop._chunked); >= max_time: never
    early_stop_hold_s: float = 10.0
    # U target = the equilibrium the cable settles in when the TCP moves (as in the data)
    # to this pose (x, y, psi) and holds; see dlo_jax/env/targets.py. sim.model=spatial:
    # also (x, y, z, psi), the settled 3D shape under gravity (targets.spatial_equilibrium)
    u_shape_pose: tuple[float, ...] = (0.3, 0.0, 1.0)
    # wrong_start: the trial starts from the settled equilibrium under this TCP pose (x,
    # y, psi) or its mirror (y, psi -> -y, -psi), whichever bulges away from the U target
    start_pose: tuple[float, ...] = (0.15, 0.0, -0.5)
    # large_deformation: the target is the equilibrium under this pose; it must move some
    # node farther from the straight start than the U does
    large_deformation_pose: tuple[float, ...] = (0.35, 0.15, 1.0)
    # none, or the paper's lab scenario this run simulates: the control stage then writes
    # lab_table.md (its figures against the paper's lab numbers) beside control.json
    scenario: str = "none"
    goal_seed: int = 1  # random_goals: held-out trajectory ids drawn from this seed
    batch: int = 1000  # trials per compiled call
    model: str = "auto"  # auto: train on a GPU, the shipped model on a CPU
    # which shipped model auto runs without a GPU: mlp (the shipped MLP of this dataset and
    # cable where one ships) or same (the configured model's, e.g. the biLSTM)
    cpu_model: str = "mlp"
    render: bool = True
    render_trials: int = 2
    # (no seed: controller.seed seeds the MPPI noise of the trials)
    observation: ObservationConfig = field(default_factory=ObservationConfig)

    def validate(self, sim: SimConfig, p: str = "eval") -> None:
        if self.task not in TASKS:
            _fail(f"{p}.task", self.task, f"allowed: {', '.join(TASKS)}")
        if self.task in FAILURE_TASKS and sim.model != "planar":
            _fail(f"{p}.task", self.task, "the failure-mode tasks are planar (their starts "
                  "and targets are hinge-chain equilibria): use sim.model=planar")
        if self.task == "against_prebend" and not sim.cable.rest_curvature:
            _fail(f"{p}.task", self.task, "needs a pre-bent cable (sim.cable.rest_curvature "
                  "!= 0, e.g. sim/cable=lab_wire): a straight one has no pre-bend to oppose")
        if self.scenario not in SCENARIOS:
            _fail(f"{p}.scenario", self.scenario, f"allowed: {', '.join(SCENARIOS)}")
        if self.scenario != "none" and (self.scenario == "lab_3d_platform") != (
                sim.model == "spatial"):  # its paper figures are those of another scene
            _fail(f"{p}.scenario", self.scenario, f"does not match sim.model={sim.model} "
                  "(lab_3d_platform is the spatial scene, the others planar)")
        if self.model not in MODEL_SOURCES:
            _fail(f"{p}.model", self.model, f"allowed: {', '.join(MODEL_SOURCES)}")
        if self.cpu_model not in CPU_MODELS:
            _fail(f"{p}.cpu_model", self.cpu_model, f"allowed: {', '.join(CPU_MODELS)}")
        for k in ("n_trials", "batch"):
            if getattr(self, k) < 1:
                _fail(f"{p}.{k}", getattr(self, k), "must be an integer >= 1")
        check_seed(f"{p}.goal_seed", self.goal_seed)
        if self.n_trials_cpu < 0:
            _fail(f"{p}.n_trials_cpu", self.n_trials_cpu, "must be >= 0 (0 = n_trials)")
        if self.render_trials < 0:
            _fail(f"{p}.render_trials", self.render_trials, "must be >= 0")
        for k in ("max_time", "success_tol"):
            _positive(f"{p}.{k}", getattr(self, k))
        if self.max_time > MAX_TRIAL_S:  # every trial is simulated to its end
            _fail(f"{p}.max_time", self.max_time, f"must be at most {MAX_TRIAL_S:g} s a trial")
        if not (math.isfinite(self.early_stop_hold_s) and self.early_stop_hold_s >= 0):
            _fail(f"{p}.early_stop_hold_s", self.early_stop_hold_s, "must be a finite number >= 0")
        n_pose = (3, 4) if sim.model == "spatial" else (3,)
        if len(self.u_shape_pose) not in n_pose or not all(is_number(v) and math.isfinite(v)
                                                           for v in self.u_shape_pose):
            _fail(f"{p}.u_shape_pose", list(self.u_shape_pose), "must be finite (x, y, psi)"
                  + (" or (x, y, z, psi)" if sim.model == "spatial" else
                     " (a z needs sim.model=spatial)"))
        x, y = self.u_shape_pose[:2]
        if len(self.u_shape_pose) == 4:  # in 3D, from the clamp's vertex
            cx, cz = sim.clamp_vertex
            if math.dist(self.u_shape_pose[:3], (cx, 0.0, cz)) > sim.reach:
                _fail(f"{p}.u_shape_pose", list(self.u_shape_pose),
                      f"farther than the cable's reach ({sim.reach:.3f} m) from the clamp")
        elif math.hypot(sim.clamp_vertex_x - x, y) > sim.reach_xy:
            _fail(f"{p}.u_shape_pose", list(self.u_shape_pose),
                  f"farther than the cable's reach ({sim.reach_xy:.3f} m) from the clamp")
        # the failure modes' poses (planar): reachable only where their task holds them
        used = {"start_pose": "wrong_start", "large_deformation_pose": "large_deformation"}
        for k, task in used.items():
            pose = getattr(self, k)
            if len(pose) != 3 or not all(is_number(v) and math.isfinite(v) for v in pose):
                _fail(f"{p}.{k}", list(pose), "must be finite (x, y, psi)")
            x, y, _ = pose
            if self.task == task and math.hypot(sim.clamp_vertex_x - x, y) > sim.reach_xy:
                _fail(f"{p}.{k}", list(pose),
                      f"farther than the cable's reach ({sim.reach_xy:.3f} m) from the clamp")
        span = (sim.cable.n_capsules - 1) * sim.cable.length / sim.cable.n_capsules
        self.observation.validate(span, f"{p}.observation")

    @classmethod
    def from_dict(cls, d, sim: SimConfig, prefix: str = "eval"):
        if d and "seed" in d:  # it seeded MPPI beside a controller.seed that did nothing
            _fail(f"{prefix}.seed", d["seed"], "removed: controller.seed seeds the MPPI noise")
        cfg = _from_dict(cls, d, prefix)
        cfg.validate(sim, prefix)
        return cfg
