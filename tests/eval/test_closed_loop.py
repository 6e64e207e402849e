"""Closed-loop trials: targets, the summary (first crossing vs held), determinism, the C
plant's early stop, the oracle, the controller seed (tiny, CPU); in 3D, the C plant with
the spatial cable and the batched loop with the spatial jax plant."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from dlo_jax.config import ConfigError, ControllerConfig, EvalConfig, SimConfig
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.eval import closed_loop
from dlo_jax.env import targets
from dlo_jax.env.plant import MujocoPlant
from dlo_jax.sim import tracking
from tests.eval import closed_loop_golden
from tests.env.test_plant import DT as DT3
from tests.env.test_plant import REP as REP3
from tests.env.test_plant import SIM as SIM3
from tests.toys import DT, cfg, rigid_step


def test_summary_counts_success_time_and_failure_reasons():
    err = np.full((3, 5, 2), 0.05)
    err[0, 2:] = 0.01  # success at check 2
    ok = np.ones((3, 4), bool)
    ok[2, 1:] = False  # trial 2 diverged
    tr = {"err": err, "ok": ok, "all_nonfinite": np.zeros((3, 4), bool),
          "n_nonfinite": np.zeros((3, 4), int)}
    tr["all_nonfinite"][1, 0] = True
    s = closed_loop.summarize(tr, 0.2, 0.02)
    assert s["n_success"] == 1 and s["mean_time_s"] == pytest.approx(0.4)
    assert list(s["per_trial"]["reason"]) == ["success", "timeout", "plant_diverged"]
    assert s["mppi_all_nonfinite_events"] == 1 and s["n_plant_diverged"] == 1


def test_bad_targets_and_eval_values():
    sim = SimConfig()
    good = np.zeros((2, 10, 2)) + [0.3, 0.0]
    targets.check_target(good, 10, sim)
    with pytest.raises(ConfigError, match="expected"):
        targets.check_target(good[:, :9], 10, sim)
    with pytest.raises(ConfigError, match="non-finite"):
        targets.check_target(np.where(good > 0.2, np.nan, good), 10, sim)
    with pytest.raises(ConfigError, match="reaches"):
        targets.check_target(good - [1.0, 0.0], 10, sim)
    for kw, key in (({"u_shape_pose": (-0.2, 0.3, 0.0)}, "eval.u_shape_pose"),
                    ({"task": "knot"}, "eval.task"), ({"n_trials": 0}, "eval.n_trials"),
                    ({"success_tol": 0.0}, "eval.success_tol"), ({"model": "x"}, "eval.model")):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            EvalConfig.from_dict(kw, sim)


def test_u_target_is_the_settled_equilibrium_whatever_the_dataset():
    """The paper U target: settled (remaining motion <= 0.1 mm, the last second's motion
    below that), independent of the dataset's protocol or duration, and a true
    equilibrium: holding the TCP 10 s more moves no node by more than 0.1 mm."""
    import mujoco

    from dlo_jax.config import DatasetConfig, RepresentationConfig
    from dlo_jax.sim.model import build_model, capsule_centers, chain

    sim, ev = SimConfig(), EvalConfig()
    u = targets.u_shape_equilibrium(sim, ev, RepresentationConfig())
    assert u.remaining_motion_mm <= 0.1 and u.last_second_motion_mm <= 0.1
    for ds in (DatasetConfig(protocol="tracking", n_waypoints=12, move_time=0.4),
               DatasetConfig(duration=2.0, move_time=1.0)):
        np.testing.assert_array_equal(targets.u_shape(sim, ds, ev)[0], u.nodes)
    assert u.nodes[0, :, 1].max() > 0.1  # a U bulging to +y
    m = build_model(sim)
    d = mujoco.MjData(m)
    ch = chain(sim)
    d.qpos[:] = u.qpos
    np.testing.assert_allclose(capsule_centers(d.qpos.copy(), ch), u.capsules, atol=1e-12)
    x, y, psi = ev.u_shape_pose
    d.mocap_pos[0] = [x, y, sim.tcp_height]
    d.mocap_quat[0] = [np.cos(psi / 2), 0, 0, np.sin(psi / 2)]
    for _ in range(10_000):
        mujoco.mj_step(m, d)
    assert np.linalg.norm(capsule_centers(d.qpos.copy(), ch) - u.capsules, axis=-1).max() < 1e-4


@pytest.mark.parametrize("pose,match", [
    ((0.02, 0.0, 0.0), "grip breaks"),  # pushes the straight cable along its axis
    ((0.0, 0.001, 0.0), "start shape"),  # moves every node by < success_tol
])
def test_u_poses_that_do_not_make_a_target_are_refused(pose, match):
    from dlo_jax.config import RepresentationConfig

    with pytest.raises(ConfigError, match=r"eval\.u_shape_pose=.*" + match):
        targets.u_shape_equilibrium(SimConfig(), EvalConfig(u_shape_pose=pose),
                                    RepresentationConfig())


def test_u_pose_outside_the_controllers_box_is_refused():
    with pytest.raises(ConfigError, match=r"eval\.u_shape_pose=.*psi=5.*psi_bounds"):
        targets.check_u_pose(EvalConfig(u_shape_pose=(0.3, 0.0, 5.0)), ControllerConfig(),
                            SimConfig())
    targets.check_u_pose(EvalConfig(), ControllerConfig(), SimConfig())


def test_closed_loop_is_deterministic_for_a_seed():
    from dlo_jax.env.plant import JaxPlant
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds = tiny_sim(), tiny_ds("/tmp")
    plant = JaxPlant(sim, ds.representation, DT)
    c = cfg(n_samples=8, horizon=2, noise_window=8)
    mp = make_mppi(c, rigid_step, {},
                   Scene(2, DT, sim.tcp_height, (sim.clamp_vertex_x, 0.0), sim.reach))
    run = closed_loop.make_jax_batch(plant, mp, c, DT, 4)
    tgt = plant.absolute_nodes(plant.init())[None] + jnp.asarray([0.004, 0.002])
    out = [jax.tree_util.tree_map(np.asarray, run({}, jax.random.split(jax.random.PRNGKey(s), 1), tgt))
           for s in (0, 0, 1)]
    for k in out[0]:
        np.testing.assert_array_equal(out[0][k], out[1][k], err_msg=k)
    assert not np.array_equal(out[0]["action"], out[2]["action"])  # the seed matters


def test_chunk_length_divides_the_steps_into_at_most_32_calls():
    # 4500 control steps (a 90 s lab trial at 0.02 s): ceil(4500 / 32) = 141, the first
    # divisor from there is 150 (30 calls); 4507 is prime: one call
    assert [closed_loop.chunk_length(n) for n in (4500, 150, 12, 64, 7, 1, 4507)] == \
        [150, 5, 1, 2, 1, 1, 4507]


def test_jax_batch_in_chunks_equals_one_scan_and_reports_progress(monkeypatch):
    """The chunked run (8 steps in 4 calls of 2) gives one scan's traces exactly, and its
    progress goes 1/4, 2/4, 3/4, 1."""
    from dlo_jax.env.plant import JaxPlant
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds = tiny_sim(), tiny_ds("/tmp")
    plant = JaxPlant(sim, ds.representation, DT)
    c = cfg(n_samples=8, horizon=2, noise_window=4)
    mp = make_mppi(c, rigid_step, {},
                   Scene(2, DT, sim.tcp_height, (sim.clamp_vertex_x, 0.0), sim.reach))
    tgt = plant.absolute_nodes(plant.init())[None] + jnp.asarray([0.004, 0.002])
    keys = jax.random.split(jax.random.PRNGKey(3), 1)
    seen = []
    monkeypatch.setattr(closed_loop, "CHUNKS", 4)
    chunked = closed_loop.make_jax_batch(plant, mp, c, DT, 8)({}, keys, tgt, progress=seen.append)
    monkeypatch.setattr(closed_loop, "CHUNKS", 1)
    whole = closed_loop.make_jax_batch(plant, mp, c, DT, 8)({}, keys, tgt)
    assert seen == [0.25, 0.5, 0.75, 1.0]
    assert chunked["err"].shape == (1, 9, tgt.shape[1]) and chunked["action"].shape == (1, 8, 4)
    assert list(chunked.pop("chunk_rows")) == [1] * 4 and list(whole.pop("chunk_rows")) == [1]
    for k in whole:
        np.testing.assert_array_equal(np.asarray(chunked[k]), np.asarray(whole[k]), err_msg=k)


def test_jax_batch_early_stop_drops_finished_trials_and_halves_the_batch(monkeypatch):
    """Four trials, three with targets near their start (within tolerance from the first
    check), one 3 cm off: a trial stops at the first check where its last hold_steps + 1
    checks were within, as the C plant's batch stops (found by hand from the run without
    the stop), the batch goes on with half the rows once at most half run, and every trace
    equals the full run's up to the stop and repeats its last entry after it; the
    summary's successes and times are unchanged."""
    from dlo_jax.env.plant import JaxPlant
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds = tiny_sim(), tiny_ds("/tmp")
    plant = JaxPlant(sim, ds.representation, DT)
    c = cfg(n_samples=8, horizon=2, noise_window=4)
    mp = make_mppi(c, rigid_step, {},
                   Scene(2, DT, sim.tcp_height, (sim.clamp_vertex_x, 0.0), sim.reach))
    start = plant.absolute_nodes(plant.init())
    tgt = jnp.stack([start + 0.001, start + 0.002, start - 0.001, start + jnp.asarray([0.0, 0.03])])
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    monkeypatch.setattr(closed_loop, "CHUNKS", 4)
    run = closed_loop.make_jax_batch(plant, mp, c, DT, 8)
    tol, hold = 0.01, 1  # trial 0 stops at check 1, inside the first call (of 2 steps)
    full = run({}, keys, tgt)
    short = run({}, keys, tgt, stop_tol=tol, hold_steps=hold)
    # by hand, as run_mujoco_batch checks: the first check i in 1..7 where the last hold + 1
    # checks were within tol (the plant healthy before each) or the plant diverged
    expect = []
    for j in range(4):
        ok = np.concatenate([[True], full["ok"][j]])  # healthy before each check
        good = (full["err"][j].max(-1) <= tol) & ok
        hits = [i for i in range(1, 8) if (i >= hold and good[i - hold:i + 1].all()) or not ok[i]]
        expect.append(hits[0] if hits else 8)
    assert expect[0] == 1 and sum(e < 8 for e in expect) >= 2 and expect[3] == 8  # premise
    np.testing.assert_array_equal(short["simulated_steps"], expect)
    rows = [4]  # by hand: after each call, halve while at most half the rows still run
    for i1 in (2, 4, 6):  # (down to 4 // 8 = 0 rows: no floor at this size)
        running, size = sum(e > i1 for e in expect), rows[-1]
        while running <= size // 2 and size // 2 >= 4 // 8:
            size //= 2
        rows.append(size)
    assert list(short["chunk_rows"]) == rows and rows[-1] < 4
    assert list(full["chunk_rows"]) == [4] * 4
    for j, s in enumerate(expect):
        for k in ("err", "action", "ok", "tcp", "qpos"):
            n = s + 1 if k == "err" else s
            np.testing.assert_allclose(short[k][j, :n], full[k][j, :n], rtol=1e-6, atol=1e-7,
                                       err_msg=f"{k} of trial {j}")
            assert (short[k][j, n:] == short[k][j, n - 1]).all(), (k, j)
        # the final nodes are those of the stop's check
        np.testing.assert_allclose(np.linalg.norm(short["final_nodes"][j] - tgt[j], axis=-1),
                                   short["err"][j, s], rtol=1e-6)
    np.testing.assert_allclose(short["final_nodes"][3], full["final_nodes"][3], atol=1e-7)
    a, b = (closed_loop.summarize(t, c.dt, tol) for t in (full, short))
    assert a["n_success"] == b["n_success"] >= 3
    np.testing.assert_array_equal(a["per_trial"]["time_s"], b["per_trial"]["time_s"])


