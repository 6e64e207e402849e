"""Checks of a whole config before any work: paths, sizes, cross-stage rules, checkpoints.

``pipeline.parse`` runs these after every section validated on its own. They need no JAX
and simulate nothing; they read at most a checkpoint's ``config.json``. Each failure is a
``ConfigError`` whose message starts with ``key=value:``.

Size estimates are of the largest arrays a stage holds at once (float32 data, float64
simulator states, weights with their optimizer state); a run whose estimate exceeds this
machine's memory, or whose dataset exceeds the cache's whole disk, is refused with the
estimate named, instead of running until memory or disk runs out.
"""
from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

from dlo_jax.config import (RANDOMIZE_KEYS, ConfigError, ControllerConfig,
                            DatasetConfig, EvalConfig, ModelConfig, SimConfig, cable_values,
                            n_samples)
from dlo_jax.data.generate import content_configs
from dlo_jax.data.store import DatasetError, read_manifest
from dlo_jax.sim.model import node_dim

# pseudo-filesystems: writing a cache there fails late or does something else entirely
_SYSTEM_ROOTS = ("/proc", "/sys", "/dev")


def _gb(n_bytes: float) -> str:
    return f"{n_bytes / 1e9:.3g} GB"


def memory_bytes() -> int:
    """Physical memory of this machine (the bound of the size checks)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # not POSIX: no bound
        return 1 << 62


def _existing_ancestor(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_dir(key: str, value, path: Path) -> None:
    """``path`` is (or can be made) a writable directory outside the pseudo-filesystems."""
    path = Path(os.path.abspath(path))
    long = [part for part in path.parts if len(part.encode()) > 255]
    if long:  # NAME_MAX of every common file system
        raise ConfigError(f"{key}={value!r}: a name of {len(long[0].encode())} bytes, longer "
                          "than a file system allows (255)")
    if any(path == Path(r) or Path(r) in path.parents for r in _SYSTEM_ROOTS):
        raise ConfigError(f"{key}={value!r}: {path} lies under a system pseudo-filesystem "
                          f"({', '.join(_SYSTEM_ROOTS)})")
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{key}={value!r}: {path} exists and is not a directory")
    base = _existing_ancestor(path)
    if not base.is_dir():
        raise ConfigError(f"{key}={value!r}: {base} is a file, so {path} cannot be a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{key}={value!r}: {base} is not writable")


def check_paths(ds: DatasetConfig) -> None:
    check_dir("dataset.cache_dir", ds.cache_dir, Path(ds.cache_dir).expanduser())


def _nq(sim: SimConfig) -> int:
    # planar: one hinge per capsule and the TCP's; spatial: ball joints (4 numbers each)
    n = sim.cable.n_capsules
    return n + 2 if sim.model == "planar" else 4 * n


def generation_bytes(sim: SimConfig, ds: DatasetConfig) -> tuple[float, int, int]:
    """(bytes, trajectories, samples) of one simulator call: float64 joint states, float32
    records and the float64 copies the sanity checks make."""
    batch = ds.shard_size
    if sim.backend in ("mjx", "jax"):  # several shards per call fill the device
        batch = max(1, sim.mjx_batch // ds.shard_size) * ds.shard_size
    S = n_samples(ds, sim)
    per_sample = 8 * _nq(sim) + sim.cable.n_capsules * 3 * (4 + 8 + 8) + 2 * 4 * 4
    return float(batch) * S * per_sample, batch, S


def dataset_bytes(sim: SimConfig, ds: DatasetConfig) -> float:
    """The complete dataset on disk (and in memory once loaded)."""
    S = n_samples(ds, sim)
    per_traj = S * (sim.cable.n_capsules * 3 + 8) * 4 + (ds.n_waypoints + 1) * 16 + 8
    return float(ds.n_trajectories) * per_traj


def n_parameters(model: ModelConfig, n_nodes: int) -> float:
    h, n_in = float(model.hidden), 4 * n_nodes + 8 + len(model.condition)
    if model.kind == "bilstm":  # two directions, four gates, inputs 2h after layer 0
        return sum(2 * 4 * h * ((n_in if i == 0 else 2 * h) + h + 1)
                   for i in range(model.layers)) + 2 * h * 2
    return n_in * h + (model.layers - 1) * h * h + h * 2 * n_nodes


def control_bytes(ctrl: ControllerConfig, ev: EvalConfig, sim: SimConfig, n_nodes: int,
                  n_trials: int) -> float:
    """Traces of every trial, and one batch's noise buffers and K x H rollouts."""
    n_steps = max(1, round(ev.max_time / ctrl.dt))
    per_step = (_nq(sim) + 8 + 4 * n_nodes) * 4
    batch = min(ev.batch, n_trials)
    per_trial = ctrl.n_samples * (ctrl.noise_window * 4 + ctrl.horizon * (4 * n_nodes + 8)) * 4 * 3
    return float(n_trials) * n_steps * per_step + float(batch) * per_trial


