"""The package as users install it: a wheel built from the tracked files, installed outside
the checkout, runs a tiny generate through the console script and ``python -m``."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile

import pytest

from dlo_jax import main as cli_main
from tests.conftest import ROOT, TINY_OVERRIDES


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site dir, console script): the wheel of a copy of the tracked tree, pip-installed
    with ``--target`` so that its ``dlo_jax`` is found before the editable checkout."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if files.returncode != 0:
        pytest.skip("not a git checkout: the tracked file list is unknown")
    for rel in files.stdout.split():
        if (ROOT / rel).is_file():  # a file deleted but not yet committed is skipped
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    r = subprocess.run([*pip, "wheel", "--no-deps", "-w", str(tmp / "dist"), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    (wheel,) = (tmp / "dist").glob("dlo_jax-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for needed in ("dlo_jax/conf/config.yaml", "dlo_jax/conf/experiment/u_shape.yaml",
                   "dlo_jax/conf/sim/cable/lab_wire.yaml", "dlo_jax/pretrained/bilstm_tracking.npz"):
        assert needed in names, f"{needed} missing from the wheel"
    site = tmp / "site"
    r = subprocess.run([*pip, "install", "--no-deps", "--no-compile", "--target", str(site), str(wheel)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    return site, site / "bin" / "dlo-jax"


def _run(cmd, site, cwd):
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_installed_wheel_generates_outside_the_checkout(installed, tmp_path):
    site, script = installed
    away = tmp_path / "elsewhere"
    away.mkdir()
    r = _run([sys.executable, "-c", "import dlo_jax; print(dlo_jax.__file__)"], site, away)
    assert r.stdout.strip().startswith(str(site)), r.stdout + r.stderr
    for i, cmd in enumerate([[str(script)], [sys.executable, "-m", "dlo_jax.main"]]):
        run = tmp_path / f"run{i}"
        r = _run([*cmd, "+experiment=generate", "dataset=small", *TINY_OVERRIDES,
                  f"dataset.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={run}"], site, away)
        assert r.returncode == 0, r.stderr[-3000:]
        fig = json.loads((run / "generate.json").read_text())
        assert fig["n_trajectories"] == 6
        log = (run / "main.log").read_text()  # the run's messages, not only the console's
        assert "[dlo_jax.stages.pipeline][INFO] dataset:" in log and "trajectories 6" in log
        # the configs came from the package (pkg:// source), which resolves to the wheel's
        assert "path: dlo_jax.conf\n      schema: pkg" in (run / ".hydra" / "hydra.yaml").read_text()
    r = _run([str(script), "--help"], site, away)
    assert r.returncode == 0 and "u_shape" in r.stdout and "generate" in r.stdout


@pytest.mark.parametrize("args, expect", [
    (["+experiment=generate", "model.hiden=3"], "Could not override 'model.hiden'"),
    (["+experiment=generat"], "Could not find 'experiment/generat'"),
    (["+experiment=generate", "dataset=nope"], "Available options in 'dataset': paper"),
    (["+experiment=generate", "+experiment=train"], "Multiple values for experiment"),
    (["+experiment=generate", "model.hidden=${nope}"], "Interpolation key 'nope' not found"),
    (["+experiment=generate", "model.hidden=[1"], "override:"),
    # a multirun is validated whole: the bad second job stops it before the first runs
    (["+experiment=generate", "sim.backend=mujoco,cuda", "--multirun"], "sim.backend='cuda'"),
    (["+experiment=sweep_bilstm", "train.lr=1e-3,-1", "--multirun"], "train.lr=-1.0"),
])
def test_bad_overrides_are_refused_in_one_line(args, expect):
    with pytest.raises(cli_main.ConfigError) as e:
        cli_main.validate(args)
    msg = str(e.value)
    assert expect in msg and "\n" not in msg


def test_a_whole_grid_is_validated_cheaply():
    assert cli_main.validate(["+experiment=sweep_bilstm", "--multirun"]) == 270
    # the sweeper's own grammar in its params (range, choice) expands as Hydra expands it
    assert cli_main.validate(["+experiment=sweep_bilstm", "--multirun",
                              "+hydra.sweeper.params={train.epochs:'range(1,3)'}"]) == 540
    assert cli_main.validate(["+experiment=u_shape"]) == 1


def test_bad_override_exits_2_before_hydra_makes_a_run_dir(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "keep.txt").write_text("earlier run")
    r = subprocess.run([sys.executable, "-m", "dlo_jax.main", "+experiment=generate",
                        "sim.backend=mujoco,cuda", "--multirun", f"hydra.sweep.dir={run}",
                        f"dataset.cache_dir={tmp_path / 'c'}"],
                       cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "sim.backend='cuda'" in r.stderr
    assert sorted(p.name for p in run.iterdir()) == ["keep.txt"] and not (tmp_path / "c").exists()


def test_help_lists_every_stage_and_experiment():
    text = cli_main.usage()
    for name in ("generate", "train", "eval_model", "control", "u_shape", "random_goals",
                 "sweep_bilstm", "generate_cpu"):
        assert f"  {name} " in text


def test_a_grid_past_the_validated_jobs_still_has_each_value_checked(monkeypatch):
    """Beyond MAX_VALIDATED_JOBS the product is cut, but each swept value is still
    validated once: the bad -5 of the slowest axis is found before any job runs."""
    monkeypatch.setattr(cli_main, "MAX_VALIDATED_JOBS", 3)
    args = ["+experiment=generate", "--multirun", "dataset.n_trajectories=500,-5",
            "dataset.seed=range(0,10)"]
    with pytest.raises(cli_main.ConfigError, match=r"dataset.n_trajectories=-5"):
        cli_main.validate(args)
    # 3 of the product, then the values not yet seen: -5, and seeds 3..9
    assert cli_main.validate(args[:-2] + ["dataset.n_trajectories=500,600",
                                          "dataset.seed=range(0,10)"]) == 3 + 1 + 7


def test_multirun_flag_may_come_after_the_overrides(monkeypatch):
    """Hydra's parser accepts -m only before the overrides; the CLI puts it there."""
    seen = {}
    monkeypatch.setattr(cli_main, "validate", lambda args, plans=None: 1)
    monkeypatch.setattr(cli_main, "main", lambda: seen.setdefault("argv", list(sys.argv)))
    monkeypatch.setattr(cli_main, "_check_xla_flags", lambda: None)
    cli_main.cli(["+experiment=generate", "-m", "dataset.seed=0,1"])
    assert seen["argv"][1:] == ["-m", "+experiment=generate", "dataset.seed=0,1"]


