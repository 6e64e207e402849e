"""Batched closed-loop trials: the simulator is the plant, MPPI plans with the learned model.

Per control step (every ``controller.dt``): read the plant's state in the model's
representation, check success, ``command``, then advance the plant ``dt / sample_dt``
model intervals, the TCP following the action through the tracking law.

* ``sim.backend=jax``: a whole batch of trials (plant + controller, vmapped over trials)
  is a ``lax.scan`` over control steps, compiled once per batch size and run in up to
  ``CHUNKS`` calls (the progress bar moves between them; with the early stop, finished
  trials leave the batch between calls).
* ``sim.backend=mujoco``: the controller is vmapped and jitted; the plant steps all trials
  in parallel threads; a Python loop runs the control steps.

A conditioned model (``model.condition``) is told the plant's cable: ``cond [P]``, its raw
values (``model.conditioning.cable_cond``), rides on every observation the controller gets
(and so on every MPPI rollout state); None for an unconditioned model.

The plant's ``dim`` (2: planar, 3: spatial) says whether the TCP's z moves (the tracking
law's ``move_z``) and in which coordinates node errors are measured (success on the 3D
node error for the spatial model).

Traces [B, T(+1), ...]: node errors at every check (t = 0, dt, ..., T dt), actions, the
TCP pose and joint positions after each control step, the plant's health and the
controller's non-finite events; ``summarize`` turns them into the
figures of ``control.json``.
"""
from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from dlo_jax import sharding
from dlo_jax.control.mppi import MPPI
from dlo_jax.eval.observe import Observer
from dlo_jax.env.plant import law_state
from dlo_jax.model.dynamics import ModelState
from dlo_jax.sim import tracking


def _with_cond(obs, cond):
    """The controller's observation told the cable (``ModelState.cond``) if ``cond``."""
    return obs if cond is None else obs.replace(cond=cond)


def _hold(held, err, healthy, tol: float, hold_steps: int):
    """The early stop's rule at one check, for both plants: ``held [B]`` (consecutive
    checks within ``tol``, the plant healthy) counted on with this check's node errors
    ``err [B, n]`` and health ``healthy [B]`` -> (held, stops [B]): within for hold_steps + 1
    checks running, or diverged."""
    held = np.where((err.max(-1) <= tol) & healthy, held + 1, 0)
    return held, (held > hold_steps) | ~healthy


CHUNKS = 32  # at most this many jitted calls (progress updates) per batch of trials


