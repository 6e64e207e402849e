"""The command line on a tiny config: generate.json, bad input, and the MJX backend."""
import json

import pytest

from tests.conftest import ROOT, TINY_OVERRIDES, run_cli


def test_generate_writes_dataset_and_figures(tmp_path):
    run = tmp_path / "run"
    r = run_cli(["+experiment=generate", "dataset=small", *TINY_OVERRIDES,
                 f"dataset.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={run}"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    fig = json.loads((run / "generate.json").read_text())
    for k in ("dataset_dir", "n_trajectories", "n_rejected", "steps_per_second"):
        assert k in fig
    assert fig["n_trajectories"] == 6 and fig["backend"] == "mujoco"
    from dlo_jax import load_dataset

    assert len(load_dataset(fig["dataset_dir"])) == 6


def test_bad_value_exits_with_the_key_and_writes_nothing(tmp_path):
    r = run_cli(["+experiment=generate", "sim.backend=cuda", f"dataset.cache_dir={tmp_path / 'c'}",
                 f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT)
    assert r.returncode == 2
    assert "sim.backend='cuda'" in r.stderr and "allowed" in r.stderr
    assert not (tmp_path / "c").exists() and not (tmp_path / "run").exists()


@pytest.mark.timeout(900)
def test_generate_with_mjx_on_cpu(tmp_path):
    run = tmp_path / "run"
    r = run_cli(["+experiment=generate", "dataset=small", *TINY_OVERRIDES, "sim.backend=mjx",
                 f"dataset.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={run}"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    fig = json.loads((run / "generate.json").read_text())
    assert fig["backend"] == "mjx" and fig["n_trajectories"] == 6 and fig["n_rejected"] == 0


TINY_MODEL = ["model.hidden=8", "model.layers=1", "train.epochs=1", "train.batch_size=16",
              "train.eval_rollouts=3", "train.eval_horizon=10", "train.steps_per_call=8"]


def test_train_then_eval_model(tmp_path):
    cache = tmp_path / "cache"
    run = tmp_path / "run"
    r = run_cli(["+experiment=train", *TINY_OVERRIDES, *TINY_MODEL, f"dataset.cache_dir={cache}",
                 f"hydra.run.dir={run}"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    fig = json.loads((run / "train.json").read_text())
    for k in ("val_loss", "checkpoint_dir", "epochs"):
        assert k in fig
    ev = json.loads((run / "eval_model.json").read_text())
    assert set(ev["e_shape_cm"]) == {"1", "10"} and ev["n_rollouts"] == 3
    assert (run / "eval_model.png").stat().st_size > 1000 and (run / "metrics.jsonl").exists()
    run2 = tmp_path / "run2"
    r = run_cli(["+experiment=eval_model", *TINY_OVERRIDES, *TINY_MODEL, f"dataset.cache_dir={cache}",
                 f"hydra.run.dir={run2}"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    ev2 = json.loads((run2 / "eval_model.json").read_text())
    assert ev2["e_shape_cm"] == ev["e_shape_cm"] and ev2["checkpoint_dir"] == fig["checkpoint_dir"]


def test_eval_model_without_checkpoint_names_it(tmp_path):
    r = run_cli(["+experiment=eval_model", *TINY_OVERRIDES, f"checkpoint={tmp_path / 'none'}",
                 f"dataset.cache_dir={tmp_path / 'c'}", f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT)
    assert r.returncode == 2 and "checkpoint=" in r.stderr


def test_sweep_report_ranks_runs(tmp_path):
    import subprocess
    import sys

    for i, (lr, loss) in enumerate([(1e-3, 0.5), (1e-4, 0.1), (1e-5, 0.9)]):
        job = tmp_path / str(i)
        (job / ".hydra").mkdir(parents=True)
        (job / "train.json").write_text(json.dumps({"val_loss": loss}))
        (job / ".hydra" / "overrides.yaml").write_text(f"- +experiment=train\n- train.lr={lr}\n")
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "sweep_report.py"), str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = (tmp_path / "sweep_results.csv").read_text().splitlines()
    assert lines[1].startswith("1,1,0.1,0.0001") and lines[3].startswith("3,2,0.9")
    assert (tmp_path / "sweep_top_bottom.png").exists()


def test_multirun_sweep_and_report(tmp_path):
    """A two-point sweep through Hydra's basic sweeper, then the sweep report."""
    import subprocess
    import sys

    sweep = tmp_path / "sweep"
    r = run_cli(["+experiment=train", *TINY_OVERRIDES, *TINY_MODEL, f"dataset.cache_dir={tmp_path / 'c'}",
                 f"hydra.sweep.dir={sweep}", "train.lr=1e-3,1e-2", "--multirun"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    assert len(list(sweep.glob("*/train.json"))) == 2
    r = subprocess.run([sys.executable, str(ROOT / "experiments" / "sweep_report.py"), str(sweep)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len((sweep / "sweep_results.csv").read_text().splitlines()) == 3


# the control experiments fine-tune on the tracking dataset; here: tiny, from scratch
TINY_CONTROL = ["eval.model=train", "eval.n_trials=2", "eval.max_time=0.4",
                "train.init_from=null", "dataset.n_waypoints=1",
                "controller.n_samples=8",
                "controller.horizon=2", "controller.dt=0.04", "controller.noise_window=8"]


@pytest.mark.timeout(600)
@pytest.mark.parametrize("task, backend", [("u_shape", "mujoco"), ("random_goals", "jax")])
def test_closed_loop_experiment_writes_control_json(tmp_path, task, backend):
    run = tmp_path / "run"
    r = run_cli([f"+experiment={task}", *TINY_OVERRIDES, *TINY_MODEL, *TINY_CONTROL,
                 f"sim.backend={backend}", f"dataset.cache_dir={tmp_path / 'cache'}",
                 f"hydra.run.dir={run}"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    fig = json.loads((run / "control.json").read_text())
    for k in ("success_rate", "mean_time_s", "n_trials", "n_success", "mppi_all_nonfinite_events"):
        assert k in fig
    assert fig["n_trials"] == 2 and fig["plant"] == backend and fig["task"] == task
    assert (run / "train.json").exists() and (run / "control_errors.png").stat().st_size > 1000
    rows = (run / "trials.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("trial,success")
    import numpy as np

    tr = np.load(run / "traces.npz")
    assert tr["err"].shape == (2, 11, 2) and tr["action"].shape == (2, 10, 4)
    assert np.isfinite(tr["err"]).all()
    assert "dlo_jax" in r.stdout and "paper" in r.stdout  # the console table
    assert fig["videos"] == ["trial_000.gif", "trial_001.gif"]  # MuJoCo's renderer or matplotlib
    assert (run / "trial_000.gif").stat().st_size > 1000


@pytest.mark.parametrize("override, key", [
    ("controller.dt=0.03", "controller.dt"), ("controller.n_samples=0", "controller.n_samples"),
    ("controller.temperature=0", "controller.temperature"), ("eval.task=knot", "eval.task"),
    ("checkpoint=/nonexistent/model", "checkpoint"),
    ("~stage", "stage: missing"),  # not a 10,000-trajectory generation by default
])
def test_bad_control_input_exits_before_any_work(tmp_path, override, key):
    cache = tmp_path / "c"
    r = run_cli(["+experiment=u_shape", override, f"dataset.cache_dir={cache}",
                 f"hydra.run.dir={tmp_path / 'run'}"], cwd=ROOT)
    assert r.returncode == 2 and key in r.stderr, r.stderr[-2000:]
    assert not cache.exists() and not (tmp_path / "run").exists()


@pytest.mark.timeout(600)
def test_generation_over_two_jax_distributed_processes(tmp_path):
    """Two CLI processes joined by jax.distributed build the dataset one process builds."""
    import socket
    import subprocess
    import sys

    import numpy as np

    from dlo_jax import load_dataset

    with socket.socket() as s:
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    base = ["+experiment=generate", "dataset=small", *TINY_OVERRIDES, "dataset.n_trajectories=10",
            "dataset.shard_size=3"]
    dist = ["distributed.enabled=true", f"distributed.coordinator_address=localhost:{port}",
            "distributed.num_processes=2"]
    procs = [subprocess.Popen(
        [sys.executable, "-m", "dlo_jax.main", *base, *dist, f"distributed.process_id={i}",
         f"dataset.cache_dir={tmp_path / 'shared'}", f"hydra.run.dir={tmp_path / f'run{i}'}"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in (0, 1)]
    outs = [p.communicate(timeout=500) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs[0][1][-2000:] + outs[1][1][-2000:]
    fig = json.loads((tmp_path / "run0" / "generate.json").read_text())
    assert fig["n_processes"] == 2 and fig["n_trajectories"] == 10
    assert not (tmp_path / "run1" / "generate.json").exists()  # process 0 writes the run's files
    r = run_cli([*base, f"dataset.cache_dir={tmp_path / 'one'}", f"hydra.run.dir={tmp_path / 'one_run'}"],
                cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    one = load_dataset(json.loads((tmp_path / "one_run" / "generate.json").read_text())["dataset_dir"])
    two = load_dataset(fig["dataset_dir"])
    np.testing.assert_array_equal(two.traj_id, one.traj_id)
    np.testing.assert_array_equal(two.capsule_pos, one.capsule_pos)


def _foreign_checkpoint(tmp_path):
    """A checkpoint of 5 nodes (config.json only): the default dataset has 10."""
    d = tmp_path / "foreign"
    d.mkdir()
    from dlo_jax.data.store import seal

    (d / "config.json").write_text(json.dumps(seal(
        {"model": {"kind": "bilstm", "hidden": 8, "layers": 1}, "n_nodes": 5, "dt": 0.02})))
    return d


# a handful through the real command line (each costs a process start); the tables of
# tests/test_config.py and tests/test_faults.py hold the rest, in-process
@pytest.mark.parametrize("args, key", [
    (["+experiment=generate", "sim.grip_solref=[a,b]"], "sim.grip_solref"),
    (["+experiment=generate", "dataset.duration=1e9"], "dataset.duration"),
    (["+experiment=generate", "dataset.name=../../../x"], "dataset.name"),
    (["+experiment=eval_model", "checkpoint=FOREIGN"], "checkpoint"),
], ids=["list-item", "size", "name-escapes-cache", "foreign-checkpoint"])
def test_bad_input_exits_2_with_one_line_before_any_work(tmp_path, args, key):
    if "checkpoint=FOREIGN" in args:
        args = [*args[:-1], f"checkpoint={_foreign_checkpoint(tmp_path)}"]
    cache, run = tmp_path / "c", tmp_path / "run"
    r = run_cli([*args, f"dataset.cache_dir={cache}", f"hydra.run.dir={run}"], cwd=ROOT)
    err = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(err) == 1 and err[0].startswith(f"error: {key}="), r.stderr
    assert not cache.exists() and not run.exists()  # nothing generated, no run directory


@pytest.mark.parametrize("args, env, key", [
    (["hydra.job_logging.root.level=NOPE"], {}, "hydra.job_logging.root.level"),
    (["hydra.run.dir=/proc/dlo_jax_run"], {}, "hydra.run.dir"),
    ([f"hydra.run.dir=/tmp/{'a' * 260}"], {}, "hydra.run.dir"),
    (["-m", "hydra.sweep.dir=/proc/dlo_jax_sweep", "train.lr=1e-3,1e-4"], {}, "hydra.sweep.dir"),
    ([], {"XLA_FLAGS": "--xla_no_such_flag=1"}, "XLA_FLAGS"),
], ids=["log-level", "run-dir-proc", "run-dir-long-name", "sweep-dir-proc", "xla-flags"])
def test_hydras_own_settings_exit_2_before_hydra_runs(tmp_path, args, env, key):
    """What Hydra would meet first (its run directory, its logging) and what would abort
    JAX (an unknown XLA flag) end in one line naming it, not a traceback or an abort."""
    cache = tmp_path / "c"
    r = run_cli(["+experiment=train_cpu", f"dataset.cache_dir={cache}", *args], cwd=tmp_path,
                env_extra=env)
    err = [line for line in r.stderr.splitlines() if line.strip()]
    assert r.returncode == 2 and len(err) == 1 and err[0].startswith(f"error: {key}"), r.stderr
    assert not cache.exists() and not (tmp_path / "outputs").exists()


def test_a_relative_cache_stays_in_the_launch_directory_with_chdir(tmp_path):
    """hydra.job.chdir=true runs the job in its run directory; a relative
    dataset.cache_dir still means the directory the command was started in."""
    run = tmp_path / "run"
    r = run_cli(["+experiment=generate", *TINY_OVERRIDES, "dataset.cache_dir=relcache",
                 "hydra.job.chdir=true", f"hydra.run.dir={run}"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "relcache" / "datasets").is_dir() and not (run / "relcache").exists()