def open_loop_bytes(t, model: ModelConfig, n_nodes: int, dim: int) -> float:
    """The open-loop evaluation after training (``train.eval_rollouts`` rollouts of
    ``train.eval_horizon`` steps in one call): the true and predicted positions and
    velocities [R, H, n, D] and the network's activations along the rollout, float32."""
    per_step = 4 * (4 * n_nodes * dim + 8 + 4 * model.hidden * model.layers)
    return float(t.eval_rollouts) * t.eval_horizon * per_step


def _cached_bytes(ds: DatasetConfig) -> int:
    """Bytes already in the cache under this dataset's name (any config hash): an
    existing or half-written dataset of this config is among them."""
    root = Path(ds.cache_dir).expanduser() / "datasets"
    if not root.is_dir():
        return 0
    return sum(f.stat().st_size for d in root.glob(f"{ds.name}-*") if d.is_dir()
               for f in d.rglob("*") if f.is_file() and not f.is_symlink())


def check_sizes(cfg: dict, trains: bool, n_trials: int) -> None:
    """``n_trials``: the closed-loop trials this machine would run (eval.n_trials_cpu
    without a GPU)."""
    sim, ds, model = cfg["sim"], cfg["dataset"], cfg["model"]
    mem = memory_bytes()
    b, batch, S = generation_bytes(sim, ds)
    if b > mem:
        key = ("dataset.duration" if S > 10 * n_samples(DatasetConfig(), SimConfig())
               else "sim.mjx_batch" if batch > ds.shard_size else "dataset.shard_size")
        value = {"dataset.duration": ds.duration, "sim.mjx_batch": sim.mjx_batch,
                 "dataset.shard_size": ds.shard_size}[key]
        raise ConfigError(f"{key}={value!r}: one simulator call of {batch} trajectories x {S} "
                          f"samples would hold ~{_gb(b)}, more than the {_gb(mem)} of memory "
                          "here")
    disk_root = _existing_ancestor(Path(os.path.abspath(Path(ds.cache_dir).expanduser())))
    usage = shutil.disk_usage(disk_root)
    d = dataset_bytes(sim, ds)
    if d > usage.total:
        raise ConfigError(f"dataset.n_trajectories={ds.n_trajectories}: the dataset would take "
                          f"~{_gb(d)}, more than the whole {_gb(usage.total)} disk of {disk_root}")
    # what is cached under this name may be reused (the cache walked only when needed)
    if d > usage.free and d > usage.free + _cached_bytes(ds):
        raise ConfigError(f"dataset.n_trajectories={ds.n_trajectories}: the dataset would take "
                          f"~{_gb(d)}, more than the {_gb(usage.free)} free on the disk of "
                          f"{disk_root}")
    if trains or cfg["stage"] == "eval_model":
        if d > mem:  # training and evaluation load every trajectory
            raise ConfigError(f"dataset.n_trajectories={ds.n_trajectories}: the loaded dataset "
                              f"would take ~{_gb(d)}, more than the {_gb(mem)} of memory here")
    if trains:
        p = n_parameters(model, ds.representation.n_nodes)
        need = 16 * p  # float32 weights, gradients and AdamW's two moments
        if need > mem:
            key = "model.hidden" if model.hidden > 1024 else "model.layers"
            raise ConfigError(f"{key}={getattr(model, key.split('.')[1])}: {p:.3g} parameters "
                              f"need ~{_gb(need)} with their gradients and optimizer state, "
                              f"more than the {_gb(mem)} of memory here")
    # after the network's own size, which would also make every rollout large
    if trains or cfg["stage"] == "eval_model":
        t = cfg["train"]
        o = open_loop_bytes(t, model, ds.representation.n_nodes, node_dim(sim.model))
        if o > mem:
            raise ConfigError(f"train.eval_rollouts={t.eval_rollouts}: the open-loop evaluation "
                              f"({t.eval_rollouts} rollouts x train.eval_horizon="
                              f"{t.eval_horizon} steps) would hold ~{_gb(o)}, more than the "
                              f"{_gb(mem)} of memory here")
    if cfg["stage"] == "control":
        c = control_bytes(cfg["controller"], cfg["eval"], sim, ds.representation.n_nodes,
                          n_trials)
        if c > mem:
            ctrl, ev = cfg["controller"], cfg["eval"]
            noise = ctrl.n_samples * ctrl.noise_window * 48.0 * min(ev.batch, n_trials)
            key, value = (("controller.noise_window", ctrl.noise_window) if noise > c / 2
                          else ("eval.n_trials", ev.n_trials))
            raise ConfigError(f"{key}={value}: the closed-loop trials would hold ~{_gb(c)} "
                              f"(traces and noise buffers), more than the {_gb(mem)} of memory "
                              "here")


