"""Dataset generation: random TCP trajectories simulated in batches, shard by shard.

Resumable: the dataset directory is named by the hash of the configs that determine its
content; rerunning the same command skips the shards its manifest lists and continues.
Trajectory ``i`` depends only on (seed, i), so a shard recomputed after a kill is the
one that would have been written. A trajectory that goes non-finite, loses its grip or
moves faster than ``dataset.max_speed`` is rejected and counted, never written.
Several processes (hosts) can share one dataset directory: see ``generate``.
"""
from __future__ import annotations

import dataclasses
import shutil
import time
from pathlib import Path

import numpy as np

from dlo_jax import faults, panda_kinematics
from dlo_jax.config import (ConfigError, DatasetConfig, SimConfig, config_hash, n_physics_steps,
                            to_dict)
from dlo_jax.data import store
from dlo_jax.data.lock import exclusive
from dlo_jax.sim import randomize, tcp_path
from dlo_jax.sim.backends import Simulator, make_simulator, resolve_backend
from dlo_jax.sim.model import capsule_centers, chain

# Version of each ``jax`` step, part of the hash of the data it simulates. planar: 2 = the
# weld's velocity term (Jdot qdot) included, exact off rest (1, unrecorded, before);
# spatial: 1, the first.
JAX_STEP_VERSION = {"planar": 2, "spatial": 1}
# sim keys added after datasets were first cached: hashed only when set, so the datasets
# of earlier configs keep their hashes
_LATER_SIM_KEYS = {"gravity": 0.0, "clamp_height": 0.0, "robot": "none"}
# the arm's keys: hashed only with an arm (they change nothing without one)
_ROBOT_SIM_KEYS = ("robot_base", "robot_base_yaw", "robot_ik_damping", "robot_ik_posture")
_LATER_CABLE_KEYS = {"rest_curvature": 0.0}


def tracks_z(sim: SimConfig, ds: DatasetConfig) -> bool:
    """Whether the tracking protocol moves the TCP in z (spatial model, waypoints off the
    TCP's height): such datasets carry ``tcp_z`` in their hash, apart from those whose TCP
    stays at its height."""
    return (sim.model == "spatial" and ds.protocol == "tracking"
            and tuple(ds.z_range) != (sim.tcp_height, sim.tcp_height))


def content_configs(sim: SimConfig, ds: DatasetConfig) -> dict:
    """The config values that determine a dataset's bytes (not where it is cached)."""
    # through an arm the data is C MuJoCo's whatever the backend (the jax one is the
    # closed loop's one-way plant)
    backend = "mujoco" if sim.robot != "none" else resolve_backend(sim)
    sim = dataclasses.replace(sim, backend=backend, n_threads=0, mjx_batch=0)
    d = to_dict(ds)
    d.pop("cache_dir")
    if not ds.randomize.enabled:  # off: the hashes of earlier datasets stay valid
        d.pop("randomize")
    if ds.protocol != "tracking":  # unused there: the hashes of earlier datasets stay valid
        for k in ("track_time_constant", "track_max_speed", "track_max_angular_speed"):
            d.pop(k)
    s = to_dict(sim)
    s.pop("robot_servo")  # the closed-loop jax arm plant's: no dataset is simulated with it
    if sim.robot == "none":
        for k in _ROBOT_SIM_KEYS:
            s.pop(k)
    for keys, tree in ((_LATER_SIM_KEYS, s), (_LATER_CABLE_KEYS, s["cable"])):
        for k, default in keys.items():
            if tree[k] == default:
                tree.pop(k)
    out = {"sim": s, "dataset": d}
    if tracks_z(sim, ds):  # the TCP follows z: other content than a z held at the height
        out["tcp_z"] = "tracked"
    if sim.backend == "jax":
        out["jax_step"] = JAX_STEP_VERSION[sim.model]
    return out


def dataset_dir(sim: SimConfig, ds: DatasetConfig) -> Path:
    h = config_hash(content_configs(sim, ds))
    return Path(ds.cache_dir).expanduser() / "datasets" / f"{ds.name}-{h}"


