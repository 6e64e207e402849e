"""``eval``: closed-loop trials, the tasks and how the controller observes the cable
(``EvalConfig``, ``ObservationConfig``)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

from dlo_jax.config.base import _fail, _from_dict, _positive, check_seed, check_types, is_number
from dlo_jax.config.controller import MAX_TRIAL_S
from dlo_jax.config.sim import SimConfig


OBSERVATION_KINDS = ("exact", "markers", "markerless")
MAX_FRAMES_PER_STEP = 20  # each frame is simulated, observed and filtered
INTERPOLATIONS = ("cubic", "linear")
ESTIMATORS = ("alpha_beta", "kalman")
KALMAN_PRIORS = ("tcp", "none")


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
    # estimator=alpha_beta: its filter per frame on the TCP-relative node positions
    filter_alpha: float = 0.5
    filter_beta: float = 0.1
    # false: the estimate is held between frames (the last delivered frame, its age
    # ignored); true: extrapolated to the present with the filter's velocity
    predict: bool = False
    # the state estimator: kalman (per marker, the TCP's motion as its known input,
    # predicted to now) | alpha_beta (per node, held between frames: the first one)
    estimator: str = "kalman"
    kalman_accel: float = 0.3  # [m/s^2/sqrt(Hz)] white acceleration of the cable's own motion
    kalman_prior_err: float = 0.5  # relative error of the TCP prior's displacement
    # [s] the residual velocity's decay time (inf: constant velocity)
    kalman_tau: float = 0.05
    # the residual velocity projected on this many sine modes along the cable (0: not)
    kalman_modes: int = 3
    kalman_prior: str = "tcp"  # tcp: the TCP's motion as known input | none: constant velocity
    kalman_predict: bool = True  # predict to now (latency compensation); false: at the capture
    n_dense: int = 50  # markerless: points of the detected polyline
    end_offset: float = 0.01  # [m] markerless: each end of the detection falls short by U(0, this)
    seed: int = 0

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "eval.observation")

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
        if self.estimator not in ESTIMATORS:
            _fail(f"{p}.estimator", self.estimator, f"allowed: {', '.join(ESTIMATORS)}")
        if self.kalman_prior not in KALMAN_PRIORS:
            _fail(f"{p}.kalman_prior", self.kalman_prior, f"allowed: {', '.join(KALMAN_PRIORS)}")
        if not (math.isfinite(self.kalman_accel) and self.kalman_accel > 0):
            _fail(f"{p}.kalman_accel", self.kalman_accel, "must be a finite number > 0 [m/s^2]")
        if not (is_number(self.kalman_tau) and self.kalman_tau > 0):
            _fail(f"{p}.kalman_tau", self.kalman_tau, "must be > 0 [s] (inf: no decay)")
        if not (isinstance(self.kalman_modes, int) and self.kalman_modes >= 0):
            _fail(f"{p}.kalman_modes", self.kalman_modes, "must be an integer >= 0 (0: none)")
        if not (math.isfinite(self.kalman_prior_err) and self.kalman_prior_err >= 0):
            _fail(f"{p}.kalman_prior_err", self.kalman_prior_err, "must be a finite number >= 0")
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

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "eval")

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
