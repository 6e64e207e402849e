"""Dataset generation: storage, reuse, resume, rejection, and bad directories."""
import dataclasses
import json

import numpy as np
import pytest

from dlo_jax import DatasetError, load_dataset
from dlo_jax.data.generate import dataset_dir, generate
from dlo_jax.data.store import seal
from dlo_jax.sim.backends import MujocoSimulator
from tests.conftest import tiny_ds, tiny_sim


class Faulty(MujocoSimulator):
    """C simulator that poisons chosen trajectory ids or dies after some calls."""

    def __init__(self, sim, ds, nan_ids=(), die_after=None):
        super().__init__(sim, ds)
        self.nan_ids, self.die_after, self.calls, self.ids = set(nan_ids), die_after, 0, None

    def simulate(self, waypoints, progress=None):
        if self.die_after is not None and self.calls >= self.die_after:
            raise KeyboardInterrupt("killed")
        self.calls += 1
        q = super().simulate(waypoints, progress)
        for row, wp in enumerate(waypoints):
            tid = self._id_of(wp)
            if tid in self.nan_ids:
                q[row, 5:] = np.nan
        return q

    def _id_of(self, wp):
        from dlo_jax.sim import tcp_path

        for tid in range(100):
            if np.allclose(tcp_path.sample_waypoints(self.ds, self.sim, [tid])[0], wp):
                return tid
        return -1


def test_generate_load_and_reuse(cache):
    sim, ds = tiny_sim(), tiny_ds(cache)
    fig = generate(sim, ds, progress=False)
    assert fig["n_trajectories"] == 6 and fig["n_rejected"] == 0 and not fig["reused"]
    assert fig["steps_per_second"] > 0
    data = load_dataset(fig["dataset_dir"])
    T = 0.4 / 0.001 / 20 + 1
    assert data.capsule_pos.shape == (6, T, 6, 3)
    assert data.tcp_pose.shape == (6, T, 4) and data.tcp_vel.shape == (6, T, 4)
    np.testing.assert_array_equal(data.traj_id, np.arange(6))
    # starts straight at rest, TCP at the origin
    np.testing.assert_allclose(data.capsule_pos[:, 0, :, 0], np.tile(0.01 * np.arange(6), (6, 1)), atol=1e-6)
    np.testing.assert_allclose(data.tcp_pose[:, 0], [[0, 0, 0.15, 0]] * 6, atol=1e-7)
    # the TCP reached its target and the gripped capsule followed it
    np.testing.assert_allclose(data.tcp_pose[:, -1], data.waypoints[:, -1], atol=1e-6)
    np.testing.assert_allclose(data.capsule_pos[:, -1, 0], data.tcp_pose[:, -1, :3], atol=2e-4)
    man = json.loads((data.path / "manifest.json").read_text())
    assert man["complete"] and man["config_hash"] in str(data.path) and man["seed"] == 0
    assert [e["n"] for e in man["shards"]] == [4, 2]
    again = generate(sim, ds, progress=False)
    assert again["reused"] and again["dataset_dir"] == fig["dataset_dir"]


def test_resume_after_interruption_gives_the_same_dataset(cache, tmp_path):
    sim = tiny_sim()
    ds = tiny_ds(cache, n_trajectories=10, shard_size=3)
    with pytest.raises(KeyboardInterrupt):
        generate(sim, ds, simulator=Faulty(sim, ds, die_after=2), progress=False)
    root = dataset_dir(sim, ds)
    man = json.loads((root / "manifest.json").read_text())
    assert not man["complete"] and len(man["shards"]) == 2
    with pytest.raises(DatasetError, match="incomplete"):
        load_dataset(root)
    fig = generate(sim, ds, progress=False)
    assert fig["n_trajectories"] == 10
    resumed = load_dataset(root)
    ref = generate(sim, tiny_ds(tmp_path / "other", n_trajectories=10, shard_size=3), progress=False)
    clean = load_dataset(ref["dataset_dir"])
    np.testing.assert_array_equal(resumed.traj_id, np.arange(10))
    np.testing.assert_array_equal(resumed.capsule_pos, clean.capsule_pos)