def _centers(qpos, sim: SimConfig, sims) -> np.ndarray:
    """Capsule centres [B, S, n, 3] of the cable's qpos [B, S, nq]; ``sims`` (one config per
    trajectory, or None): a randomized clamp height moves the chain's base."""
    ch = chain(sim)
    if sims is None or all(c.clamp_height == sim.clamp_height for c in sims):
        return capsule_centers(qpos, ch)
    return np.stack([capsule_centers(q, chain(c)) for q, c in zip(qpos, sims)])


def record(qpos: np.ndarray, waypoints: np.ndarray, sim: SimConfig, ds: DatasetConfig,
           sims=None) -> dict:
    """Joint positions [B, S, nq] -> recorded arrays (float32) of B trajectories.

    Without an arm the TCP pose and velocity are the protocol's path; with one
    (``sim.robot=panda``, qpos = cable then arm) the TCP is the arm's *measured* grip
    frame (it lags the path, which was its IK's target), its velocity the backward
    difference over a sample interval (the tracking protocol's convention; 0 at t = 0).
    """
    ch = chain(sim)
    S = qpos.shape[1]
    t = np.arange(S) * ds.record_every * sim.timestep
    prepare, path = tcp_path.make_path(ds, sim)
    pose, vel = path(t, prepare(waypoints))
    if sim.robot != "none":
        pose = panda_kinematics.tcp_pose(qpos[..., ch.nq:ch.nq + 7], tuple(sim.robot_base),
                                         float(sim.robot_base_yaw))
        vel = np.concatenate([np.zeros_like(pose[:, :1]), np.diff(pose, axis=1)], 1) / (
            ds.record_every * sim.timestep)
    return {
        "capsule_pos": _centers(qpos[..., :ch.nq], sim, sims).astype(np.float32),
        "tcp_pose": pose.astype(np.float32),
        "tcp_vel": vel.astype(np.float32),
        "waypoints": waypoints.astype(np.float32),
    }


def sanity(rec: dict, sim: SimConfig, ds: DatasetConfig) -> dict[str, np.ndarray]:
    """Per-trajectory rejection masks [B] by reason."""
    pos = rec["capsule_pos"].astype(np.float64)
    finite = np.isfinite(pos).all(axis=(1, 2, 3))
    with np.errstate(invalid="ignore"):
        grip = np.linalg.norm(pos[:, :, 0, :] - rec["tcp_pose"][:, :, :3], axis=-1).max(1)
        dt = ds.record_every * sim.timestep
        speed = (np.linalg.norm(np.diff(pos, axis=1), axis=-1) / dt).max(axis=(1, 2))
    return {
        "non_finite": ~finite,
        "grip_lost": finite & ~(grip <= ds.max_grip_error),
        "too_fast": finite & (grip <= ds.max_grip_error) & ~(speed <= ds.max_speed),
    }


def _new_manifest(sim, ds, h) -> dict:
    return {
        "format_version": store.FORMAT_VERSION,
        "config": content_configs(sim, ds),
        "config_hash": h,
        "seed": ds.seed,
        "n_trajectories": ds.n_trajectories,
        "n_trajectories_done": 0,
        "n_rejected": 0,
        "rejected": {"non_finite": 0, "grip_lost": 0, "too_fast": 0},
        "rejected_ids": [],
        "shards": [],
        "complete": False,
        "versions": store.versions(),
        "created": store.now(),
        "sim_seconds": 0.0,
        "sim_steps": 0,
        **({"param_names": randomize.param_names(ds)} if ds.randomize.enabled else {}),
    }


def generate(sim: SimConfig, ds: DatasetConfig, simulator: Simulator | None = None,
             progress: bool = True, process: tuple[int, int] | None = None) -> dict:
    """Generates (or finishes, or reuses) the dataset; returns its figures.

    ``process = (index, count)`` (default: ``jax.process_index()``, ``jax.process_count()``,
    i.e. one process unless ``jax.distributed`` was initialised): with several processes
    sharing the dataset directory (one per host), each simulates the shards ``g`` with
    ``g % count == index`` into ``staging/``, and process 0 assembles them in shard order
    exactly as one process would have (same rejections, same truncation of the last
    shard), writes the manifest, and the others wait for it.
    """

    if process is None:
        import jax

        process = (jax.process_index(), jax.process_count())
    index, count = process
    _check_randomizable(sim, ds, simulator)
    root = dataset_dir(sim, ds)
    if count > 1:
        return _generate_multi(root, sim, ds, simulator, progress, index, count)
    with exclusive(root, "generate"):
        return _generate(root, sim, ds, simulator, progress)


