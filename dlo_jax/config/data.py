"""``dataset``: the model's representation, domain randomisation and the protocols that
generate trajectories (``DatasetConfig``)."""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Mapping

from dlo_jax import panda_kinematics
from dlo_jax.config.base import (ConfigError, _fail, _from_dict, _positive, _range, check_seed,
                                  check_types)
from dlo_jax.config.sim import MODELS, SimConfig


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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "dataset.representation")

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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "dataset.randomize")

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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "dataset")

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

    @classmethod
    def from_content(cls, d: Mapping, prefix: str = "dataset") -> "DatasetConfig":
        """A dataset manifest's dataset config (``content_configs``' form, no cache_dir):
        keys and types checked, its ranges as they were when it was generated."""
        return _from_dict(cls, d, prefix)


def n_physics_steps(ds: DatasetConfig, sim: SimConfig) -> int:
    return int(round(ds.duration / sim.timestep))


def n_samples(ds: DatasetConfig, sim: SimConfig) -> int:
    """Recorded samples per trajectory, the initial state included."""
    return n_physics_steps(ds, sim) // ds.record_every + 1