def test_c_plant_early_stop_leaves_the_figures_unchanged():
    from dlo_jax.env.plant import MujocoPlant
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds = tiny_sim(), tiny_ds("/tmp")
    plant = MujocoPlant(sim, ds.representation, DT)
    c = cfg(n_samples=8, horizon=2, noise_window=8)
    mp = make_mppi(c, rigid_step, {},
                   Scene(2, DT, sim.tcp_height, (sim.clamp_vertex_x, 0.0), sim.reach))
    start = plant.absolute_nodes(plant.init(1))
    tgt = np.concatenate([start + [0.002, 0.0], start + [0.003, 0.001]]).astype(np.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    full = closed_loop.run_mujoco_batch(plant, mp, c, DT, 6, {}, keys, tgt)
    short = closed_loop.run_mujoco_batch(plant, mp, c, DT, 6, {}, keys, tgt, stop_tol=0.02)
    for k in full:
        assert full[k].shape == short[k].shape, k
    a, b = (closed_loop.summarize(t, c.dt, 0.02) for t in (full, short))
    assert a["n_success"] == b["n_success"] == 2
    np.testing.assert_array_equal(a["per_trial"]["time_s"], b["per_trial"]["time_s"])


def test_oracle_predicts_exactly_what_the_plant_then_does():
    """With the simulator as MPPI's model, the cost of a sequence is the cost of what the
    plant does when the sequence is applied (tiny 6-capsule cable, jax plant)."""
    from dlo_jax.config import RepresentationConfig
    from dlo_jax.env.oracle import make_oracle
    from dlo_jax.env.plant import JaxPlant
    from tests.conftest import tiny_sim

    sim = tiny_sim()
    rep = RepresentationConfig(n_nodes=2, stride=2, offset=1)
    plant = JaxPlant(sim, rep, DT)
    step, observe = make_oracle(plant)
    c = cfg(horizon=3, r=(1.0,), q=(10.0,), terminal_weight=2.0)
    mp = make_mppi(c, step, jnp.zeros(()), Scene(2, DT, sim.tcp_height, (0.05, 0.0), 0.05))
    ps = plant.init()
    target = plant.absolute_nodes(ps) + jnp.asarray([0.01, 0.005])
    V = mp.clip(jnp.asarray([[[0.01, 0.0, 0.15, 0.1], [0.02, 0.01, 0.15, 0.2],
                              [0.02, 0.01, 0.15, 0.2]]], jnp.float32))
    s = float(mp.costs(observe(ps), target, V)[0])
    track = tracking.law(c, DT, jnp)
    shape, prev, by_hand = [], ps.tcp[:4], 0.0
    for u in V[0]:
        for _ in range(round(c.dt / DT)):
            ps = plant.advance(ps, track(ps.tcp, u))
        e = plant.absolute_nodes(ps) - target
        shape.append(0.5 * 10.0 * float(jnp.sum(e * e)))
        by_hand += 0.5 * float(jnp.sum((u - prev) ** 2))
        prev = u
    by_hand += sum(shape[:-1]) + 2.0 * shape[-1]
    assert bool(ps.ok) and shape[-1] > 0
    assert s == pytest.approx(by_hand, rel=1e-5)


def test_summary_tells_held_success_from_a_first_crossing():
    """Trial 0 reaches the tolerance and stays; trial 1 crosses it once and leaves (the
    paper counts it, held success does not); trial 2 never gets there; trial 3 holds until
    an early-stopped batch ended (held up to there, and the summary says until when);
    trial 4 holds to that stop and leaves the tolerance after it."""
    from dlo_jax.eval.closed_loop import summarize

    tol, T = 0.02, 6
    e = np.array([[0.05, 0.03, 0.01, 0.01, 0.01, 0.01, 0.01],
                  [0.05, 0.01, 0.03, 0.06, 0.08, 0.1, 0.16],
                  [0.05, 0.05, 0.04, 0.04, 0.03, 0.03, 0.03],
                  [0.05, 0.01, 0.01, 0.01, 0.01, 0.01, 0.01],
                  [0.05, 0.01, 0.01, 0.03, 0.05, 0.05, 0.05]])
    tr = {"err": np.repeat(e[:, :, None], 3, -1), "ok": np.ones((5, T), bool),
          "all_nonfinite": np.zeros((5, T), bool), "n_nonfinite": np.zeros((5, T), int)}
    s = summarize(tr, 0.5, tol)
    np.testing.assert_array_equal(s["per_trial"]["success"], [True, True, False, True, True])
    np.testing.assert_array_equal(s["per_trial"]["held"], [True, False, False, True, False])
    np.testing.assert_allclose(s["per_trial"]["held_s"], [2.0, 0.0, 0.0, 2.5, 0.0])
    assert s["success_rate"] == 0.8 and s["held_success_rate"] == 0.4
    assert s["held_checked_until_s"] == T * 0.5
    np.testing.assert_allclose(s["per_trial"]["end_max_err_m"], e[:, -1])
    assert s["time_to_success_percentiles_s"]["50"] == pytest.approx(0.5)
    tr["simulated_steps"] = np.full(5, 2)  # a C MuJoCo batch that stopped after check 2
    s = summarize(tr, 0.5, tol)
    np.testing.assert_array_equal(s["per_trial"]["held"], [True, False, False, True, True])
    assert s["held_checked_until_s"] == 1.0


def test_controller_seed_seeds_the_trials_mppi_noise():
    """controller.seed was recorded but never read (eval.seed seeded MPPI): now it is the
    seed of the trials' keys, and eval.seed is refused naming it."""
    from dlo_jax.stages.control import trial_keys
    from dlo_jax.stages.pipeline import parse

    k0 = np.asarray(trial_keys(ControllerConfig(), 3))
    np.testing.assert_array_equal(k0, np.asarray(jax.random.split(jax.random.PRNGKey(0), 3)))
    np.testing.assert_array_equal(k0, np.asarray(trial_keys(ControllerConfig(seed=0), 3)))
    assert not np.array_equal(k0, np.asarray(trial_keys(ControllerConfig(seed=7), 3)))
    assert parse({"controller": {"seed": 7}})["controller"].seed == 7
    with pytest.raises(ConfigError, match=r"^eval\.seed=1: removed: controller\.seed"):
        parse({"eval": {"seed": 1}})


def test_closed_loop_traces_are_those_recorded_before_the_layout_moved():
    """The traces of ``closed_loop_golden.py`` (both plants, MPPI over a small MLP)
    recorded at commit 870d8a8, before the plants and trials moved to ``dlo_jax/eval``,
    replayed through today's code, on commands that move: flags and counts equal, floats
    to float32 rounding (the recording's bits are those of its CPU's instruction set and
    of the chain sweeps then unrolled: an AMD host differs in the last bit of 61 % of the
    actions). The jax plant's traces have since gained where each trial stopped and the
    batch size of each call."""
    want = np.load(closed_loop_golden.GOLDEN)
    got = closed_loop_golden.flat(closed_loop_golden.scenarios())
    assert sorted(set(got) - set(want.files)) == ["jax_mlp/chunk_rows", "jax_mlp/simulated_steps"]
    for k in want.files:
        if np.issubdtype(want[k].dtype, np.floating):
            np.testing.assert_allclose(got[k], want[k], rtol=1e-5, atol=1e-6, err_msg=k)
        else:
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    np.testing.assert_array_equal(got["jax_mlp/simulated_steps"], closed_loop_golden.STEPS)
    assert np.abs(want["jax_mlp/action"][..., :2]).max() > 0.01  # the TCP is moved


SHIFT = np.array([0.004, -0.003, 0.008])  # the target: the start nodes moved, z most
CTRL = ControllerConfig(n_samples=32, horizon=3, dt=0.04, noise_window=6, r=(0.0,),
                        noise_std=(0.01, 0.01, 0.01, 0.0), temperature_mode="adaptive",
                        warm_start="hold", x_bounds=(0.0, 0.04), y_bounds=(-0.02, 0.02),
                        z_bounds=(0.14, 0.17))


def _mppi():
    CTRL.check_against_sim(SIM3)
    cx, cz = SIM3.clamp_vertex
    return make_mppi(CTRL, rigid_step, {},
                     Scene(2, DT3, SIM3.tcp_height, (cx, 0.0), SIM3.reach, dim=3, clamp_z=cz))


def test_3d_trials_on_the_c_plant():
    cp = MujocoPlant(SIM3, REP3, DT3)
    start = cp.absolute_nodes(cp.init(1))[0]
    targets = np.stack([start + SHIFT] * 2).astype(np.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    tc = closed_loop.run_mujoco_batch(cp, _mppi(), CTRL, DT3, 8, {}, keys, targets)
    # errors in xyz: at t = 0 every node is |SHIFT| off, the 3D distance
    np.testing.assert_allclose(tc["err"][:, 0], np.linalg.norm(SHIFT), rtol=1e-5)
    assert tc["ok"].all() and tc["final_nodes"].shape == (2, 2, 3)
    a = tc["action"][..., 2]
    assert (a >= 0.14 - 1e-7).all() and (a <= 0.17 + 1e-7).all()
    # the controller lifts the TCP (the target is mostly up); the real cable lags what
    # the rigid model predicts, so the TCP goes beyond SHIFT while the error falls
    assert (tc["tcp"][:, -1, 2] - SIM3.tcp_height > SHIFT[2]).all()
    assert (tc["err"][:, -1].mean(-1) < tc["err"][:, 0].mean(-1)).all()
    # success is judged on the 3D error: the start, |SHIFT| off in 3D but only
    # |SHIFT_xy| = 5 mm in xy, is no success at 0.6 |SHIFT| = 5.7 mm
    tol = 0.6 * np.linalg.norm(SHIFT)
    assert np.linalg.norm(SHIFT[:2]) < tol
    per = closed_loop.summarize(tc, CTRL.dt, tol)["per_trial"]
    assert not (per["success"] & (per["time_s"] == 0)).any()


@struct.dataclass
class _State:
    theta: jnp.ndarray
    tcp: jnp.ndarray
    rel: jnp.ndarray
    vel: jnp.ndarray
    ok: jnp.ndarray


class _RigidPlant:
    """A 3D plant whose nodes move rigidly with the TCP: the loop's plumbing by hand."""

    dim = 3

    def init(self):
        tcp = jnp.zeros((8,), jnp.float32).at[2].set(SIM3.tcp_height)
        rel = jnp.asarray([[0.01, 0.0, 0.002], [0.03, 0.0, 0.006]], jnp.float32)
        return _State(jnp.zeros(1), tcp, rel, jnp.zeros_like(rel), jnp.asarray(True))

    def advance(self, ps, tcp_new):
        return ps.replace(tcp=tcp_new)

    def absolute_nodes(self, ps):
        return ps.rel + ps.tcp[None, :3]


def test_the_batched_loop_moves_z_for_a_3d_plant():
    """The jax loop with a 3D plant: the tracking law moves z (the plant's dim), errors
    are xyz; the rigid plant is the model, so the optimum TCP is the start + SHIFT."""
    plant = _RigidPlant()
    start = np.asarray(plant.absolute_nodes(plant.init()))
    targets = jnp.asarray(np.stack([start + SHIFT] * 2), jnp.float32)
    tr = closed_loop.make_jax_batch(plant, _mppi(), CTRL, DT3, 25)(
        {}, jax.random.split(jax.random.PRNGKey(0), 2), targets)
    np.testing.assert_allclose(tr["err"][:, 0], np.linalg.norm(SHIFT), rtol=1e-5)
    # MPPI's own jitter (sigma 1 cm, K 32) stays: within 2.5 mm of the optimum, z risen
    np.testing.assert_allclose(tr["tcp"][:, -1, :3], [[0.0, 0.0, SIM3.tcp_height] + SHIFT] * 2,
                               atol=2.5e-3)
    assert (tr["tcp"][:, -1, 2] - SIM3.tcp_height > 0.5 * SHIFT[2]).all()
    assert (tr["err"][:, -1] < 2.5e-3).all()


class _RigidPlant2D:
    """The jax plant's interface, nodes riding rigidly with the TCP (2 nodes)."""

    def init(self):
        from dlo_jax.env.plant import PlantState

        rel = jnp.asarray([[0.02, 0.0], [0.04, 0.0]], jnp.float32)
        return PlantState(jnp.zeros(3), jnp.zeros(3), jnp.zeros(8).at[2].set(0.15), rel,
                          jnp.zeros_like(rel), jnp.asarray(True))

    def absolute_nodes(self, ps):
        return ps.rel + ps.tcp[None, :2]

    def advance(self, ps, tcp):
        return ps.replace(tcp=tcp)


def test_closed_loop_tells_a_conditioned_model_the_plant_cable():
    """Both loops: every model step MPPI rolls out (K samples x horizon, every trial) is
    given the eval cable's values (``cable_cond`` of the plant's sim). The spy model
    predicts NaN unless the values it is given are ``params["expect"]``: told another
    cable, every sample of every step is non-finite."""
    from dlo_jax.config import ModelConfig
    from dlo_jax.model import conditioning
    from dlo_jax.model.dynamics import init_params, make_dynamics
    from dlo_jax.model.train import fit_normalizer

    g = closed_loop_golden
    names = ("radius", "damping")
    rng = np.random.default_rng(0)
    x = (rng.normal(size=(50, 2, 2)) * 0.01).astype(np.float32)
    vals = np.stack([np.geomspace(0.002, 0.008, 50), np.geomspace(0.1, 2.0, 50)], -1)
    norm = fit_normalizer(x, x, (rng.normal(size=(50, 8)) * 0.01).astype(np.float32),
                          vals, names)
    mcfg = ModelConfig(kind="mlp", hidden=16, layers=1, condition=names)
    params = init_params(mcfg, 2, norm, jax.random.PRNGKey(3))
    _, step, _ = make_dynamics(mcfg, 2, g.DT)

    def spy(p, s, tcp):
        out = step(p, s, tcp)
        told = jnp.all(jnp.abs(s.cond - p["expect"]) <= 1e-7 * jnp.abs(p["expect"]))
        return out.replace(pos=jnp.where(told, out.pos, jnp.nan))

    mp = make_mppi(g.CTRL, spy, params,
                   Scene(2, g.DT, g.SIM.tcp_height, (g.SIM.clamp_vertex_x, 0.0), g.SIM.reach))
    cond = conditioning.cable_cond(names, g.SIM)
    np.testing.assert_allclose(cond, [g.SIM.cable.radius, g.SIM.cable.damping], rtol=1e-6)
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    jp = _RigidPlant2D()  # the batched loop's observation, without compiling a cable step
    start = np.asarray(jp.absolute_nodes(jp.init()))
    tgt = np.stack([start + [0.004, 0.002]] * 2).astype(np.float32)
    run = closed_loop.make_jax_batch(jp, mp, g.CTRL, g.DT, 2, cond=cond)
    for expect, bad in ((cond, 0), (cond * 0.5, g.CTRL.n_samples)):
        p = {**params, "expect": expect}
        tr = jax.tree_util.tree_map(np.asarray, run(p, keys, jnp.asarray(tgt)))
        assert (tr["n_nonfinite"] == bad).all(), tr["n_nonfinite"]
    tr = closed_loop.run_mujoco_batch(MujocoPlant(g.SIM, g.REP, g.DT), mp, g.CTRL, g.DT, 1,
                                      {**params, "expect": cond * 2}, keys, tgt, cond=cond * 2)
    assert (tr["n_nonfinite"] == 0).all(), tr["n_nonfinite"]
    with pytest.raises(ValueError, match="needs the cable's values"):  # never silently blind
        closed_loop.make_jax_batch(jp, mp, g.CTRL, g.DT, 1)(params, keys, jnp.asarray(tgt))