def _open_manifest(root, sim, ds) -> dict:
    """The directory's manifest (a new one if there is none); another config's: an error."""
    h = root.name.rsplit("-", 1)[1]
    man_path = root / store.MANIFEST
    if man_path.exists():
        man = store.read_manifest(root)
        if man.get("config_hash") != h:
            raise store.DatasetError(
                f"{man_path}: holds a dataset of another config (hash {man.get('config_hash')}, "
                f"expected {h}); not overwriting it")
        store.check_shard_list(root, man)  # resuming from a damaged list would build on it
        return man
    root.mkdir(parents=True, exist_ok=True)
    man = _new_manifest(sim, ds, h)
    store.write_manifest(root, man)
    return man


def _figures(root, man, reused, elapsed) -> dict:
    return {
        "dataset_dir": str(root),
        "config_hash": man["config_hash"],
        "n_trajectories": man["n_trajectories_done"],
        "n_rejected": man["n_rejected"],
        "rejected": man["rejected"],
        "n_shards": len(man["shards"]),
        "backend": man["config"]["sim"]["backend"],
        "model": man["config"]["sim"]["model"],
        "steps_per_second": man["sim_steps"] / max(man["sim_seconds"], 1e-9),
        "sim_seconds": man["sim_seconds"],
        "elapsed_s": elapsed,
        "reused": reused,
        "n_processes": man.get("n_processes", 1),
    }


def _generate(root, sim, ds, simulator, progress, source=None) -> dict:
    from tqdm.auto import tqdm

    man = _open_manifest(root, sim, ds)
    reused = man["complete"]
    t_start = time.perf_counter()
    if not reused:
        store.clean_temporaries(root)
        if simulator is None:
            simulator = make_simulator(sim, ds)
        if source is None:
            def source(ids, wp, tick, sims):
                return simulator.simulate(wp, progress=tick, **_cables(sims))
        _fill(root, man, sim, ds, simulator.backend, source, progress, tqdm)
    return _figures(root, man, reused, time.perf_counter() - t_start)


def _check_randomizable(sim: SimConfig, ds: DatasetConfig, simulator) -> None:
    """Before any work: a randomized dataset needs a simulator that takes a cable per
    trajectory (``sim.backend=auto`` picks the spatial jax step on a GPU, which does not)."""
    if not ds.randomize.enabled:
        return
    if simulator is not None:
        ok, name = getattr(simulator, "randomizable", False), type(simulator).__name__
    else:
        backend = resolve_backend(sim)
        ok = backend == "mujoco" or (backend == "jax" and sim.model == "planar")
        name = f"sim.backend={backend}, sim.model={sim.model}"
    if not ok:
        k = ds.randomize.drawn()[0]
        raise ConfigError(f"dataset.randomize.{k}={list(getattr(ds.randomize, k))}: {name} "
                          "takes one cable per call: use sim.backend=mujoco (or jax with "
                          "sim.model=planar)")


def _draws(sim, ds, ids):
    """(params [B, P], a SimConfig per trajectory) of a randomized dataset, else (None, None)."""
    if not ds.randomize.enabled:
        return None, None
    params = randomize.draw_params(ds, ids)
    return params, randomize.trajectory_sims(sim, ds, params)


def _cables(sims) -> dict:
    """The simulator's keyword for per-trajectory cables: none without randomization, so
    simulators without it keep their ``simulate(waypoints, progress)``."""
    return {} if sims is None else {"sims": sims}


STAGING = "staging"
STAGING_TIMEOUT_S = 24 * 3600.0  # how long a process waits for another one's work