def train_split(n_traj: int, n_samples: int, t) -> tuple[int, int]:
    """(validation trajectories, training samples an epoch) of ``n_traj`` trajectories of
    ``n_samples`` samples each, as training splits them (``model.train``)."""
    n_val = max(1, int(round(t.val_fraction * n_traj)))
    return n_val, (n_traj - n_val) * (n_samples - t.rollout_steps)


def check_cross_stage(cfg: dict, trains: bool) -> None:
    """Rules between sections that a stage would otherwise meet only after its work."""
    sim, ds, t = cfg["sim"], cfg["dataset"], cfg["train"]
    ctrl, ev = cfg["controller"], cfg["eval"]
    T = n_samples(ds, sim)
    n_steps = round(ev.max_time / ctrl.dt)
    if n_steps < 1:
        raise ConfigError(f"eval.max_time={ev.max_time}: shorter than one control step "
                          f"(controller.dt={ctrl.dt})")
    if ctrl.horizon > n_steps:
        raise ConfigError(f"controller.horizon={ctrl.horizon}: plans beyond a whole trial "
                          f"({n_steps} control steps of eval.max_time={ev.max_time})")
    if trains or cfg["stage"] == "eval_model":
        if t.eval_horizon > T - 1:
            raise ConfigError(f"train.eval_horizon={t.eval_horizon}: trajectories have only "
                              f"{T - 1} steps (dataset.duration / sim.timestep / "
                              "dataset.record_every)")
    if not trains:
        return
    N = ds.n_trajectories
    if N < 2:
        raise ConfigError(f"dataset.n_trajectories={N}: training needs at least 2 trajectories "
                          "(one for validation)")
    n_val, n_train = train_split(N, T, t)
    if n_val >= N:
        raise ConfigError(f"train.val_fraction={t.val_fraction}: leaves no training trajectory "
                          f"of dataset.n_trajectories={N}")
    if t.rollout_steps >= T:
        raise ConfigError(f"train.rollout_steps={t.rollout_steps}: trajectories have only {T} "
                          "samples")
    if t.batch_size > n_train:
        raise ConfigError(f"train.batch_size={t.batch_size}: larger than the {n_train} training "
                          f"samples ({N - n_val} trajectories x {T - t.rollout_steps})")