def chunk_length(n_steps: int, chunks: int | None = None) -> int:
    """Control steps per jitted call: the smallest divisor of ``n_steps`` that splits it
    into at most ``chunks`` (default ``CHUNKS``) calls, so that every call runs one
    compiled program (a prime number of steps: one call)."""
    first = -(-n_steps // (chunks or CHUNKS))
    return next(d for d in range(first, n_steps + 1) if n_steps % d == 0)


def make_jax_batch(plant, mppi: MPPI, ctrl_cfg, sample_dt: float, n_steps: int,
                   observe: Callable | None = None, observer: Observer | None = None,
                   cond=None):
    """-> f(params, keys [B, 2], targets [B, n, D], progress=None, stop_tol=None,
    hold_steps=0) -> traces (numpy; the early stop with ``stop_tol``: ``_chunked``).

    The trials (plant + controller, vmapped over trials) run as ``lax.scan`` over control
    steps, in ``chunk_length(n_steps)``-step jitted calls that carry the state on, each one
    compiled program; ``progress(fraction)`` is called after each (a long batch shows
    its progress; the traces are those of one scan). ``observe``: plant state -> the
    controller's observation (default: the model's ``ModelState``; ``env.oracle`` passes
    the full plant state). ``observer`` (``eval.observe``, eval.observation.kind != exact):
    the controller runs on its estimate instead; then f(params, keys, targets,
    obs_keys [B, 2]) and the traces add ``obs_err`` [B, T, n], the estimate's node error at
    each control step. ``cond [P]``: the plant cable's values for a conditioned model (the
    same for every trial)."""
    if observer is not None:
        if observe is not None:
            raise ValueError("make_jax_batch: give observe (the oracle) or observer, not both")
        return _make_jax_batch_observed(plant, mppi, ctrl_cfg, sample_dt, n_steps, observer,
                                        cond)
    if observe is None:
        def observe(ps):
            return ModelState(ps.rel, ps.vel, ps.tcp, cond)
    n_sub = round(ctrl_cfg.dt / sample_dt)
    track = tracking.law(ctrl_cfg, sample_dt, jnp, move_z=_dim(plant) == 3)

    def init(params, key, target):
        ps0 = plant.init()  # the plan starts at the trial's TCP (a failure mode's start pose)
        return ps0, mppi.init(key, ps0.tcp[:4], target, params, cond)

    def chunk(params, carry, target, steps):
        def control(carry, i):
            ps, cs = carry
            nodes = plant.absolute_nodes(ps)
            err = jnp.linalg.norm(nodes - target, axis=-1)
            # i is the scan's own counter, not batched by the vmap over trials
            u, cs, info = mppi.command(cs, observe(ps), target, params, i)

            def interval(ps, _):  # the law goes on from the commanded S_TCP (an arm's)
                return plant.advance(ps, track(law_state(ps), u)), None

            ps, _ = jax.lax.scan(interval, ps, None, length=n_sub)
            return (ps, cs), {"err": err, "nodes": nodes, "action": u, "ok": ps.ok,
                              "tcp": ps.tcp[:4],
                              "qpos": ps.theta,
                              "all_nonfinite": info["all_nonfinite"],
                              "n_nonfinite": info["n_nonfinite"]}

        return jax.lax.scan(control, carry, steps)

    return _chunked(init, chunk, plant, n_steps)


def _make_jax_batch_observed(plant, mppi: MPPI, ctrl_cfg, sample_dt: float, n_steps: int,
                             observer: Observer, cond=None):
    """``make_jax_batch`` with the controller on the observer's estimate: the camera sees
    the plant after every model interval (the frames inside it, ``observe.Observer``);
    the errors that decide success are the true cable's, as without an observer."""
    n_sub = round(ctrl_cfg.dt / sample_dt)
    D = _dim(plant)
    track = tracking.law(ctrl_cfg, sample_dt, jnp, move_z=D == 3)

    def init(params, key, target, okey):
        ps0 = plant.init()
        os0 = observer.init(okey, plant.centers(ps0.theta), ps0.tcp)
        return ps0, mppi.init(key, ps0.tcp[:4], target, params, cond), os0

    def chunk(params, carry, target, steps):
        def control(carry, i):
            ps, cs, os_ = carry
            true = plant.absolute_nodes(ps)
            err = jnp.linalg.norm(true - target, axis=-1)
            obs = _with_cond(observer.estimate(os_, ps.tcp), cond)
            obs_err = jnp.linalg.norm(obs.pos + obs.tcp[None, :D] - true, axis=-1)
            u, cs, info = mppi.command(cs, obs, target, params, i)

            def interval(c, m):
                ps, os_ = c
                ps = plant.advance(ps, track(law_state(ps), u))
                # i (the scan's counter) is unbatched: the frame schedule is shared
                os_ = observer.interval(os_, plant.centers(ps.theta), ps.tcp, i * n_sub + m)
                return (ps, os_), None

            (ps, os_), _ = jax.lax.scan(interval, (ps, os_), jnp.arange(n_sub))
            return (ps, cs, os_), {"err": err, "nodes": true, "action": u, "ok": ps.ok,
                                   "tcp": ps.tcp[:4],
                                   "qpos": ps.theta, "obs_err": obs_err,
                                   "all_nonfinite": info["all_nonfinite"],
                                   "n_nonfinite": info["n_nonfinite"]}

        return jax.lax.scan(control, carry, steps)

    return _chunked(init, chunk, plant, n_steps)


def _empty_traces(tr: dict, B: int, n_steps: int) -> dict:
    """The batch's trace arrays [B, n_steps (+1 for err), ...] shaped like a call's."""
    out = {k: np.empty((B, n_steps + (k == "err")) + v.shape[2:], v.dtype)
           for k, v in tr.items() if k != "nodes"}
    out["final_nodes"] = np.empty((B,) + tr["nodes"].shape[2:], tr["nodes"].dtype)
    return out


def _stops(ok, err, held, t, i0: int, i1: int, n_steps: int, stop_tol: float,
           hold_steps: int):
    """-> the check [rows] each running row stops at within this call (-1: none), from
    its health ``ok [rows, T]`` and errors ``err [rows, L+1, n]`` of checks i0..i1; the
    counts ``held`` of trials ``t`` carry on. Check i0 was the last call's final one; no
    stop at check 0 or at the end."""
    at = np.full(len(t), -1)
    for c in range(i0 + (i0 > 0), i1 + 1):
        healthy = ok[:, c - 1] if c > 0 else np.ones(len(t), bool)
        held[t], stops = _hold(held[t], err[:, c - i0], healthy, stop_tol, hold_steps)
        if 0 < c < n_steps:
            at[(at < 0) & stops] = c
    return at


def _freeze(out: dict, tr: dict, d: int, j: int, c: int, i0: int) -> None:
    """Trial ``d`` (row ``j`` of this call) stopped at check ``c``: its traces from there
    repeat that check's entries, its final nodes are those of the check."""
    out["err"][d, c + 1:] = out["err"][d, c]
    for k in out:
        if k not in ("err", "final_nodes"):
            out[k][d, c:] = out[k][d, c - 1]
    out["final_nodes"][d] = tr["nodes"][j, c - i0]


def _shrunk(live, B: int) -> int:
    """The batch size for the running rows ``live``: halved while at most half run, at
    most three times (each size is one more compile), a multiple of the devices."""
    size = len(live)
    while (live.sum() <= size // 2 and size // 2 >= B // 8
           and sharding.round_up(size // 2) < size):
        size = sharding.round_up(size // 2)
    return size


def _chunked(init, chunk, plant, n_steps: int):
    """The driver of ``make_jax_batch``: ``init`` (params, then per trial: key, target[,
    obs key]) ->
    carry, the plant state first; ``chunk(params, carry, target, steps [L])`` -> (carry,
    traces [L, ...]), both vmapped over trials and jitted once per batch size; the check
    after each call and the final nodes from its carry's plant state.

    ``run(..., stop_tol, hold_steps)``: the early stop of ``run_mujoco_batch``, per trial.
    A trial stops at the first check where it has been within ``stop_tol`` (max node
    error, plant healthy) at its last ``hold_steps`` + 1 checks, or its plant diverged: its
    traces from there repeat that check's entries (what the call simulated past it is
    dropped) and ``simulated_steps`` says where. Between calls, once at most half the
    batch is still running, the rest go on in a batch of half the size, down to an eighth
    of B (pads repeat a running trial and are not recorded), so that stopped trials stop
    costing work. The traces come back as numpy arrays, with ``chunk_rows`` [calls]: each
    call's batch size."""
    L = chunk_length(n_steps)
    # one trial after another: an init may search (the equilibrium pose: ~2,400 model
    # steps a trial), and vmapped over a batch of 1000 its working set would not fit
    init_b = jax.jit(lambda params, *a: jax.lax.map(lambda x: init(params, *x), a))
    chunk_b = jax.jit(jax.vmap(chunk, in_axes=(None, 0, 0, None)), donate_argnums=1)

    @jax.jit
    @jax.vmap
    def end(carry, target):
        nodes = plant.absolute_nodes(carry[0])
        return jnp.linalg.norm(nodes - target, axis=-1), nodes

    def run(params, keys, targets, *obs_keys, progress: Callable | None = None,
            stop_tol: float | None = None, hold_steps: int = 0):
        B = len(targets)
        carry, tgt = init_b(params, keys, targets, *obs_keys), targets
        trial = np.arange(B)  # the trial each batch row simulates
        live = np.ones(B, bool)  # rows whose trial is still running (pads: False)
        stop = np.full(B, n_steps)
        held = np.zeros(B, int)  # consecutive checks within stop_tol, plant healthy
        out, rows = {}, []
        for i0 in range(0, n_steps, L):
            i1 = i0 + L
            carry, tr = chunk_b(params, carry, tgt, jnp.arange(i0, i1))
            e1, n1 = end(carry, tgt)  # the check at i1
            tr |= {"err": jnp.concatenate([tr["err"], e1[:, None]], 1),
                   "nodes": jnp.concatenate([tr["nodes"], n1[:, None]], 1)}
            tr = {k: v[live] for k, v in jax.device_get(tr).items()}
            rows.append(len(live))
            t = trial[live]
            out = out or _empty_traces(tr, B, n_steps)
            for k, v in tr.items():
                if k != "nodes":
                    out[k][t, i0:i0 + v.shape[1]] = v
            out["final_nodes"][t] = tr["nodes"][:, -1]
            at = np.full(len(t), -1)  # the check each trial stops at, as run_mujoco_batch
            if stop_tol is not None:
                at = _stops(out["ok"][t], tr["err"], held, t, i0, i1, n_steps, stop_tol,
                            hold_steps)
            done = at >= 0
            for j in np.flatnonzero(done):
                _freeze(out, tr, t[j], j, at[j], i0)
                stop[t[j]] = at[j]
            live[np.flatnonzero(live)[done]] = False
            if progress is not None:
                progress(1.0 if not live.any() else i1 / n_steps)
            if not live.any():
                break
            size = _shrunk(live, B)
            if size < len(live):  # the running trials, padded with the first of them
                keep = np.flatnonzero(live)
                keep = np.concatenate([keep, np.repeat(keep[:1], size - len(keep))])
                carry, tgt = sharding.put_batch(jax.tree_util.tree_map(
                    lambda x: x[keep], (carry, tgt)))
                trial, live = trial[keep], np.arange(size) < live.sum()
        out["simulated_steps"] = stop
        out["chunk_rows"] = np.asarray(rows)
        return out

    return run


def _batched_observer(observer: Observer):
    """-> (estimate, see) of a batch: the jitted, vmapped estimate, and ``see(os, caps
    [B, S, N, 3], tcp [B, S, 8], j0)``: the observer through S model intervals."""
    estimate = jax.jit(jax.vmap(observer.estimate))

    @jax.jit
    def see(os_, caps, tcp, j0):
        def one(o, x):
            c, t, j = x
            return jax.vmap(observer.interval, in_axes=(0, 0, 0, None))(o, c, t, j), None

        js = j0 + jnp.arange(caps.shape[1])
        return jax.lax.scan(one, os_, (jnp.swapaxes(caps, 0, 1), jnp.swapaxes(tcp, 0, 1),
                                       js))[0]

    return estimate, see


def run_mujoco_batch(plant, mppi: MPPI, ctrl_cfg, sample_dt: float, n_steps: int, params,
                     keys, targets, progress: Callable | None = None,
                     stop_tol: float | None = None, hold_steps: int = 0,
                     observer: Observer | None = None, obs_keys=None, cond=None) -> dict:
    """The same traces with the C MuJoCo plant (threads) and a vmapped controller.

    ``stop_tol``: once every trial has diverged or been within stop_tol (max node error) at
    its last ``hold_steps`` + 1 checks, the remaining steps are not simulated; their
    traces repeat the last entry and ``tr["simulated_steps"]`` says where the run stopped
    (``summarize`` then judges held success up to there; on a CPU this saves most of
    the time).

    ``observer``, ``obs_keys [B, 2]``: the controller runs on the observer's estimate
    (see ``make_jax_batch``); the traces add ``obs_err``. The trials start where the
    plant was built to start (its ``start``). ``cond [P]``: as in ``make_jax_batch``."""
    n_sub = round(ctrl_cfg.dt / sample_dt)
    D = _dim(plant)
    track = tracking.law(ctrl_cfg, sample_dt, np, move_z=D == 3)
    B = len(targets)
    command = jax.jit(jax.vmap(mppi.command, in_axes=(0, 0, 0, None, None)))
    if cond is not None:  # one row per trial: the observations are batched
        cond = jnp.broadcast_to(jnp.asarray(cond, jnp.float32), (B, len(cond)))
    ps = plant.init(B)
    tgt = jnp.asarray(targets)
    cs = jax.jit(jax.vmap(mppi.init, in_axes=(0, 0, 0, None, None if cond is None else 0)))(
        keys, jnp.asarray(ps.tcp[:, :4], jnp.float32), tgt, params, cond)
    names = ("err", "action", "ok", "tcp", "qpos", "all_nonfinite", "n_nonfinite")
    if observer is not None:
        names += ("obs_err",)
        os_ = jax.jit(jax.vmap(observer.init))(obs_keys, plant.capsules(ps), ps.tcp)
        estimate, see = _batched_observer(observer)
    out = {k: [] for k in names}
    held = np.zeros(B, int)  # consecutive checks within stop_tol
    simulated = n_steps
    for i in range(n_steps):
        out["err"].append(np.linalg.norm(plant.absolute_nodes(ps) - targets, axis=-1))
        if stop_tol is not None:
            held, stops = _hold(held, out["err"][-1], ps.ok, stop_tol, hold_steps)
            if stops.all() and i > 0:
                simulated = i
                for k in out:
                    out[k].extend([out[k][-1]] * (n_steps - i))
                out["err"].pop()  # the final check is appended below, as after a full run
                break
        if observer is None:
            obs = ModelState(jnp.asarray(ps.rel, jnp.float32), jnp.asarray(ps.vel, jnp.float32),
                             jnp.asarray(ps.tcp, jnp.float32), cond)
        else:
            obs = _with_cond(estimate(os_, jnp.asarray(ps.tcp, jnp.float32)), cond)
            est = np.asarray(obs.pos) + np.asarray(obs.tcp)[:, None, :D]
            out["obs_err"].append(np.linalg.norm(est - plant.absolute_nodes(ps), axis=-1))
        u, cs, info = command(cs, obs, tgt, params, jnp.int32(i))
        u = np.asarray(u, np.float64)
        tcp, seq = law_state(ps), []  # with an arm: the commanded path, not the measured
        for _ in range(n_sub):
            tcp = track(tcp, u)
            seq.append(tcp)
        if observer is None:
            ps = plant.advance(ps, np.stack(seq, 1))
        else:
            ps, caps = plant.advance(ps, np.stack(seq, 1), centres=True)
            # the TCP each interval ended at, as the plant keeps it (a diverged trial holds)
            tcps = np.where(ps.ok[:, None, None], np.stack(seq, 1), ps.tcp[:, None])
            os_ = see(os_, jnp.asarray(caps, jnp.float32), jnp.asarray(tcps, jnp.float32),
                      jnp.int32(i * n_sub))
        for k, v in (("action", u), ("ok", ps.ok.copy()), ("tcp", ps.tcp[:, :4].copy()),
                     ("qpos", ps.theta[:, 1:1 + plant.nq].copy()),
                     ("all_nonfinite", np.asarray(info["all_nonfinite"])),
                     ("n_nonfinite", np.asarray(info["n_nonfinite"]))):
            out[k].append(v)
        if progress is not None:
            progress((i + 1) / n_steps)
    out["err"].append(np.linalg.norm(plant.absolute_nodes(ps) - targets, axis=-1))
    tr = {k: np.stack(v, 1) for k, v in out.items()}
    tr["final_nodes"] = plant.absolute_nodes(ps)
    tr["simulated_steps"] = np.full(B, simulated)
    return tr


def _dim(plant) -> int:
    """Coordinates per node of the plant's observations: 2 (xy) or 3 (xyz)."""
    return getattr(plant, "dim", 2)


def summarize(tr: dict, dt: float, tol: float) -> dict:
    """Per-trial success, time to success and failure reason; the batch figures."""
    err_max = tr["err"].max(-1)  # [B, T+1]
    B, T1 = err_max.shape
    healthy = np.concatenate([np.ones((B, 1), bool), tr["ok"]], 1)  # before each check
    hit = (err_max <= tol) & healthy
    success = hit.any(1)
    first = np.where(success, hit.argmax(1), T1 - 1)
    diverged = ~tr["ok"][:, -1]
    reason = np.where(success, "success", np.where(diverged, "plant_diverged", "timeout"))
    times = first * dt
    # held: within tolerance (and healthy) at every check from the first success to the
    # end of the trial (or to where a C MuJoCo batch stopped early: held_checked_until_s)
    until = np.asarray(tr.get("simulated_steps", np.full(B, T1 - 1)))
    checks = np.arange(T1)[None]
    window = (checks >= first[:, None]) & (checks <= until[:, None])
    held = success & np.all(hit | ~window, 1)
    held_s = np.where(held, (until - first) * dt, 0.0)  # 0 for a success at the last check
    final_all = tr["err"][:, -1].max(-1)  # at the end of the trial
    rows = np.arange(B)
    final_err = tr["err"][rows, first]  # [B, n] at success, else at the end
    events = tr["all_nonfinite"].sum(1)
    s = success
    pct = (lambda q: float(np.percentile(times[s], q)) if s.any() else None)  # noqa: E731
    return {
        "per_trial": {"success": success, "held": held, "held_s": held_s,
                      "time_s": np.where(success, times, np.nan),
                      "reason": reason, "final_max_err_m": final_err.max(-1),
                      "final_mean_err_m": final_err.mean(-1), "end_max_err_m": final_all,
                      "nonfinite_events": events},
        "n_trials": int(B), "n_success": int(s.sum()),
        "success_rate": float(s.mean()),
        "n_held_success": int(held.sum()), "held_success_rate": float(held.mean()),
        "held_checked_until_s": float(until.min() * dt),
        "mean_time_s": float(times[s].mean()) if s.any() else None,
        "min_time_s": float(times[s].min()) if s.any() else None,
        "max_time_s": float(times[s].max()) if s.any() else None,
        "time_to_success_percentiles_s": {str(q): pct(q) for q in (10, 50, 90)},
        "end_max_err_cm": {"mean": float(100 * final_all.mean()),
                           "median": float(100 * np.median(final_all)),
                           "max": float(100 * final_all.max())},
        "final_max_err_cm_mean": float(100 * final_err.max(-1).mean()),
        "final_mean_err_cm_mean": float(100 * final_err.mean()),
        "n_plant_diverged": int((reason == "plant_diverged").sum()),
        "mppi_all_nonfinite_events": int(events.sum()),
        "mppi_nonfinite_samples": int(tr["n_nonfinite"].sum()),
    }
