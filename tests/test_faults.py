"""Faults: real subprocesses SIGKILLed mid-write resume to the same artifacts; concurrent
runs share a cache; truncated files are named; a diverging plant fails only its trial."""
import json
import os
import signal
import subprocess
import sys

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
    from dlo_jax.control import closed_loop
    from dlo_jax.control.mppi import make_mppi
    from dlo_jax.control.plant import JaxPlant
    from dlo_jax.model.dynamics import ModelState
    from tests.conftest import tiny_ds, tiny_sim

    sim, ds = tiny_sim(), tiny_ds("/tmp")
    plant = JaxPlant(sim, ds.representation, 0.02)
    ctrl = ControllerConfig(n_samples=16, horizon=2, dt=0.04, noise_window=8,
                            noise_std=(0.02, 0.02, 0.0, 0.0), x_bounds=(-0.2, 0.2))

    def rigid(params, s, tcp):
        return ModelState(s.pos, s.vel, tcp)

    mp = make_mppi(ctrl, rigid, {}, 2, 0.02, sim.tcp_height, (sim.clamp_vertex_x, 0.0), 10.0)
    run = closed_loop.make_jax_batch(plant, mp, ctrl, 0.02, 10)
    start = plant.absolute_nodes(plant.init())
    tgt = jnp.stack([start + jnp.asarray([0.005, 0.0]), start - jnp.asarray([0.1, 0.0])])
    tr = jax.tree_util.tree_map(np.asarray, run({}, jax.random.split(jax.random.PRNGKey(0), 2), tgt))
    s = closed_loop.summarize(tr, ctrl.dt, 0.02)
    assert list(s["per_trial"]["reason"]) == ["success", "plant_diverged"]
    assert tr["ok"][0].all() and not tr["ok"][1].all()
    assert np.isfinite(tr["err"]).all() and np.isfinite(tr["final_nodes"]).all()
