"""``controller``: MPPI over TCP poses (``ControllerConfig``) and its shipped presets."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from dlo_jax.config.base import (ConfigError, F32_MAX, _fail, _from_dict, _positive, _range,
                                  check_seed, check_types, is_number)
from dlo_jax.config.sim import SimConfig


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
    # hold mode's plan library: on every call in hold mode the last len(hold_ramps) samples
    # are ramps from the TCP's pose to the equilibrium pose over these many control steps
    # (then held there), judged by the model beside the noisy samples: the hold picks how
    # fast to walk to where the shape stays; empty: off
    hold_ramps: tuple[int, ...] = ()
    # [m] the library also on calls whose observed max node error is within this (the
    # approach near the target; 10: every call); 0: in hold mode only
    hold_ramps_within: float = 0.0
    # in hold mode every predicted step's max node error past hold_tol [m] costs
    # 1/2 hold_tol_weight (e - hold_tol)^2: the sum of squares above spreads an error the
    # tolerance counts at its worst node; 0: off
    hold_tol_weight: float = 0.0
    hold_tol: float = 0.015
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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "controller")

    def validate(self, p: str = "controller") -> None:
        for k in ("n_samples", "horizon", "noise_window", "n_iterations"):
            if getattr(self, k) < 1:
                _fail(f"{p}.{k}", getattr(self, k), "must be an integer >= 1")
        if not (isinstance(self.settle_steps, int) and 0 <= self.settle_steps <= 10_000):
            _fail(f"{p}.settle_steps", self.settle_steps, "must be an integer in [0, 10000]")
        for k in ("noise_anneal_err", "hold_enter", "hold_exit", "hold_max_speed",
                  "terminal_velocity_time", "settle_weight", "pose_prior_weight",
                  "pose_prior_lever", "hold_tol_weight", "hold_tol", "hold_ramps_within"):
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
        if self.hold_to_ref and not (self.pose_prior_weight > 0 and self.hold_enter > 0
                                     and self.hold_reset_plan):
            _fail(f"{p}.hold_to_ref", self.hold_to_ref,
                  "needs the hold mode, its plan reset and the equilibrium pose "
                  "(controller.hold_enter > 0, hold_reset_plan true, pose_prior_weight > 0)")
        self._check_hold_library(p)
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

    def _check_hold_library(self, p: str) -> None:
        """hold_ramps and hold_tol_weight act in hold mode only (the ramps end at the
        equilibrium pose)."""
        if self.hold_ramps and not (self.pose_prior_weight > 0 and self.hold_enter > 0):
            _fail(f"{p}.hold_ramps", list(self.hold_ramps),
                  "needs the hold mode and the equilibrium pose (controller.hold_enter > 0, "
                  "pose_prior_weight > 0); use []")
        if not all(isinstance(d, int) and not isinstance(d, bool) and 1 <= d <= 10_000
                   for d in self.hold_ramps) or len(self.hold_ramps) >= self.n_samples:
            _fail(f"{p}.hold_ramps", list(self.hold_ramps),
                  f"must be fewer than controller.n_samples={self.n_samples} integers in "
                  "[1, 10000] (control steps)")
        if self.hold_ramps_within > 0 and not self.hold_ramps:
            _fail(f"{p}.hold_ramps_within", self.hold_ramps_within,
                  "offers controller.hold_ramps to the approach: set them, or use 0")
        if self.hold_tol_weight > 0 and self.hold_enter <= 0:
            _fail(f"{p}.hold_tol_weight", self.hold_tol_weight,
                  "counts in hold mode only: needs controller.hold_enter > 0")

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


CONTROLLER_PRESETS_DIR = Path(__file__).resolve().parents[1] / "conf" / "controller"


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