def test_non_finite_trajectories_are_rejected_and_counted(cache):
    sim, ds = tiny_sim(), tiny_ds(cache)
    fig = generate(sim, ds, simulator=Faulty(sim, ds, nan_ids={1, 4}), progress=False)
    assert fig["n_trajectories"] == 6 and fig["n_rejected"] == 2
    assert fig["rejected"]["non_finite"] == 2
    data = load_dataset(fig["dataset_dir"])
    assert 1 not in data.traj_id and 4 not in data.traj_id and len(data) == 6
    assert np.isfinite(data.capsule_pos).all()
    assert data.manifest["rejected_ids"] == [1, 4]


def test_directory_of_another_config_is_never_overwritten(cache):
    sim, ds = tiny_sim(), tiny_ds(cache)
    fig = generate(sim, ds, progress=False)
    man_path = dataset_dir(sim, ds) / "manifest.json"
    man = json.loads(man_path.read_text())
    man["config_hash"] = "0123456789abcdef"
    man.pop("sha256")  # resealed, as another config's manifest would be, not an edited one
    man_path.write_text(json.dumps(seal(man)))
    before = {p: p.read_bytes() for p in dataset_dir(sim, ds).rglob("*") if p.is_file()}
    with pytest.raises(DatasetError, match="another config"):
        generate(sim, ds, progress=False)
    after = {p: p.read_bytes() for p in dataset_dir(sim, ds).rglob("*") if p.is_file()}
    assert before == after and fig["n_trajectories"] == 6


def test_altered_shard_is_detected_on_load(cache):
    fig = generate(tiny_sim(), tiny_ds(cache), progress=False)
    f = next((dataset_dir(tiny_sim(), tiny_ds(cache)) / "shards").glob("*/capsule_pos.npy"))
    f.write_bytes(f.read_bytes()[:-8])
    with pytest.raises(DatasetError, match="capsule_pos.npy"):
        load_dataset(fig["dataset_dir"])


def test_model_representation_of_a_dataset(cache):
    data = load_dataset(generate(tiny_sim(), tiny_ds(cache), progress=False)["dataset_dir"])
    st = data.model_state()
    T = data.capsule_pos.shape[1]
    assert st["pos"].shape == (6, T, 2, 2) and st["vel"].shape == (6, T, 2, 2)
    assert st["tcp"].shape == (6, T, 8)
    # nodes are capsules 1 and 3 (offset 1, stride 2), relative to the TCP
    np.testing.assert_allclose(st["pos"][:, :, 1], data.capsule_pos[:, :, 3, :2] - data.tcp_pose[:, :, :2], atol=1e-7)


def test_waypoints_protocol_visits_each_waypoint(cache):
    sim = tiny_sim()
    ds = tiny_ds(cache, protocol="waypoints", n_waypoints=3, move_time=0.2, duration=0.6,
                 n_trajectories=3)
    data = load_dataset(generate(sim, ds, progress=False)["dataset_dir"])
    per_seg = int(round(0.2 / 0.02))
    for w in (1, 2, 3):  # the TCP is at waypoint w at the end of segment w
        np.testing.assert_allclose(data.tcp_pose[:, w * per_seg], data.waypoints[:, w], atol=1e-6)
    assert data.waypoints.shape == (3, 4, 4)
    # the last segment ends with the trajectory, so the cable is still moving during it
    assert np.abs(np.diff(data.capsule_pos[:, -per_seg:], axis=1)).max() > 0


def test_spatial_model_dataset_with_the_plugin(cache):
    sim = tiny_sim(model="spatial")
    data = load_dataset(generate(sim, tiny_ds(cache), progress=False)["dataset_dir"])
    assert data.manifest["config"]["sim"]["model"] == "spatial"
    np.testing.assert_allclose(data.capsule_pos[:, :, :, 2], 0.15, atol=1e-6)  # stays in the plane
    np.testing.assert_allclose(data.capsule_pos[:, -1, 0], data.tcp_pose[:, -1, :3], atol=2e-4)