def _staged(root, g) -> Path:
    return root / STAGING / f"{g:05d}.npy"


def _wait_for(ready, what: str) -> None:
    deadline = time.monotonic() + STAGING_TIMEOUT_S
    while not ready():
        if time.monotonic() > deadline:
            raise store.DatasetError(f"{what} did not arrive within {STAGING_TIMEOUT_S:g} s "
                                     "(did a process die?)")
        time.sleep(0.2)


def _generate_multi(root, sim, ds, simulator, progress, index, count) -> dict:
    """``generate`` with ``count`` processes sharing ``root`` (see there)."""

    t_start = time.perf_counter()
    man_path = root / store.MANIFEST
    done, prior_seconds = set(), 0.0
    if man_path.exists():  # else process 0 writes it below
        man = _open_manifest(root, sim, ds)
        if man["complete"]:
            return _figures(root, man, True, 0.0)
        done, prior_seconds = {e["index"] for e in man["shards"]}, man["sim_seconds"]
    # the shards one process needs if nothing is rejected; process 0 simulates any more
    n_first = -(-ds.n_trajectories // ds.shard_size)
    mine = [g for g in range(index, n_first, count)
            if g not in done and not _staged(root, g).exists()]
    if simulator is None:
        simulator = make_simulator(sim, ds)
    per_call = _shards_per_call(sim, ds, simulator.backend)
    (root / STAGING).mkdir(parents=True, exist_ok=True)
    for a in range(0, len(mine), per_call):
        group = mine[a:a + per_call]
        ids = _shard_ids(group, ds.shard_size)
        qpos = simulator.simulate(tcp_path.sample_waypoints(ds, sim, ids),
                                  **_cables(_draws(sim, ds, ids)[1]))
        for j, g in enumerate(group):  # atomically: a staged file is always whole
            shard = qpos[j * ds.shard_size:(j + 1) * ds.shard_size]
            store.write_npy_atomic(_staged(root, g), shard)
            faults.point()
    if index != 0:  # process 0 assembles the dataset; wait for its manifest
        def complete():
            return man_path.exists() and store.read_manifest(root).get("complete", False)

        _wait_for(complete, f"{man_path}: the complete manifest of process 0")
        return _figures(root, store.read_manifest(root), False, time.perf_counter() - t_start)

    def source(ids, wp, tick, sims):
        """qpos of shard-aligned ``ids``: staged by their process, beyond that simulated."""
        out = []
        for g in np.unique(ids // ds.shard_size):
            sel = ids // ds.shard_size == g
            if g >= n_first:
                mine = None if sims is None else [c for c, k in zip(sims, sel) if k]
                out.append(simulator.simulate(wp[sel], **_cables(mine)))
                continue
            path = _staged(root, int(g))
            _wait_for(path.exists, f"{path} (shard {g}, staged by process {g % count})")
            out.append(np.load(path))
        return np.concatenate(out)

    with exclusive(root, "generate"):
        _generate(root, sim, ds, simulator, progress, source)
        # the time inside _fill is mostly loading staged shards: the simulation time of
        # a distributed run is process 0's wall time, staging included
        man = store.read_manifest(root)
        man["n_processes"] = count
        man["sim_seconds"] = prior_seconds + time.perf_counter() - t_start
        store.write_manifest(root, man)
    shutil.rmtree(root / STAGING, ignore_errors=True)
    return _figures(root, man, False, time.perf_counter() - t_start)


_REJECTION_HINT = ("check the keys behind the reasons (non_finite: sim.timestep, sim.solver.*, "
                   "sim.grip_solref; grip_lost: dataset.max_grip_error, sim.grip_solref, "
                   "dataset.move_time; too_fast: dataset.max_speed, dataset.move_time)")


def _shards_per_call(sim, ds, backend: str) -> int:
    """Batched backends fill the device: several shards per simulator call."""
    return max(1, sim.mjx_batch // ds.shard_size) if backend in ("mjx", "jax") else 1


def _shard_ids(group, shard_size: int) -> np.ndarray:
    """Trajectory ids of the shards in ``group``, in order."""
    return np.concatenate([np.arange(g * shard_size, (g + 1) * shard_size) for g in group])


def _fill(root, man, sim, ds, backend, source, progress, tqdm) -> None:
    """Simulates (``source(ids, waypoints, tick) -> qpos``) and writes the shards still
    missing, in shard order, until ``n_trajectories`` are accepted."""
    done = {e["index"] for e in man["shards"]}
    steps = n_physics_steps(ds, sim)
    per_call = _shards_per_call(sim, ds, backend)
    bar = tqdm(total=ds.n_trajectories, initial=man["n_trajectories_done"], unit="traj",
               desc=f"generate {ds.name} ({backend}, {sim.model})",
               disable=None if progress else True, smoothing=0.1)
    s = 0
    while man["n_trajectories_done"] < ds.n_trajectories:
        # the next group of shards not yet in the manifest, no more than still needed
        missing = ds.n_trajectories - man["n_trajectories_done"]
        size = min(per_call, -(-missing // ds.shard_size))
        group = []
        while len(group) < size:
            if s not in done:
                group.append(s)
            s += 1
        ids = _shard_ids(group, ds.shard_size)
        wp = tcp_path.sample_waypoints(ds, sim, ids)
        params, sims = _draws(sim, ds, ids)
        base = bar.n

        def tick(frac, _base=base, _k=len(ids)):
            bar.n = min(ds.n_trajectories, _base + int(frac * _k))
            bar.refresh()

        t0 = time.perf_counter()
        qpos = source(ids, wp, tick, sims)
        man["sim_seconds"] += time.perf_counter() - t0
        man["sim_steps"] += int(len(ids) * steps)
        rec = record(qpos, wp, sim, ds, sims)
        rec["traj_id"] = ids.astype(np.int64)
        if params is not None:
            rec["params"] = params  # float64: the draws exactly, to rebuild each cable
        bad = sanity(rec, sim, ds)
        rejected = np.zeros(len(ids), bool)
        for reason, mask in bad.items():
            rejected |= mask
        if rejected.all():
            # nothing of this call can be kept, and the next call draws from the same
            # config: the run would never finish (it simulated empty shards forever)
            raise store.DatasetError(
                f"{root}: all {len(ids)} trajectories of shards {group} were rejected ("
                + ", ".join(f"{r}: {int(m.sum())}" for r, m in bad.items() if m.any())
                + "), so generation cannot finish: " + _REJECTION_HINT)
        for j, g in enumerate(group):
            if man["n_trajectories_done"] >= ds.n_trajectories:
                break
            sl = slice(j * ds.shard_size, (j + 1) * ds.shard_size)
            keep = np.flatnonzero(~rejected[sl]) + sl.start
            keep = keep[:ds.n_trajectories - man["n_trajectories_done"]]
            last_id = ids[keep[-1]] if len(keep) else ids[sl.stop - 1]
            # rejections count up to the last trajectory this shard keeps
            counted = (ids[sl] <= last_id)
            entry = store.write_shard(root, g, {k: v[keep] for k, v in rec.items()})
            entry["ids"] = [int(ids[sl.start]), int(ids[sl.stop - 1])]
            man["shards"].append(entry)
            man["shards"].sort(key=lambda e: e["index"])
            for reason, mask in bad.items():
                man["rejected"][reason] += int((mask[sl] & counted).sum())
            rej_ids = ids[sl][rejected[sl] & counted]
            man["rejected_ids"] = sorted(man["rejected_ids"] + [int(i) for i in rej_ids])
            man["n_rejected"] = len(man["rejected_ids"])
            man["n_trajectories_done"] += len(keep)
            done.add(g)
            if man["n_trajectories_done"] >= ds.n_trajectories:
                man["complete"] = True
                man["finished"] = store.now()
            store.write_manifest(root, man)
            faults.point()
        bar.n = man["n_trajectories_done"]
        bar.set_postfix(rejected=man["n_rejected"],
                        steps_s=f"{man['sim_steps'] / max(man['sim_seconds'], 1e-9):.3g}")
        bar.refresh()
    bar.close()
