"""``dry_run=true``: the plan names what the command would do, with counts computed here
by hand from the same config, and the command line prints it and writes nothing."""
from __future__ import annotations

import pytest

from dlo_jax.config import ConfigError
from dlo_jax.stages import plan
from tests.conftest import ROOT, run_cli
from tests.stages.test_control import _control_cfg


def test_the_u_shape_plan_counts_the_trials_and_the_model_steps(tmp_path):
    cfg = _control_cfg(["dry_run=true"], tmp_path)
    lines = plan.describe(cfg)
    assert lines[0].startswith("dry run (dry_run=true): stage=control")
    assert lines[1].startswith("model: the shipped pretrained MLP mlp_tracking")
    # hold: 30 s / 0.1 s = 300 control steps; K 20 x H 10 x (0.1 s / 0.02 s) = 1000
    assert ("trials: 2 of eval.n_trials=100 (no GPU: eval.n_trials_cpu) of task u_shape, "
            "up to 30 s = 300 control steps of 0.1 s each, controller hold (K 20 x (H 10 x 5) "
            "= 1000 model steps a control step), the mujoco plant, observation exact, early "
            "stop 10 s after holding") == lines[2]
    # settling and iterations counted too: 20 x (10 x 5 + 25) x 2 = 3000
    more = plan.describe(_control_cfg(["controller.settle_steps=25",
                                       "controller.n_iterations=2"], tmp_path))
    assert "(K 20 x (H 10 x 5 + 25 settling) x 2 iterations = 3000 model steps" in more[2]
    off = plan.describe(_control_cfg(["eval.early_stop_hold_s=30"], tmp_path))
    assert off[2].endswith("observation exact, no early stop")


def test_a_run_that_trains_plans_its_data_and_epochs(tmp_path):
    cfg = _control_cfg(["eval.model=train", "train.epochs=3", "dataset.n_trajectories=40",
                        "dataset.shard_size=20"],
                       tmp_path, "lab_2d_cable")
    lines = plan.describe(cfg)
    # 40 trajectories x 5 s / 1 ms; 32 training trajectories x (5 s / 20 ms) transitions
    steps = int(round(cfg["dataset"].duration / cfg["sim"].timestep))
    assert f"40 trajectories x {steps} physics steps = {40 * steps:.3g} planar steps" in lines[1]
    assert lines[1].startswith("dataset tracking_lab_cable: to simulate at " + str(tmp_path))
    per = round(cfg["dataset"].duration / (cfg["dataset"].record_every * cfg["sim"].timestep))
    assert (f"trained 3 epochs on ~{32 * per:.3g} samples an epoch" in lines[2]
            and lines[2].endswith(": new"))
    assert lines[3].startswith("warning: eval.model=train without a GPU")
    assert "controller hold_lab" in lines[4] and "observation markers" in lines[4]


def test_the_pipeline_itself_runs_nothing_on_a_dry_run(tmp_path):
    """The path the CLI's check does not take (a Hydra flag, the Python API): pipeline.run
    logs the plan and returns before the run directory or the cache exist."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from dlo_jax.main import CONF_MODULE
    from dlo_jax.stages import pipeline

    with initialize_config_module(config_module=CONF_MODULE, version_base=None):
        raw = OmegaConf.to_container(compose("config", overrides=[
            "+experiment=train", "dataset=small", "dry_run=true",
            f"dataset.cache_dir={tmp_path / 'c'}"]), resolve=True)
    assert pipeline.run(raw, tmp_path / "run") == {"dry_run": True}
    assert not (tmp_path / "run").exists() and not (tmp_path / "c").exists()


def test_dry_run_must_be_a_bool(tmp_path):
    with pytest.raises(ConfigError, match=r"^dry_run='yes': expected true or false"):
        _control_cfg(["dry_run=yes"], tmp_path)


def test_the_command_line_prints_every_jobs_plan_and_writes_nothing(tmp_path):
    r = run_cli(["--multirun", "+experiment=u_shape", "dry_run=true", "controller.seed=0,1",
                 f"dataset.cache_dir={tmp_path / 'c'}", f"hydra.sweep.dir={tmp_path / 'm'}"],
                cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    jobs = [ln for ln in r.stdout.splitlines() if ln.startswith("job: ")]
    assert len(jobs) == 2 and "controller.seed=1" in jobs[1]
    assert r.stdout.count("trials: 2 of eval.n_trials=100") == 2
    assert not (tmp_path / "c").exists() and not (tmp_path / "m").exists()
    assert not (tmp_path / "outputs").exists() and not (tmp_path / "multirun").exists()
    # a sweep over dry_run itself is refused: neither half is what was meant
    r = run_cli(["--multirun", "+experiment=u_shape", "dry_run=true,false",
                 f"dataset.cache_dir={tmp_path / 'c'}"], cwd=tmp_path)
    assert r.returncode == 2 and "swept over true and false" in r.stderr
    assert not (tmp_path / "c").exists() and not (tmp_path / "multirun").exists()