def test_batched_backends_simulate_only_the_shards_still_needed(cache):
    """A large device batch must not simulate shards beyond the dataset's size."""
    import dataclasses

    sim = dataclasses.replace(tiny_sim(), mjx_batch=4096)
    ds = tiny_ds(cache)

    class Counting(MujocoSimulator):
        backend = "jax"  # take the grouped path of the device backends
        seen = 0

        def simulate(self, waypoints, progress=None):
            Counting.seen += len(waypoints)
            return super().simulate(waypoints, progress)

    fig = generate(sim, ds, simulator=Counting(sim, ds), progress=False)
    assert fig["n_trajectories"] == 6 and Counting.seen == 8  # two shards of 4


def test_tracking_path_moves_at_the_speed_limit_towards_each_target():
    """Hand-computed: with a 20 ms time constant the tracking law asks for more than
    max_speed, so the TCP moves 0.4 m/s x 20 ms = 8 mm per sample straight at the target
    and stops on it (the first target after 7.5 samples, before the switch at 0.2 s);
    velocities are those of the interval ending at each sample."""
    from dlo_jax.sim import tcp_path

    sim = tiny_sim()
    ds = tiny_ds(None, protocol="tracking", n_waypoints=2, move_time=0.2, duration=0.4,
                 track_time_constant=0.02, track_max_speed=0.4)
    wp = np.array([[[0, 0, 0.15, 0], [0.06, 0, 0.15, 0], [0.06, 0.04, 0.15, 0]]])
    knots = tcp_path.tracking_knots(wp, ds, sim)  # [1, 21, 4]
    s = np.arange(11)
    np.testing.assert_allclose(knots[0, :11, 0], np.minimum(0.008 * s, 0.06), atol=1e-12)
    # from t = 0.2 s on the second target: 5 intervals of 8 mm in y
    np.testing.assert_allclose(knots[0, 10:16, 1], np.minimum(0.008 * np.arange(6), 0.04), atol=1e-12)
    np.testing.assert_allclose(knots[0, 15:, :2], [[0.06, 0.04]] * 6, atol=1e-12)
    prepare, path = tcp_path.make_path(ds, sim)
    pose, vel = path(np.array([0.0, 0.02, 0.03, 0.2]), prepare(wp))
    np.testing.assert_allclose(pose[0, :, 0], [0, 0.008, 0.012, 0.06], atol=1e-12)
    np.testing.assert_allclose(vel[0, :, 0], [0, 0.4, 0.4, 0], atol=1e-9)


def test_tracking_protocol_dataset_follows_its_knots(cache):
    from dlo_jax.sim import tcp_path

    sim = tiny_sim()
    ds = tiny_ds(cache, protocol="tracking", n_waypoints=4, move_time=0.1, duration=0.4,
                 n_trajectories=3)
    data = load_dataset(generate(sim, ds, progress=False)["dataset_dir"])
    knots = tcp_path.tracking_knots(data.waypoints.astype(np.float64), ds, sim)
    np.testing.assert_allclose(data.tcp_pose, knots, atol=1e-6)
    assert np.abs(np.diff(knots, axis=1)).max() > 1e-3  # it moves
    # the gripped capsule stays on the TCP along the way
    np.testing.assert_allclose(data.capsule_pos[:, :, 0], data.tcp_pose[:, :, :3], atol=2e-3)


def test_tracking_fields_stay_out_of_other_protocols_hashes(cache):
    import dataclasses

    sim = tiny_sim()
    ds = tiny_ds(cache)
    assert dataset_dir(sim, ds) == dataset_dir(sim, dataclasses.replace(ds, track_max_speed=1.0))
    tr = tiny_ds(cache, protocol="tracking")
    assert dataset_dir(sim, tr) != dataset_dir(sim, dataclasses.replace(tr, track_max_speed=1.0))


def _multi_ds(cache):
    # 10 of 12 ids in the first 4 shards, 3 of them rejected: a 5th shard is needed
    return tiny_ds(cache, n_trajectories=10, shard_size=3)


NAN_IDS = {1, 4, 7}


