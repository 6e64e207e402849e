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
    assert not (tmp_path / "c").exists() and not (tmp_path / "run" / "generate.json").exists()


@pytest.mark.mjx
@pytest.mark.timeout(900)
def test_generate_with_mjx_on_cpu(tmp_path):
    run = tmp_path / "run"
    r = run_cli(["+experiment=generate", "dataset=small", *TINY_OVERRIDES, "sim.backend=mjx",
                 f"dataset.cache_dir={tmp_path / 'cache'}", f"hydra.run.dir={run}"], cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    fig = json.loads((run / "generate.json").read_text())
    assert fig["backend"] == "mjx" and fig["n_trajectories"] == 6 and fig["n_rejected"] == 0
