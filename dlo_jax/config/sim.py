"""``sim``: the cable, the solver and the scene the simulator builds (``SimConfig``)."""
from __future__ import annotations

import dataclasses
import logging
import math
import os
from dataclasses import dataclass, field
from typing import Mapping

# The arm's kinematics (numpy only, imports nothing of the project): whether a base
# placement reaches the TCP box is a config rule, checked before any work.
from dlo_jax import panda_kinematics
from dlo_jax.config.base import _fail, _finite_list, _from_dict, _positive, check_types, is_number

log = logging.getLogger(__name__)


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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "sim.cable")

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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "sim.solver")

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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "sim")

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
