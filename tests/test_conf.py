"""The packaged Hydra configs against the frozen dataclasses: the root config's YAML holds
the dataclasses' defaults exactly (one set of defaults, two spellings, kept equal here),
every preset of every group composes and validates, and a dataset preset sizes nothing
but the dataset."""
from __future__ import annotations

from importlib import resources

import pytest
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from dlo_jax.stages import pipeline
from dlo_jax.config import (ConfigError, ControllerConfig, DatasetConfig, EvalConfig, ModelConfig, SimConfig,
                            TrainConfig, to_dict)
from dlo_jax.main import CONF_MODULE


def _compose(overrides=()) -> dict:
    with initialize_config_module(config_module=CONF_MODULE, version_base=None):
        return OmegaConf.to_container(compose("config", overrides=list(overrides)), resolve=True)


def _presets(group: str) -> list[str]:
    d = resources.files(CONF_MODULE).joinpath(*group.split("/"))
    return sorted(f.name[:-5] for f in d.iterdir() if f.name.endswith(".yaml"))


def test_root_yaml_equals_the_dataclass_defaults():
    raw = _compose()
    sim = SimConfig.from_dict(raw["sim"])
    for name, parsed, default in [
            ("sim", sim, SimConfig()), ("dataset", DatasetConfig.from_dict(raw["dataset"], sim), DatasetConfig()),
            ("model", ModelConfig.from_dict(raw["model"]), ModelConfig()),
            ("train", TrainConfig.from_dict(raw["train"]), TrainConfig()),
            ("controller", ControllerConfig.from_dict(raw["controller"]), ControllerConfig()),
            ("eval", EvalConfig.from_dict(raw["eval"], sim), EvalConfig())]:
        assert to_dict(parsed) == to_dict(default), f"conf/{name} differs from {type(default).__name__}()"
        # every key written out: one the YAML lacks takes '+key=' on the command line
        missing = set(to_dict(default)) - set(raw[name])
        assert not missing, f"conf/{name} lacks {sorted(missing)}"


GROUPS = ["sim/cable", "dataset", "model", "train", "controller", "eval"]


@pytest.mark.parametrize("override", [f"{g}={p}" for g in GROUPS for p in _presets(g)]
                         + [f"+experiment={e}" for e in _presets("experiment")])
def test_every_preset_composes_and_validates(override, tmp_path):
    if override == "+experiment=sweep_bilstm_random":
        pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    raw = _compose([override, f"dataset.cache_dir={tmp_path}"])
    if override == "+experiment=eval_model":  # valid, but no model trained in this cache
        with pytest.raises(ConfigError, match="checkpoint"):
            pipeline.parse(raw)
        return
    pipeline.parse(raw)


@pytest.mark.parametrize("preset", _presets("dataset"))
def test_a_dataset_preset_changes_only_the_dataset(preset):
    base, chosen = _compose(), _compose([f"dataset={preset}"])
    assert {k: v for k, v in chosen.items() if k != "dataset"} == \
        {k: v for k, v in base.items() if k != "dataset"}
