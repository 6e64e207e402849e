"""Generation and closed-loop trials sharded over 4 (forced) CPU devices give the results
of one device."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT, TINY_OVERRIDES
from tests.test_main import TINY_CONTROL, TINY_MODEL


def cli(args, tmp_path, name, devices):
    env = {k: v for k, v in os.environ.items() if k != "DLO_JAX_KILL_AT"}
    flags = env.get("XLA_FLAGS", "")
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={devices}".strip()
    r = subprocess.run([sys.executable, "-m", "dlo_jax.main", *args,
                        f"dataset.cache_dir={tmp_path / name / 'cache'}",
                        f"hydra.run.dir={tmp_path / name / 'run'}"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return tmp_path / name / "run"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_four_devices_give_the_results_of_one(tmp_path):
    from dlo_jax import load_dataset

    gen = ["+experiment=generate", *TINY_OVERRIDES, "sim.backend=jax", "dataset.n_trajectories=6"]
    data = []
    for d in (1, 4):
        run = cli(gen, tmp_path, f"gen{d}", d)
        fig = json.loads((run / "generate.json").read_text())
        assert fig["n_devices"] == d
        ds = load_dataset(fig["dataset_dir"])
        data.append(ds.capsule_pos)
    np.testing.assert_allclose(data[0], data[1], rtol=0, atol=1e-6)

    ctl = ["+experiment=random_goals", *TINY_OVERRIDES, *TINY_MODEL, *TINY_CONTROL,
           "sim.backend=jax", "eval.n_trials=3", "eval.render=false"]
    runs = [cli(ctl, tmp_path, f"ctl{d}", d) for d in (1, 4)]
    assert [json.loads((r / "control.json").read_text())["n_devices"] for r in runs] == [1, 4]
    tr = [np.load(r / "traces.npz") for r in runs]
    for k in ("err", "action", "tcp"):
        np.testing.assert_allclose(tr[0][k], tr[1][k], rtol=0, atol=1e-5, err_msg=k)