def check_checkpoint_meta(key: str, value, meta: dict, ds: DatasetConfig, sim: SimConfig,
                          allow_other_cable: bool = False) -> None:
    """A checkpoint's model must fit this run: node count, sample interval, architecture,
    and the training config it records (``config.json``'s ``data``, else its dataset's
    manifest where that still exists) against this run's: the cable model and node
    selection always, the cable itself unless ``allow_other_cable`` (a deliberate
    transfer). Every difference is named, in one line."""
    try:
        model = ModelConfig.from_dict(meta["model"], prefix=f"{key}:model")
        n_nodes, dt = meta["n_nodes"], meta["dt"]
    except (KeyError, TypeError) as e:
        raise ConfigError(f"{key}={value!r}: its config.json lacks {e}") from None
    except ConfigError as e:
        raise ConfigError(f"{key}={value!r}: its config.json holds a bad model ({e})") from None
    sample_dt = ds.record_every * sim.timestep
    if n_nodes != ds.representation.n_nodes or not math.isclose(dt, sample_dt, abs_tol=1e-9):
        raise ConfigError(f"{key}={value!r}: a model of {n_nodes} nodes at {dt:g} s; this "
                          f"dataset has dataset.representation.n_nodes="
                          f"{ds.representation.n_nodes} at {sample_dt:g} s "
                          "(dataset.record_every x sim.timestep)")
    trained = _trained_content(meta)
    if trained is None:
        if not allow_other_cable:
            raise ConfigError(f"{key}={value!r}: records no training config (written without "
                              "one, or by an earlier version, and its dataset is gone): the "
                              "cable it was trained on cannot be checked; "
                              "allow_other_cable=true uses it anyway")
    else:
        try:
            fixed, cable = training_differences(trained, content_configs(sim, ds),
                                                model.condition)
        except (KeyError, TypeError, ValueError, AttributeError, ConfigError) as e:
            raise ConfigError(f"{key}={value!r}: its recorded training config is not a valid "
                              f"one ({type(e).__name__}: {e})") from None
        if fixed:
            raise ConfigError(f"{key}={value!r}: trained with {'; '.join(fixed)}")
        if cable and not allow_other_cable:
            raise ConfigError(f"{key}={value!r}: trained on another cable ({'; '.join(cable)}); "
                              "allow_other_cable=true uses it anyway (a deliberate transfer)")
    try:  # a conditioned model is told this scene's cable: its keys must act here
        model.check_against_sim(sim, f"{key}:model")
    except ConfigError as e:
        raise ConfigError(f"{key}={value!r}: {e}") from None


def _trained_content(meta: dict) -> dict | None:
    """The data config a checkpoint was trained on (``content_configs``' form), or None."""
    data = meta.get("data")
    if data is None and isinstance(meta.get("dataset_dir"), str):
        try:
            data = read_manifest(Path(meta["dataset_dir"]))["config"]
        except (DatasetError, KeyError, TypeError, OSError):
            pass  # moved or deleted: nothing to compare
    return data


# the cable fields and scene keys that ``config.cable_values`` (the randomizable values)
# is a function of; the cable's other fields (length, capsules, ...) are compared as they are
_VALUE_FIELDS = {f"cable.{k}" for k in ("radius", "youngs_modulus", "shear_modulus", "damping",
                                         "density", "rest_curvature")} | {"gravity",
                                                                          "clamp_height"}


