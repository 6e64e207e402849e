"""The control stage's conditioning: a conditioned model is told the eval's cable, and a
cable outside its training range is said in the log and in control.json (no compile)."""
from types import SimpleNamespace

import numpy as np
import pytest

from dlo_jax.config import CableConfig, ModelConfig, SimConfig
from dlo_jax.model import conditioning
from dlo_jax.model.networks import Normalizer
from dlo_jax.stages import control
from dlo_jax.stages.control import eval_cond


def _model(names, lo, hi):
    z = np.zeros(2, np.float32)
    stats = conditioning.fit(np.asarray([lo, hi]), names)
    norm = Normalizer(z, z + 1, z, z + 1, np.zeros(8), np.ones(8), z, z + 1, **stats)
    return SimpleNamespace(cfg=ModelConfig(condition=names), params={"norm": norm})


def test_eval_cond_tells_the_eval_cable_and_warns_outside_the_training_range(monkeypatch):
    names = ("radius", "bending_stiffness", "rest_curvature")
    model = _model(names, [0.001, 1e-4, -6.0], [0.004, 2e-3, 6.0])
    wire = SimConfig(cable=CableConfig(radius=0.00075, youngs_modulus=1.5e8, rest_curvature=5.0))
    warned = []  # the stage's logger itself: Hydra's logging config may disable or divert it
    monkeypatch.setattr(control.log, "warning", warned.append)
    cond, info = eval_cond(model, wire)
    ei = 1.5e8 * np.pi * 0.00075**4 / 4
    np.testing.assert_allclose(cond, [0.00075, ei, 5.0], rtol=1e-6)
    assert info["names"] == list(names) and info["values"] == pytest.approx([0.00075, ei, 5.0],
                                                                           rel=1e-12)
    # the wire's radius and EI lie below the range; its pre-bend inside
    assert len(info["warnings"]) == 2
    assert info["warnings"][0].startswith("model.condition: radius=0.00075 lies outside")
    assert "bending_stiffness" in info["warnings"][1]
    assert warned == [f"control: {w}" for w in info["warnings"]]
    inside = SimConfig(cable=CableConfig(radius=0.003, youngs_modulus=2.0e7))
    assert eval_cond(model, inside)[1]["warnings"] == []
    assert eval_cond(SimpleNamespace(cfg=ModelConfig()), wire) == (None, None)


def _control_cfg(overrides, tmp_path, experiment="u_shape"):
    """The experiment's config as the CLI would parse it on a machine without a GPU."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from dlo_jax.main import CONF_MODULE
    from dlo_jax.stages import pipeline

    with initialize_config_module(config_module=CONF_MODULE, version_base=None):
        raw = OmegaConf.to_container(compose("config", overrides=[
            f"+experiment={experiment}", f"dataset.cache_dir={tmp_path}", *overrides]),
            resolve=True)
    return pipeline.parse(raw, gpu=False)


@pytest.mark.parametrize("extra", [[], ["model=mlp"]])
def test_the_arm_on_a_cpu_runs_the_shipped_mlp_of_its_cable(extra, tmp_path):
    """`+experiment=u_shape sim.robot=panda` composes as given (the integrator chosen, the
    train.init_from of a stage that does not train unread) and its model is the shipped
    MLP of the cable without the arm, said so."""
    cfg = _control_cfg(["sim.robot=panda", *extra], tmp_path)
    assert cfg["sim"].integrator == "implicitfast" and cfg["train"].init_from == "pretrained"
    m, why = control.load_control_model(cfg, tmp_path)
    assert m.meta["source"].endswith("mlp_tracking.npz") and "trained without the arm" in why


def test_a_kind_no_shipped_model_has_is_said(tmp_path, monkeypatch):
    """model=mlp with eval.cpu_model=same: no shipped MLP is a biLSTM's stand-in silently."""
    warned = []
    monkeypatch.setattr(control.log, "warning", warned.append)
    cfg = _control_cfg(["model=mlp", "model.hidden=64", "eval.cpu_model=same"], tmp_path)
    m, why = control.load_control_model(cfg, tmp_path)
    assert m.meta["source"].endswith("bilstm_paper.npz")
    assert "model.kind=mlp: the paper's biLSTM stands in" in why and len(warned) == 1


@pytest.mark.parametrize("experiment, name", [("lab_2d_cable", "mlp_lab_cable"),
                                              ("lab_wire", "mlp_lab_wire")])
def test_a_lab_scenario_on_a_cpu_runs_its_own_cables_shipped_mlp(experiment, name, tmp_path,
                                                                 monkeypatch):
    """The lab cables' MLPs ship (trained on their own tracking datasets): each scenario
    finds its own by dataset and cable, with nothing to warn about."""
    warned = []
    monkeypatch.setattr(control.log, "warning", warned.append)
    m, why = control.load_control_model(_control_cfg([], tmp_path, experiment), tmp_path)
    assert m.meta["source"].endswith(f"{name}.npz") and "standing in" not in why
    assert warned == []


def test_a_cable_nothing_ships_for_gets_the_mlp_stand_in_said_so(tmp_path, monkeypatch):
    """Another cable (the lab cable made stiffer): the paper cable's MLP stands in (the
    biLSTM takes about a second a control step on a CPU), warned and named in the
    description, never the lab cable's model silently."""
    warned = []
    monkeypatch.setattr(control.log, "warning", warned.append)
    cfg = _control_cfg(["sim.cable.youngs_modulus=4e8"], tmp_path, "lab_2d_cable")
    m, why = control.load_control_model(cfg, tmp_path)
    assert m.meta["source"].endswith("mlp_tracking.npz")
    assert "standing in: no shipped MLP of dataset=tracking_lab_cable" in why
    assert len(warned) == 1 and "stands in" in warned[0]