def _same_dataset(a, b):
    for k in ("traj_id", "waypoints", "capsule_pos", "tcp_pose", "tcp_vel"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    for k in ("rejected", "rejected_ids", "n_trajectories_done"):
        assert a.manifest[k] == b.manifest[k], k
    assert [e["n"] for e in a.manifest["shards"]] == [e["n"] for e in b.manifest["shards"]]


def test_processes_sharing_a_dataset_build_the_one_process_dataset(cache, tmp_path, monkeypatch):
    """Two processes (run one after the other here): a missing peer is a clear error, a
    rerun resumes from the staged shards, and the result is the one-process dataset."""
    import dlo_jax.data.generate as gen

    sim, ds = tiny_sim(), _multi_ds(cache)
    ref = generate(sim, _multi_ds(tmp_path / "one"), progress=False,
                   simulator=Faulty(sim, ds, nan_ids=NAN_IDS))
    monkeypatch.setattr(gen, "STAGING_TIMEOUT_S", 0.5)
    with pytest.raises(DatasetError, match=r"00001\.npy \(shard 1, staged by process 1\)"):
        generate(sim, ds, simulator=Faulty(sim, ds, nan_ids=NAN_IDS), progress=False, process=(0, 2))
    root = dataset_dir(sim, ds)
    assert sorted(p.name for p in (root / "staging").glob("*.npy")) == ["00000.npy", "00002.npy"]
    with pytest.raises(DatasetError, match="complete manifest of process 0"):
        generate(sim, ds, simulator=Faulty(sim, ds, nan_ids=NAN_IDS), progress=False, process=(1, 2))
    fig = generate(sim, ds, simulator=Faulty(sim, ds, nan_ids=NAN_IDS), progress=False, process=(0, 2))
    assert fig["n_trajectories"] == 10 and fig["n_rejected"] == 3 and fig["n_processes"] == 2
    assert fig["n_shards"] == 5 and not (root / "staging").exists()
    _same_dataset(load_dataset(root), load_dataset(ref["dataset_dir"]))
    again = generate(sim, ds, progress=False, process=(1, 2))
    assert again["reused"]


@pytest.mark.timeout(600)
def test_two_concurrent_processes_generate_one_dataset(cache, tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    repo = str(Path(__file__).resolve().parents[2])
    code = """
import sys; sys.path.insert(0, {repo!r})
from tests.conftest import tiny_sim
from tests.data.test_generate import Faulty, NAN_IDS, _multi_ds
from dlo_jax.data.generate import generate
sim, ds = tiny_sim(), _multi_ds({cache!r})
generate(sim, ds, simulator=Faulty(sim, ds, nan_ids=NAN_IDS), progress=False, process=({i}, 2))
"""
    procs = [subprocess.Popen([sys.executable, "-c", code.format(repo=repo, cache=str(cache), i=i)])
             for i in (1, 0)]
    assert [p.wait(timeout=500) for p in procs] == [0, 0]
    sim = tiny_sim()
    ref = generate(sim, _multi_ds(tmp_path / "one"), progress=False,
                   simulator=Faulty(sim, _multi_ds(tmp_path / "one"), nan_ids=NAN_IDS))
    one, two = load_dataset(ref["dataset_dir"]), load_dataset(dataset_dir(sim, _multi_ds(cache)))
    assert two.manifest["n_processes"] == 2
    _same_dataset(two, one)


def test_generation_that_rejects_everything_stops_naming_the_reasons(cache):
    """A speed limit no trajectory meets used to simulate empty shards forever: now the
    first call whose trajectories are all rejected ends the run, the reasons and the keys
    behind them named, nothing written as a shard."""
    from dlo_jax.data.store import DatasetError

    sim, ds = tiny_sim(), tiny_ds(cache, max_speed=1e-6)
    with pytest.raises(DatasetError, match=r"all 4 trajectories of shards \[0\] were rejected "
                                           r"\(too_fast: 4\).*dataset\.max_speed"):
        generate(sim, ds, progress=False)
    import json

    from dlo_jax.data import store

    man = json.loads((dataset_dir(sim, ds) / store.MANIFEST).read_text())
    assert man["shards"] == [] and not man["complete"] and man["n_trajectories_done"] == 0


RANDOM = dict(radius=(0.001, 0.005), bending_stiffness=(1e-6, 1e-4), damping=(1e-3, 1.0),
              rest_curvature=(-6.0, 6.0))


class Dying(MujocoSimulator):
    """C simulator of randomized cables that dies after some calls."""

    def __init__(self, sim, ds, die_after):
        super().__init__(sim, ds)
        self.die_after, self.calls = die_after, 0

    def simulate(self, waypoints, progress=None, sims=None):
        if self.calls >= self.die_after:
            raise KeyboardInterrupt("killed")
        self.calls += 1
        return super().simulate(waypoints, progress, sims=sims)


def test_randomized_dataset_resumes_and_shards_to_the_same_draws(cache, tmp_path, monkeypatch):
    """Killed and resumed, or built by two processes: the draws and trajectories of one
    uninterrupted run."""
    import dlo_jax.data.generate as gen
    from dlo_jax.config import RandomizeConfig
    from dlo_jax.sim.randomize import draw_params

    sim = tiny_sim()
    ds = tiny_ds(cache, n_trajectories=10, shard_size=3, randomize=RandomizeConfig(**RANDOM))
    with pytest.raises(KeyboardInterrupt):
        generate(sim, ds, simulator=Dying(sim, ds, die_after=2), progress=False)
    resumed = load_dataset(generate(sim, ds, progress=False)["dataset_dir"])
    one = tiny_ds(tmp_path / "one", n_trajectories=10, shard_size=3, randomize=ds.randomize)
    clean = load_dataset(generate(sim, one, progress=False)["dataset_dir"])
    two = tiny_ds(tmp_path / "two", n_trajectories=10, shard_size=3, randomize=ds.randomize)
    monkeypatch.setattr(gen, "STAGING_TIMEOUT_S", 0.5)
    with pytest.raises(DatasetError, match="complete manifest of process 0"):
        generate(sim, two, progress=False, process=(1, 2))  # stages its shards, then waits
    shared = load_dataset(generate(sim, two, progress=False, process=(0, 2))["dataset_dir"])
    for d in (resumed, shared):
        assert d.param_names == ["radius", "bending_stiffness", "damping", "rest_curvature"]
        np.testing.assert_array_equal(d.traj_id, clean.traj_id)
        np.testing.assert_array_equal(d.params, clean.params)
        np.testing.assert_array_equal(d.capsule_pos, clean.capsule_pos)
    np.testing.assert_array_equal(clean.params, draw_params(ds, np.arange(10)))
    assert clean.params.dtype == np.float64 and len(np.unique(clean.params[:, 0])) == 10


def test_randomization_off_keeps_every_hash_and_adds_no_field(cache):
    """Empty ranges (the default) are no randomization: the small dataset of docs/data.md
    keeps its hash, nothing is stored; any range names another dataset."""
    from dlo_jax.config import DatasetConfig, RandomizeConfig, SimConfig

    small = DatasetConfig(name="small", n_trajectories=64, shard_size=16,
                          randomize=RandomizeConfig())
    assert dataset_dir(SimConfig(backend="mujoco"), small).name == "small-8bb0fbd202abf9ba"
    names = set()
    for k, r in RANDOM.items():
        on = dataclasses.replace(small, randomize=RandomizeConfig(**{k: r}))
        names.add(dataset_dir(SimConfig(backend="mujoco"), on).name)
    assert len(names) == len(RANDOM) and "small-8bb0fbd202abf9ba" not in names
    data = load_dataset(generate(tiny_sim(), tiny_ds(cache), progress=False)["dataset_dir"])
    assert data.params is None and data.param_names == []
    assert "param_names" not in data.manifest
    assert not (data.path / "shards" / "00000" / "params.npy").exists()


def test_randomized_dataset_on_a_one_cable_backend_is_refused_before_any_work(cache, monkeypatch):
    """sim.backend=auto picks the spatial jax step on a GPU, which takes one cable per call."""
    import jax

    from dlo_jax.config import ConfigError, RandomizeConfig

    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    sim = tiny_sim(model="spatial")
    ds = tiny_ds(cache, randomize=RandomizeConfig(damping=(0.1, 1.0)))
    with pytest.raises(ConfigError, match=r"^dataset\.randomize\.damping=.*sim\.backend=jax"):
        generate(sim, ds, progress=False)
    assert not cache.exists()