def training_differences(trained: dict, run: dict, condition=()) -> tuple[list[str], list[str]]:
    """A model's training data config against a run's (both ``content_configs``' form)
    -> (what no model can be used across: cable model, node selection; the cable's
    differences), each ``key=trained (here value)``. Only what acts in the run's model is
    compared (``RANDOMIZE_KEYS``: the shear modulus, gravity and the clamp height do not
    act in the planar model, the rest curvature not in the spatial one). A key the
    training randomized (``dataset.randomize``) may take any value, or range, within its
    trained range. Raises KeyError / TypeError / ConfigError on a malformed record."""
    fixed, cable = [], []
    ts, rs = trained["sim"], run["sim"]
    if not isinstance(ts, dict) or not isinstance(trained["dataset"], dict):
        raise TypeError("sim and dataset must be mappings")
    if ts.get("model", "planar") != rs["model"]:
        fixed.append(f"sim.model={ts.get('model', 'planar')} (here {rs['model']})")
    trep = trained["dataset"]["representation"]
    if not isinstance(trep, dict):
        raise TypeError("dataset.representation must be a mapping")
    for k, v in run["dataset"]["representation"].items():
        if k not in trep:
            raise KeyError(f"dataset.representation.{k}")
        if trep[k] != v:
            fixed.append(f"dataset.representation.{k}={trep[k]} (here {v})")
    if fixed:
        return fixed, cable
    model = rs["model"]
    # the trained scene as a validated config: content_configs leaves keys at their
    # defaults out, so compare the dataclasses, not the dicts
    tsim, rsim = SimConfig.from_content(ts), SimConfig.from_content(rs)
    inert = {f for k, (f, _, models) in RANDOMIZE_KEYS.items() if model not in models}
    if model == "planar":
        inert.add("cable.shear_modulus")  # no torsion or shear in the planar chain
    ranges, run_ranges = _ranges(trained), _ranges(run)
    drawn = bool(ranges or run_ranges or condition)

    def flat(sim: SimConfig) -> dict:
        out = {f"cable.{k}": v for k, v in sim.cable.__dict__.items()}
        return {**out, "gravity": sim.gravity, "clamp_height": sim.clamp_height}

    tflat, rflat = flat(tsim), flat(rsim)
    for k in sorted(rflat):
        if k in inert or (drawn and k in _VALUE_FIELDS):
            continue  # acts not here, or compared below by the values the training drew
        if not _same(tflat[k], rflat[k]):
            cable.append(f"sim.{k}={tflat[k]} (here {rflat[k]})")
    if drawn:
        tv, rv = cable_values(tsim), cable_values(rsim)
        for k, (field, _, models) in RANDOMIZE_KEYS.items():
            if model not in models:
                continue
            # the values this run's cables take: its own range, or its one value
            lo2, hi2 = run_ranges.get(k, (rv[k], rv[k]))
            here = f"{lo2:g}" if lo2 == hi2 else f"dataset.randomize.{k}=[{lo2:g}, {hi2:g}]"
            if k == "bending_stiffness" and k not in ranges and "radius" in ranges:
                # EI follows the drawn radius at the training's E: compare E itself
                tE, rE = tflat["cable.youngs_modulus"], rflat["cable.youngs_modulus"]
                if not _same(tE, rE) or k in run_ranges:
                    cable.append(f"sim.cable.youngs_modulus={tE} (here {rE}"
                                 f"{'' if k not in run_ranges else ', ' + here})")
            elif k in ranges:
                lo, hi = ranges[k]
                if not (lo - 1e-9 * abs(lo) <= lo2 and hi2 <= hi + 1e-9 * abs(hi)):
                    cable.append(f"{k} in [{lo:g}, {hi:g}] (dataset.randomize.{k}; here {here})")
            elif not (_same(tv[k], lo2) and _same(tv[k], hi2)):
                what = "E pi r^4 / 4 of sim.cable" if k == "bending_stiffness" else (
                    "sim.cable.shear_modulus / youngs_modulus" if k == "shear_ratio"
                    else f"sim.{field}")
                cable.append(f"{k}={tv[k]:g} ({what}; here {here})")
    return fixed, cable


def _ranges(content: dict) -> dict:
    """A content config's ``dataset.randomize`` ranges -> {key: (low, high)}."""
    r = content["dataset"].get("randomize") or {}
    if not isinstance(r, dict):
        raise TypeError("dataset.randomize must be a mapping")
    return {k: tuple(sorted(map(float, v))) for k, v in r.items()
            if k in RANDOMIZE_KEYS and isinstance(v, (list, tuple)) and len(v) == 2}


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-15)
    return a == b