def test_a_named_root_config_is_validated_too():
    """-cn/--config-name no longer skips the validation (job 0 ran before job 1 was
    refused); the flag may sit anywhere, as -m may."""
    for args in (["--multirun", "-cn", "config", "+experiment=generate", "sim.backend=mujoco,cuda"],
                 ["+experiment=generate", "sim.backend=mujoco,cuda", "--config-name=config", "-m"]):
        with pytest.raises(cli_main.ConfigError, match="sim.backend='cuda'"):
            cli_main.validate(args)
    with pytest.raises(cli_main.ConfigError, match="nope"):
        cli_main.validate(["-cn", "nope", "+experiment=generate"])


def test_relative_paths_are_the_launch_directorys():
    raw = {"dataset": {"cache_dir": "c"}, "train": {"init_from": "ck"}, "checkpoint": "m"}
    out = cli_main._anchored(raw, "/launch")
    assert (out["dataset"]["cache_dir"], out["train"]["init_from"], out["checkpoint"]) == (
        "/launch/c", "/launch/ck", "/launch/m")
    keep = {"dataset": {"cache_dir": "~/x"}, "train": {"init_from": "pretrained"},
            "checkpoint": None}
    assert cli_main._anchored(keep, "/launch") == keep


def test_a_sweep_axis_without_values_is_one_line():
    with pytest.raises(cli_main.ConfigError, match="no values"):
        cli_main.validate(["+experiment=generate", "-m", "dataset.seed=range(1,1)",
                           "dataset.n_trajectories=4,8"])
