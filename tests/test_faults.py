"""Faults: real subprocesses SIGKILLed mid-write resume to the same artifacts; concurrent
runs share a cache; truncated files are named; a diverging plant fails only its trial."""
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, TINY_OVERRIDES

GEN = ["+experiment=generate", *TINY_OVERRIDES, "dataset.n_trajectories=12",
       "dataset.shard_size=2"]
TRAIN = ["+experiment=train", *TINY_OVERRIDES, "model.hidden=8", "model.layers=1",
         "train.epochs=3", "train.batch_size=16", "train.steps_per_call=4",
         "train.eval_rollouts=2", "train.eval_horizon=5"]


def cli(args, tmp_path, name, kill_at=None):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop("DLO_JAX_KILL_AT", None)
    if kill_at is not None:
        env["DLO_JAX_KILL_AT"] = str(kill_at)
    return subprocess.run([sys.executable, "-m", "dlo_jax.main", *args,
                           f"hydra.run.dir={tmp_path / name}"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)


def dataset_content(fig):
    from dlo_jax import load_dataset

    ds = load_dataset(fig["dataset_dir"])
    ids = np.asarray(ds.traj_id)
    order = np.argsort(ids)
    fields = ("traj_id", "waypoints", "capsule_pos", "tcp_pose", "tcp_vel")
    return ids[order], {k: np.asarray(getattr(ds, k))[order] for k in fields}


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_generation_killed_repeatedly_completes_without_loss_or_duplicates(tmp_path):
    ref = cli(GEN + [f"dataset.cache_dir={tmp_path / 'ref'}"], tmp_path, "ref")
    assert ref.returncode == 0, ref.stderr[-2000:]
    ids_ref, arr_ref = dataset_content(json.loads((tmp_path / "ref" / "generate.json").read_text()))
    cache = f"dataset.cache_dir={tmp_path / 'killed'}"
    rng = np.random.default_rng(0)
    kills = 0
    for i, at in enumerate(rng.integers(1, 5, size=4)):  # a random fault point each run
        r = cli(GEN + [cache], tmp_path, f"k{i}", kill_at=int(at))
        if r.returncode == -signal.SIGKILL:
            kills += 1
        else:
            assert r.returncode == 0, r.stderr[-2000:]
    assert kills >= 3
    r = cli(GEN + [cache], tmp_path, "final")
    assert r.returncode == 0, r.stderr[-2000:]
    ids, arr = dataset_content(json.loads((tmp_path / "final" / "generate.json").read_text()))
    assert len(ids) == len(set(ids.tolist())) == 12
    np.testing.assert_array_equal(ids, ids_ref)
    for k in arr_ref:
        np.testing.assert_array_equal(arr[k], arr_ref[k], err_msg=k)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_training_killed_mid_epoch_resumes_bit_identically(tmp_path):
    ref = cli(TRAIN + [f"dataset.cache_dir={tmp_path / 'ref'}"], tmp_path, "ref")
    assert ref.returncode == 0, ref.stderr[-2000:]
    cache = f"dataset.cache_dir={tmp_path / 'killed'}"
    gen = cli([a.replace("+experiment=train", "+experiment=generate") for a in TRAIN] + [cache],
              tmp_path, "gen")  # the dataset first, so the fault points count training only
    assert gen.returncode == 0, gen.stderr[-2000:]
    # 2 chunks + 2 checkpoint points per epoch: after a chunk of epoch 0; mid-epoch 1;
    # inside the checkpoint save of the epoch after that
    for i, at in enumerate((1, 6, 3)):
        r = cli(TRAIN + [cache], tmp_path, f"k{i}", kill_at=at)
        assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    r = cli(TRAIN + [cache], tmp_path, "final")
    assert r.returncode == 0, r.stderr[-2000:]
    from dlo_jax import load_model

    a = json.loads((tmp_path / "ref" / "train.json").read_text())
    b = json.loads((tmp_path / "final" / "train.json").read_text())
    assert b["resumed_from_epoch"] is not None and a["val_loss"] == b["val_loss"]
    ma, mb = load_model(a["checkpoint_dir"]), load_model(b["checkpoint_dir"])
    import jax

    for x, y in zip(jax.tree_util.tree_leaves(ma.params), jax.tree_util.tree_leaves(mb.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    from dlo_jax.model.checkpoint import Checkpoints

    hist = [[(h["epoch"], h["train_loss"], h["val_loss"]) for h in
             Checkpoints(f["checkpoint_dir"]).info()["history"]] for f in (a, b)]
    assert hist[0] == hist[1] and len(hist[0]) == 3


@pytest.mark.timeout(900)
def test_two_runs_sharing_the_cache_at_once(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "DLO_JAX_KILL_AT"}
    args = [sys.executable, "-m", "dlo_jax.main", *GEN, f"dataset.cache_dir={tmp_path / 'c'}"]
    procs = [subprocess.Popen(args + [f"hydra.run.dir={tmp_path / f'r{i}'}"], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    assert all(p.returncode == 0 for p in procs), [o[1][-1500:] for o in outs]
    figs = [json.loads((tmp_path / f"r{i}" / "generate.json").read_text()) for i in range(2)]
    assert sorted(f["reused"] for f in figs) == [False, True]  # one built it, one waited
    ids, _ = dataset_content(figs[0])
    assert len(ids) == len(set(ids.tolist())) == 12


def test_truncated_shard_is_named_on_load(tmp_path):
    from dlo_jax import DatasetError, load_dataset
    from dlo_jax.data.generate import generate
    from tests.conftest import tiny_ds, tiny_sim

    fig = generate(tiny_sim(), tiny_ds(tmp_path), progress=False)
    victim = sorted((tmp_path.glob("**/shards/00001/capsule_pos.npy")))[0]
    victim.write_bytes(victim.read_bytes()[:100])
    with pytest.raises(DatasetError, match="00001"):
        load_dataset(fig["dataset_dir"])


def test_diverging_plant_fails_its_trial_only():
    """Trial 1 is driven to overstretch the cable (no reach limit): its grip breaks, it ends
    as plant_diverged with finite traces; trial 0 is unaffected."""
    import jax
    import jax.numpy as jnp

    from dlo_jax.config import ControllerConfig
    from dlo_jax.eval import closed_loop
    from dlo_jax.control.mppi import make_mppi
    from dlo_jax.env.scene import Scene
    from dlo_jax.env.plant import JaxPlant
    from dlo_jax.model.dynamics import ModelState
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds = tiny_sim(), tiny_ds("/tmp")
    plant = JaxPlant(sim, ds.representation, 0.02)
    ctrl = ControllerConfig(n_samples=16, horizon=2, dt=0.04, noise_window=8,
                            noise_std=(0.02, 0.02, 0.0, 0.0), x_bounds=(-0.2, 0.2))

    def rigid(params, s, tcp):
        return ModelState(s.pos, s.vel, tcp)

    mp = make_mppi(ctrl, rigid, {}, Scene(2, 0.02, sim.tcp_height, (sim.clamp_vertex_x, 0.0), 10.0))
    run = closed_loop.make_jax_batch(plant, mp, ctrl, 0.02, 10)
    start = plant.absolute_nodes(plant.init())
    tgt = jnp.stack([start + jnp.asarray([0.005, 0.0]), start - jnp.asarray([0.1, 0.0])])
    tr = jax.tree_util.tree_map(np.asarray, run({}, jax.random.split(jax.random.PRNGKey(0), 2), tgt))
    s = closed_loop.summarize(tr, ctrl.dt, 0.02)
    assert list(s["per_trial"]["reason"]) == ["success", "plant_diverged"]
    assert tr["ok"][0].all() and not tr["ok"][1].all()
    assert np.isfinite(tr["err"]).all() and np.isfinite(tr["final_nodes"]).all()


# ---------------------------------------------------------------------------------------
# Integrity (issue 22): a manifest or checkpoint altered after it was written is named on
# load; a sealed file's checksum covers itself, so an edit that keeps the JSON valid is
# caught too. Each case alters a copy of one tiny dataset or checkpoint.


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    from dlo_jax.data.generate import generate
    from tests.conftest import tiny_ds, tiny_sim

    return generate(tiny_sim(), tiny_ds(tmp_path_factory.mktemp("ds")), progress=False)["dataset_dir"]


def _resealed(edit):
    """An edit made by someone who also recomputed the manifest's own checksum."""
    def f(man, root):
        edit(man, root)
        return "reseal"
    return f


def _copy_shard(man, root):
    """Shard 1's directory replaced by a copy of shard 0, checksums copied along."""
    import shutil

    shutil.rmtree(root / "shards" / "00001")
    shutil.copytree(root / "shards" / "00000", root / "shards" / "00001")
    man["shards"][1]["sha256"] = dict(man["shards"][0]["sha256"])
    man["shards"][1]["bytes"] = dict(man["shards"][0]["bytes"])
    man["shards"][1]["n"] = man["shards"][0]["n"]
    man["n_trajectories_done"] = sum(e["n"] for e in man["shards"])
    man["n_trajectories"] = man["n_trajectories_done"]


def _nan_waypoint(man, root):
    from dlo_jax.data.store import sha256

    p = root / "shards" / "00000" / "waypoints.npy"
    w = np.load(p)
    w[0, 1, 0] = np.nan
    np.save(p, w)
    man["shards"][0]["sha256"]["waypoints"] = sha256(p)
    man["shards"][0]["bytes"]["waypoints"] = p.stat().st_size


def _dup_entry(man, root):
    man["shards"].append(dict(man["shards"][0]))


def _drop_shard(man, root):
    man["n_trajectories_done"] -= man["shards"].pop(0)["n"]


def _count(man, root):
    man["n_trajectories_done"] += 1


def _record_every(man, root):
    man["config"]["dataset"]["record_every"] = 10


def _ids(man, root):
    man["shards"][1]["ids"] = [0, 3]


def _rename(man, root):
    man["shards"][1]["name"] = "00000"


def _retyped(field, make):
    """Shard 0's ``field`` replaced by ``make(array)`` (its checksum recomputed)."""
    def edit(man, root):
        from dlo_jax.data.store import sha256

        p = root / "shards" / "00000" / f"{field}.npy"
        np.save(p, make(np.load(p)))
        man["shards"][0]["sha256"][field] = sha256(p)
        man["shards"][0]["bytes"][field] = p.stat().st_size
    return edit


def _grown(man, root):
    """Shard 0's tcp_pose grown by a block, its checksum (not its size) recomputed: the
    size is compared before the file is read."""
    from dlo_jax.data.store import sha256

    p = root / "shards" / "00000" / "tcp_pose.npy"
    with open(p, "ab") as f:
        f.write(b"\0" * 4096)
    man["shards"][0]["sha256"]["tcp_pose"] = sha256(p)


def _string_timestep(man, root):
    """A time step given as a string, the config hash recomputed as one who knows the
    format would: refused as a config, not a TypeError inside numpy."""
    from dlo_jax.config import config_hash

    man["config"]["sim"]["timestep"] = "0.002"
    man["config_hash"] = config_hash(man["config"])


def _device_link(man, root):
    """Shard 0's tcp_vel a link to /dev/zero (its hash would be read forever)."""
    p = root / "shards" / "00000" / "tcp_vel.npy"
    p.unlink()
    p.symlink_to("/dev/zero")


MANIFEST_EDITS = [
    (lambda man, root: man.__setitem__("n_rejected", 5), "checksum mismatch"),  # not resealed
    (lambda man, root: man["shards"][0].__setitem__("n", 3), "checksum mismatch"),
    (_resealed(_dup_entry), "listed twice"),
    (_resealed(_drop_shard), "shards [0] are missing"),
    (_resealed(_count), "the shards hold"),
    (_resealed(_record_every), "does not hash to its config_hash"),
    (_resealed(_ids), "lists ids [0, 3]"),
    (_resealed(_rename), "is named '00000'"),
    (_resealed(_copy_shard), "outside shard 1's"),
    (_resealed(_nan_waypoint), "waypoints holds non-finite"),
    # shards of another precision or cable than the manifest's config declares (issue 34)
    (_resealed(_retyped("capsule_pos", lambda a: a.astype(np.float16))), "capsule_pos.npy: float16"),
    (_resealed(_retyped("capsule_pos", lambda a: a[:, :, :-1])), "capsule_pos.npy: float32"),
    (_resealed(_retyped("tcp_pose", lambda a: a.astype(np.float64))), "declares [N, 21, 4] float32"),
    (_resealed(_device_link), "not a regular file"),
    (_resealed(_grown), "the manifest lists"),
    (_resealed(_string_timestep), "its config is not a valid one (sim.timestep='0.002'"),
]


@pytest.mark.parametrize("edit,why", MANIFEST_EDITS, ids=[w for _, w in MANIFEST_EDITS])
def test_altered_manifest_is_named_on_load(tiny_dataset, tmp_path, edit, why):
    import shutil
    from pathlib import Path

    from dlo_jax import DatasetError, load_dataset
    from dlo_jax.data import store

    root = tmp_path / Path(tiny_dataset).name
    shutil.copytree(tiny_dataset, root)
    man = json.loads((root / store.MANIFEST).read_text())
    if edit(man, root) == "reseal":
        store.write_manifest(root, man)
    else:
        (root / store.MANIFEST).write_text(json.dumps(man))
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    with pytest.raises(DatasetError) as e:
        load_dataset(root)
    assert why in str(e.value) and "\n" not in str(e.value), str(e.value)
    assert before == {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}


def test_a_manifest_without_its_seal_is_refused(tiny_dataset, tmp_path):
    """Deleting the seal is no way around it (the shards' sums live in the manifest)."""
    import shutil

    from dlo_jax import load_dataset
    from dlo_jax.data import store
    from dlo_jax.data.store import DatasetError

    root = tmp_path / "old"
    shutil.copytree(tiny_dataset, root)
    man = json.loads((root / store.MANIFEST).read_text())
    man.pop(store.SEAL)
    (root / store.MANIFEST).write_text(json.dumps(man))
    with pytest.raises(DatasetError, match=r"manifest.json: no checksum \('sha256' missing") as e:
        load_dataset(root)
    assert "\n" not in str(e.value)


def test_temporaries_left_by_a_kill_are_cleaned_on_the_next_run(tmp_path):
    """A kill between a JSON file's write and its rename leaves .<name>.tmp<pid>: the next
    run (holding the lock) removes it, in a dataset and in a checkpoint directory."""
    from dlo_jax.data import store
    from dlo_jax.data.generate import dataset_dir, generate
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds = tiny_sim(), tiny_ds(tmp_path / "c")
    generate(sim, ds, progress=False)
    root = dataset_dir(sim, ds)
    man = store.read_manifest(root)  # the last shard "not yet written" (as after a kill)
    last = man["shards"].pop()
    man["n_trajectories_done"] -= last["n"]
    man["complete"] = False
    store.write_manifest(root, man)
    stray = root / ".manifest.json.tmp99999"
    stray.write_text('{"half": ')
    fig = generate(sim, ds, progress=False)
    assert not stray.exists() and fig["n_trajectories"] == 6 and not fig["reused"]
    from dlo_jax.model.checkpoint import Checkpoints

    ck = tmp_path / "ck"
    ck.mkdir()
    (ck / ".state.json.tmp4242").write_text("{")
    Checkpoints(ck).claim({"hash": "h"})
    assert not (ck / ".state.json.tmp4242").exists() and (ck / "config.json").exists()


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from dlo_jax.model.train import train

    base = tmp_path_factory.mktemp("ck")
    train(*_TINY_TRAIN, base / "m", base / "run", _TINY_META, progress=False)
    return base / "m"


def _tiny_train_args():
    """An MLP (it compiles in a fraction of the biLSTM's time) on the synthetic data."""
    from dlo_jax.config import ModelConfig, TrainConfig
    from tests.toys import DT, synthetic_state

    model = ModelConfig(kind="mlp", hidden=8, layers=1)
    cfg = TrainConfig(epochs=2, batch_size=64, lr=1e-2, steps_per_call=64, eval_rollouts=2,
                      eval_horizon=5)
    return (model, cfg, synthetic_state(n_traj=6, T=20), DT)


_TINY_TRAIN = _tiny_train_args()
_TINY_META = {"hash": "mlp", "model": {"kind": "mlp", "hidden": 8, "layers": 1}, "n_nodes": 3,
              "dt": 0.02}


def _flip_weights(root, name):
    """One bit of the largest weight file of ``name``'s newest step."""
    steps = sorted((root / name).iterdir(), key=lambda p: int(p.name) if p.name.isdigit() else -1)
    f = max((p for p in steps[-1].rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    b = bytearray(f.read_bytes())
    b[len(b) // 2] ^= 0x10
    f.write_bytes(bytes(b))


def _edit_json(name, edit, reseal):
    def f(root):
        from dlo_jax.data.store import SEAL, seal

        d = json.loads((root / name).read_text())
        edit(d)  # the old seal kept, unless resealed
        if reseal:
            d = seal({k: v for k, v in d.items() if k != SEAL})
        (root / name).write_text(json.dumps(d))
    return f


def _scale(k, factor):
    return lambda d: d.__setitem__(k, [v * factor for v in d[k]])


def _forged_meta(edit):
    """config.json edited as one who knows the format would: hash and seal recomputed."""
    def f(root):
        from dlo_jax.config import config_hash
        from dlo_jax.data.store import SEAL, seal
        from dlo_jax.model.checkpoint import _META_KEY

        d = json.loads((root / "config.json").read_text())
        edit(d)
        if all(k in d for k in _META_KEY):
            d["hash"] = config_hash({k: d[k] for k in _META_KEY})
        (root / "config.json").write_text(json.dumps(seal({k: v for k, v in d.items() if k != SEAL})))
    return f


def _replace_file(name, text=None, link=None):
    def f(root):
        (root / name).unlink()
        if link is not None:
            (root / name).symlink_to(link)
        else:
            (root / name).write_text(text)
    return f


CHECKPOINT_EDITS = [
    # tampered configs: refused in one line, never a RecursionError, a TypeError or an
    # XLA abort allocating the declared dimensions, never a read of /dev/zero
    (_replace_file("config.json", "[" * 100_000 + "]" * 100_000), "config.json: corrupt (nested too deeply)"),
    (_replace_file("config.json", '"a string"'), "config.json: corrupt (a JSON str, not an object)"),
    (_replace_file("config.json", link="/dev/zero"), "config.json: not a regular file"),
    # weights nothing vouches for: state.json deleted (the flipped weights unverifiable),
    # or its checksum of the best weights dropped and the file resealed
    (lambda r: (_flip_weights(r, "best"), (r / "state.json").unlink()),
     "state.json: no finished epoch in this checkpoint"),
    (_edit_json("state.json", lambda d: d.pop("weights_sha256"), reseal=True), "no checksum in"),
    (_edit_json("config.json", lambda d: d.pop("sha256"), reseal=False), "config.json: no checksum"),
    (_forged_meta(lambda d: d["model"].__setitem__("hidden", 10**9)), "model.hidden=1000000000"),
    (_forged_meta(lambda d: d["model"].__setitem__("hidden", "8")), "model.hidden='8'"),
    (_forged_meta(lambda d: d.__setitem__("n_nodes", 10**9)), "n_nodes=1000000000"),
    (lambda r: _flip_weights(r, "best"), "checksum mismatch"),
    (_edit_json("norm.json", _scale("pos_std", 10.0), reseal=False), "norm.json: checksum mismatch"),
    (_edit_json("norm.json", _scale("vel_std", float("nan")), reseal=True), "vel_std holds non-finite"),
    (_edit_json("norm.json", _scale("out_std", -1.0), reseal=True), "out_std holds a standard deviation <= 0"),
    (_edit_json("norm.json", _scale("tcp_std", 0.0), reseal=True), "tcp_std holds a standard deviation <= 0"),
    (_edit_json("norm.json", lambda d: d.pop("pos_mean"), reseal=True), "expected the statistics"),
    (_edit_json("config.json", lambda d: d.__setitem__("dt", 0.04), reseal=False), "config.json: checksum mismatch"),
    (_edit_json("state.json", lambda d: d.__setitem__("best_val_loss", 0.0), reseal=False), "state.json: checksum mismatch"),
]


@pytest.mark.parametrize("edit,why", CHECKPOINT_EDITS, ids=[w for _, w in CHECKPOINT_EDITS])
def test_altered_checkpoint_is_named_on_load(tiny_checkpoint, tmp_path, edit, why):
    import shutil

    from dlo_jax import load_model
    from dlo_jax.model.checkpoint import CheckpointError

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    edit(root)
    with pytest.raises(CheckpointError) as e:
        load_model(root)
    assert why in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_resuming_from_altered_latest_weights_is_refused(tiny_checkpoint, tmp_path):
    import shutil

    from dlo_jax.config import TrainConfig
    from dlo_jax.model.checkpoint import CheckpointError
    from dlo_jax.model.train import train

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    _flip_weights(root, "latest")
    model, cfg, state, dt = _TINY_TRAIN
    more = TrainConfig(**{**cfg.__dict__, "epochs": 3})
    with pytest.raises(CheckpointError, match=r"latest.1: checksum mismatch"):
        train(model, more, state, dt, root, tmp_path / "run", _TINY_META, progress=False)


def test_unaltered_checkpoint_loads(tiny_checkpoint):
    from dlo_jax import load_model

    m = load_model(tiny_checkpoint)
    assert m.n_nodes == 3 and np.isfinite(np.asarray(m.params["norm"].pos_std)).all()


# One seal per artifact (issue 34): every file of a checkpoint, a dataset and a shipped
# model is bound to the others; a flipped byte that changes a file's content is refused
# in one line.


def _same_json(a: bytes, b: bytes) -> bool:
    """Whether two JSON files hold the same content (a flip of whitespace into other
    whitespace, or of an exponent's e into E, changes no value: nothing to refuse)."""
    try:
        return json.loads(a) == json.loads(b)
    except ValueError:
        return False


def _flip_each_file(root, load, error, seed=0):
    """Flips one random byte of each file under ``root`` in turn (restoring it after),
    redrawn while a JSON file's content stays the same -> the files whose flip
    ``load(root)`` did not refuse with ``error`` in one line."""
    rng = np.random.default_rng(seed)
    missed = []
    files = sorted(p for p in root.rglob("*") if p.is_file())
    assert files
    for p in files:
        orig = p.read_bytes()
        while True:
            b = bytearray(orig)
            b[int(rng.integers(len(b)))] ^= int(rng.integers(1, 256))
            if not (p.suffix == ".json" and _same_json(orig, bytes(b))):
                break
        p.write_bytes(bytes(b))
        try:
            load(root)
            missed.append(f"{p.relative_to(root)}: loaded")
        except error as e:
            if "\n" in str(e):
                missed.append(f"{p.relative_to(root)}: {e!r} spans lines")
        finally:
            p.write_bytes(orig)
    return missed, len(files)


def test_every_byte_flip_in_a_checkpoint_is_refused(tiny_checkpoint, tmp_path):
    import shutil

    from dlo_jax import load_model
    from dlo_jax.model.checkpoint import CheckpointError

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    missed, n = _flip_each_file(root, load_model, CheckpointError)
    assert not missed and n >= 30, (n, missed)  # config, norm, state and both managers' steps
    load_model(root)  # each file restored: loads again


def test_a_manifest_linked_to_a_device_is_refused_unread(tiny_dataset, tmp_path):
    import shutil

    from dlo_jax.data.store import MANIFEST, DatasetError, load_dataset

    root = tmp_path / "d"
    shutil.copytree(tiny_dataset, root)
    (root / MANIFEST).unlink()
    (root / MANIFEST).symlink_to("/dev/zero")
    with pytest.raises(DatasetError, match=r"manifest.json: not a regular file$"):
        load_dataset(root)


def test_every_byte_flip_in_a_dataset_is_refused(tiny_dataset, tmp_path):
    import shutil

    from dlo_jax.data.store import DatasetError, load_dataset

    root = tmp_path / "d"
    shutil.copytree(tiny_dataset, root)
    missed, n = _flip_each_file(root, load_dataset, DatasetError)
    assert not missed and n >= 11, (n, missed)  # the manifest and 2 shards x 5 fields
    load_dataset(root)


@pytest.fixture(scope="module")
def other_checkpoint(tmp_path_factory):
    """A second tiny checkpoint: another run on other data, of the same architecture."""
    from dlo_jax.model.train import train
    from tests.toys import synthetic_state

    model, cfg, _, dt = _TINY_TRAIN
    base = tmp_path_factory.mktemp("ck2")
    train(model, cfg, synthetic_state(n_traj=6, T=20, seed=1), dt, base / "m", base / "run",
          {**_TINY_META, "hash": "mlp-other"}, progress=False)
    return base / "m"


@pytest.mark.parametrize("name,why", [
    ("norm.json", "norm.json: not the file these weights were saved with"),
    ("config.json", "config.json: not the file these weights were saved with"),
    ("state.json", "not the file these weights were saved with"),
    ("best", "checksum mismatch"),
])
def test_a_file_swapped_in_from_another_run_is_refused(tiny_checkpoint, other_checkpoint,
                                                       tmp_path, name, why):
    import shutil

    from dlo_jax import load_model
    from dlo_jax.model.checkpoint import CheckpointError

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    src = other_checkpoint / name
    if src.is_dir():
        shutil.rmtree(root / name)
        shutil.copytree(src, root / name)
    else:
        shutil.copy(src, root / name)
    with pytest.raises(CheckpointError) as e:
        load_model(root)
    assert why in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_a_state_json_without_file_sums_is_not_a_checkpoint(tiny_checkpoint, tmp_path):
    """A state.json of an earlier version (or with its sums dropped and resealed): the
    config and statistics are not bound to the weights, so it is refused."""
    import shutil

    from dlo_jax import load_model
    from dlo_jax.model.checkpoint import CheckpointError

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    _edit_json("state.json", lambda d: d.pop("files_sha256"), reseal=True)(root)
    with pytest.raises(CheckpointError, match=r"state.json: commits no checksum of config.json "
                       r"and norm.json .*delete .* and train again$"):
        load_model(root)


@pytest.fixture()
def shipped_copy(tmp_path):
    import shutil

    from dlo_jax.model.pretrained import PRETRAINED_DIR

    for suffix in (".npz", ".card.json"):
        shutil.copy(PRETRAINED_DIR / f"mlp_tracking{suffix}", tmp_path)
    return tmp_path


def test_every_byte_flip_in_a_shipped_model_is_refused(shipped_copy):
    from dlo_jax.model.checkpoint import CheckpointError
    from dlo_jax.model.pretrained import load_pretrained

    def load(root):
        return load_pretrained("mlp_tracking", root)

    for seed in range(3):
        missed, n = _flip_each_file(shipped_copy, load, CheckpointError, seed)
        assert not missed and n == 2, missed
    assert load(shipped_copy).n_nodes == 10


def _forged_npz(root, dtype, card_dtype):
    """The shipped .npz rewritten with another ``_dtype`` flag, its card's sum (and
    ``dtype``) updated and resealed, as one who knows the format would."""
    from dlo_jax.data.store import SEAL, seal, sha256

    p = root / "mlp_tracking.npz"
    with np.load(p) as z:
        flat = {k: z[k] for k in z.files if k != "_dtype"}
    np.savez(p, _dtype=np.array(dtype), **flat)
    c = root / "mlp_tracking.card.json"
    card = json.loads(c.read_text())
    card.update(npz_sha256=sha256(p), dtype=card_dtype)
    c.write_text(json.dumps(seal({k: v for k, v in card.items() if k != SEAL})))


@pytest.mark.parametrize("dtype,card_dtype,why", [
    ("float32", "bfloat16", "stored as 'float32', its card declares 'bfloat16'"),
    ("float32", "float32", "is uint16, float32 weights are stored as float32"),
])
def test_a_forged_dtype_flag_is_refused(shipped_copy, dtype, card_dtype, why):
    from dlo_jax.model.checkpoint import CheckpointError
    from dlo_jax.model.pretrained import load_pretrained

    _forged_npz(shipped_copy, dtype, card_dtype)
    with pytest.raises(CheckpointError) as e:
        load_pretrained("mlp_tracking", shipped_copy)
    assert why in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_shipped_weights_of_another_shape_are_refused(shipped_copy):
    from dlo_jax.data.store import SEAL, seal, sha256
    from dlo_jax.model.checkpoint import CheckpointError
    from dlo_jax.model.pretrained import load_pretrained

    p = shipped_copy / "mlp_tracking.npz"
    with np.load(p) as z:
        flat = {k: z[k] for k in z.files}
    k = next(k for k in flat if k != "_dtype")
    flat[k] = flat[k][..., :-1]
    np.savez(p, **flat)
    c = shipped_copy / "mlp_tracking.card.json"
    card = json.loads(c.read_text())
    card["npz_sha256"] = sha256(p)
    c.write_text(json.dumps(seal({k: v for k, v in card.items() if k != SEAL})))
    with pytest.raises(CheckpointError, match=f"weight {k} has shape"):
        load_pretrained("mlp_tracking", shipped_copy)


# Disk (issue 34): a disk without room is refused before a write; one that fills during a
# write is one line naming the file and what was kept, and the next run resumes.


def test_a_disk_without_room_for_a_shard_is_refused_before_writing(tmp_path, monkeypatch):
    from dlo_jax.data import store

    monkeypatch.setattr(store, "free_bytes", lambda p: 1 << 20)
    arrays = {k: np.zeros((2, 3), np.float32) for k in store.FIELDS}
    with pytest.raises(store.DatasetError) as e:
        store.write_shard(tmp_path, 0, arrays)
    msg = str(e.value)
    assert "MB free on its disk, shard 00000 needs" in msg and "\n" not in msg, msg
    assert not any((tmp_path / "shards").iterdir())  # nothing of it written


def test_a_disk_filling_during_generation_is_one_line_and_the_next_run_resumes(tmp_path,
                                                                             monkeypatch):
    from dlo_jax.data import store
    from dlo_jax.data.generate import generate
    from tests.conftest import tiny_ds, tiny_sim

    real_save, calls = np.save, []

    def save(f, a, *args, **kw):  # the disk fills in the second shard's third file
        calls.append(1)
        if len(calls) == 8:
            raise OSError("150600 requested and 14304 written")
        return real_save(f, a, *args, **kw)

    monkeypatch.setattr(store.np, "save", save)
    ds = tiny_ds(tmp_path / "full")
    with pytest.raises(store.DatasetError) as e:
        generate(tiny_sim(), ds, progress=False)
    msg = str(e.value)
    assert "the disk is full (150600 requested and 14304 written)" in msg, msg
    assert "keeps the shards its manifest.json lists" in msg and "\n" not in msg
    assert "shards/.00001.tmp" in msg
    monkeypatch.setattr(store.np, "save", real_save)
    root = generate(tiny_sim(), ds, progress=False)["dataset_dir"]
    fresh = generate(tiny_sim(), tiny_ds(tmp_path / "fresh"), progress=False)["dataset_dir"]
    a, b = store.load_dataset(root), store.load_dataset(fresh)
    assert not list((Path(root) / "shards").glob(".*"))  # the partial shard removed
    for k in store.FIELDS:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def test_a_disk_without_room_for_a_checkpoint_is_refused_naming_the_kept_epoch(tmp_path,
                                                                             monkeypatch):
    from dlo_jax.config import TrainConfig
    from dlo_jax.data import store
    from dlo_jax.model.checkpoint import CheckpointError, Checkpoints
    from dlo_jax.model.train import train

    model, cfg, state, dt = _TINY_TRAIN
    root = tmp_path / "m"
    one = TrainConfig(**{**cfg.__dict__, "epochs": 1})
    train(model, one, state, dt, root, tmp_path / "run", _TINY_META, progress=False)
    monkeypatch.setattr(store, "free_bytes", lambda p: 1 << 20)  # 1 MB left
    with pytest.raises(CheckpointError) as e:
        train(model, cfg, state, dt, root, tmp_path / "run", _TINY_META, progress=False)
    msg = str(e.value)
    assert "epoch 1's checkpoint needs" in msg and "keeps epoch 0 (state.json)" in msg, msg
    assert "\n" not in msg and Checkpoints(root).info()["epoch"] == 0


def test_a_disk_filling_during_a_checkpoint_save_is_one_line_and_training_resumes(
        tiny_checkpoint, tmp_path, monkeypatch):
    import orbax.checkpoint as ocp

    from dlo_jax.model.checkpoint import CheckpointError
    from dlo_jax.model.train import train

    model, cfg, state, dt = _TINY_TRAIN
    root = tmp_path / "m"
    real = ocp.CheckpointManager.save
    calls = []

    def save(self, step, *a, **kw):  # Orbax wraps the OSError as it does on a full disk
        calls.append(step)
        if step == 1:
            raise ValueError("Error writing: [RESOURCE_EXHAUSTED] No space left on device")
        return real(self, step, *a, **kw)

    monkeypatch.setattr(ocp.CheckpointManager, "save", save)
    with pytest.raises(CheckpointError) as e:
        train(model, cfg, state, dt, root, tmp_path / "run", _TINY_META, progress=False)
    msg = str(e.value)
    assert "latest/1: the disk filled while saving" in msg and "keeps epoch 0" in msg, msg
    assert "\n" not in msg
    monkeypatch.setattr(ocp.CheckpointManager, "save", real)
    f = train(model, cfg, state, dt, root, tmp_path / "run2", _TINY_META, progress=False)
    assert f["resumed_from_epoch"] == 0
    import jax

    from dlo_jax import load_model

    a, b = load_model(root), load_model(tiny_checkpoint)
    for x, y in zip(jax.tree_util.tree_leaves(a.params["net"]), jax.tree_util.tree_leaves(b.params["net"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_partly_pruned_older_step_loads_and_resumes(tiny_checkpoint, tmp_path):
    """Orbax prunes the step two epochs back while it saves the next, before state.json
    moves on: a kill then leaves that step partly deleted. The files left are checked
    one by one (none altered): the checkpoint loads and a training resumes; an altered
    file left there is still refused."""
    import shutil

    from dlo_jax import load_model
    from dlo_jax.config import TrainConfig
    from dlo_jax.model.checkpoint import CheckpointError
    from dlo_jax.model.train import train

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    old = root / "latest" / "0"
    victim = max((p for p in old.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)
    victim.unlink()
    load_model(root)
    model, cfg, state, dt = _TINY_TRAIN
    f = train(model, TrainConfig(**{**cfg.__dict__, "epochs": 3}), state, dt, root,
              tmp_path / "run", _TINY_META, progress=False)
    assert f["resumed_from_epoch"] == 1
    # an altered file in a step that is not loaded
    root2 = tmp_path / "m2"
    shutil.copytree(tiny_checkpoint, root2)
    p = max((q for q in (root2 / "latest" / "0").rglob("*") if q.is_file()),
            key=lambda q: q.stat().st_size)
    b = bytearray(p.read_bytes())
    b[len(b) // 2] ^= 0x01
    p.write_bytes(bytes(b))
    with pytest.raises(CheckpointError, match=r"latest.0.*checksum mismatch"):
        load_model(root2)


def test_steps_left_without_state_json_are_not_adopted(tiny_checkpoint, tmp_path):
    """Without state.json nothing is committed: a rerun writes its own steps (Orbax would
    keep an existing step of the same number, and state.json would then vouch for the
    old run's weights)."""
    import shutil

    import jax

    from dlo_jax import load_model
    from dlo_jax.model.train import train
    from tests.toys import synthetic_state

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    (root / "state.json").unlink()
    (root / "norm.json").unlink()
    model, cfg, _, dt = _TINY_TRAIN
    other = synthetic_state(n_traj=6, T=20, seed=3)  # another run's data: other weights
    train(model, cfg, other, dt, root, tmp_path / "run", _TINY_META, progress=False)
    fresh = tmp_path / "fresh"
    train(model, cfg, other, dt, fresh, tmp_path / "run2", _TINY_META, progress=False)
    a, b = load_model(root), load_model(fresh)
    for x, y in zip(jax.tree_util.tree_leaves(a.params["net"]), jax.tree_util.tree_leaves(b.params["net"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_foreign_state_json_deletes_nothing_on_resume(tiny_checkpoint, other_checkpoint,
                                                       tmp_path):
    import shutil

    from dlo_jax.model.checkpoint import CheckpointError
    from dlo_jax.model.train import train

    root = tmp_path / "m"
    shutil.copytree(tiny_checkpoint, root)
    shutil.copy(other_checkpoint / "state.json", root / "state.json")
    before = sorted(str(p.relative_to(root)) for p in root.rglob("*"))
    model, cfg, state, dt = _TINY_TRAIN
    with pytest.raises(CheckpointError, match="not the file these weights were saved with"):
        train(model, cfg, state, dt, root, tmp_path / "run", _TINY_META, progress=False)
    assert sorted(str(p.relative_to(root)) for p in root.rglob("*")) == before
