"""The train and eval_model stages with a model conditioned on the cable: a tiny randomized
dataset generated, the model trained on each trajectory's own cable, checkpointed,
reloaded without Hydra and evaluated again from its checkpoint (tiny, C MuJoCo)."""
import json

import numpy as np

from dlo_jax.config import RandomizeConfig, to_dict
from dlo_jax.data.store import load_dataset
from dlo_jax.model import conditioning
from dlo_jax.model.train import load_model, split_by_trajectory
from dlo_jax.stages import pipeline
from tests.conftest import tiny_ds, tiny_sim

NAMES = ["radius", "damping", "bending_stiffness"]  # EI is not drawn: it follows the radius


def test_conditioned_train_stage_uses_each_trajectorys_cable(tmp_path):
    ds = tiny_ds(tmp_path / "cache", n_trajectories=8,
                 randomize=RandomizeConfig(radius=(0.001, 0.004), damping=(0.01, 1.0)))
    raw = {"stage": "train", "sim": to_dict(tiny_sim(backend="mujoco")), "dataset": to_dict(ds),
           "model": {"kind": "mlp", "hidden": 8, "layers": 1, "condition": NAMES},
           "train": {"epochs": 1, "batch_size": 16, "steps_per_call": 8, "eval_rollouts": 3,
                     "eval_horizon": 10, "lr": 1e-3},
           "eval": {"u_shape_pose": [0.02, 0.005, 0.3]}}
    fig = pipeline.run(raw, tmp_path / "run")
    assert np.isfinite(fig["val_loss"]) and np.isfinite(fig["eval"]["e_shape_cm"]["10"])
    data = load_dataset(fig["dataset_dir"])
    assert data.param_names == ["radius", "damping"]
    vals = data.cable_values(NAMES)
    np.testing.assert_array_equal(vals[:, :2], data.params)
    m = load_model(fig["checkpoint_dir"])
    assert m.cfg.condition == tuple(NAMES)
    tr, _ = split_by_trajectory(len(data), 0.2, 0)
    want = conditioning.fit(vals[tr], NAMES)
    for k, v in want.items():
        np.testing.assert_allclose(getattr(m.params["norm"], k), v, rtol=1e-6)
    cfg = json.loads((tmp_path / "run" / "train.json").read_text())
    assert cfg["checkpoint_dir"] == fig["checkpoint_dir"]
    # eval_model from the checkpoint: the same validation rollouts, the same cables
    ev = pipeline.run({**raw, "stage": "eval_model", "checkpoint": fig["checkpoint_dir"]},
                      tmp_path / "run2")
    assert ev["e_shape_cm"] == fig["eval"]["e_shape_cm"]
