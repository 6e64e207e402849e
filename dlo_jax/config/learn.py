"""``model`` and ``train``: the dynamics network and its training."""
from __future__ import annotations

import math
import typing
from dataclasses import dataclass

from dlo_jax.config.base import _fail, _from_dict, _positive, check_seed, check_types
from dlo_jax.config.controller import MODEL_DTYPES
from dlo_jax.config.data import RANDOMIZE_KEYS, cable_values
from dlo_jax.config.sim import SimConfig


MODEL_KINDS = ("bilstm", "mlp")


MAX_HIDDEN, MAX_LAYERS = 1 << 24, 1 << 20  # sanity; memory is the preflight's estimate


@dataclass(frozen=True)
class ModelConfig:
    """The dynamics network; the paper's best: 3 biLSTM layers, 256 units per direction."""

    kind: str = "bilstm"
    hidden: int = 256
    layers: int = 3
    # the cable parameters the model is told (``dataset.randomize`` keys, docs/model.md,
    # "Conditioned on the cable"): each becomes one more input feature of every node;
    # empty: the paper's unconditioned model
    condition: tuple[str, ...] = ()

    def __post_init__(self):  # the Python API as strict as the command line; from JSON
        check_types(self, "model")  # (config.json, a card) the names come as a list

    def validate(self, p: str = "model") -> None:
        if self.kind not in MODEL_KINDS:
            _fail(f"{p}.kind", self.kind, f"allowed: {', '.join(MODEL_KINDS)}")
        for k, hi in (("hidden", MAX_HIDDEN), ("layers", MAX_LAYERS)):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= hi:
                _fail(f"{p}.{k}", v, f"must be an integer in [1, {hi}]")
        for k in self.condition:
            if k not in RANDOMIZE_KEYS:
                _fail(f"{p}.condition", list(self.condition),
                      f"{k!r} is not a cable parameter (known: {', '.join(RANDOMIZE_KEYS)})")
        if len(set(self.condition)) != len(self.condition):
            dup = next(k for k in self.condition if self.condition.count(k) > 1)
            _fail(f"{p}.condition", list(self.condition), f"{dup!r} is named twice")

    def check_against_sim(self, sim: "SimConfig", p: str = "model") -> None:
        """Cross-field rules: every conditioning key acts in ``sim.model`` (the others are
        constant for every cable of that model: a feature that tells nothing), and a key
        whose feature is its log (drawn log-uniformly) is > 0 for ``sim``'s cable."""
        for k in self.condition:
            key, log, models = RANDOMIZE_KEYS[k]
            if sim.model not in models:
                _fail(f"{p}.condition", list(self.condition),
                      f"{k!r} acts only in sim.model={' or '.join(models)} "
                      f"(sim.model={sim.model})")
            v = cable_values(sim, [k])[k]
            if log and not v > 0:
                _fail(f"sim.{key}", v, f"{p}.condition={list(self.condition)} takes the log "
                      f"of {k!r}: it must be > 0")

    @classmethod
    def from_dict(cls, d, prefix: str = "model"):
        cfg = _from_dict(cls, d, prefix)
        cfg.validate(prefix)
        return cfg


@dataclass(frozen=True)
class TrainConfig:
    """AdamW on the MSE of normalised next-step velocities; split 80/20 by trajectory."""

    epochs: int = 50
    batch_size: int = 128
    lr: float = 1e-4
    weight_decay: float = 1e-7
    val_fraction: float = 0.2
    seed: int = 0
    rollout_steps: int = 1  # k > 1: loss over k-step open-loop rollouts
    steps_per_call: int = 200  # minibatches per jitted call (one lax.scan)
    max_val_samples: int = 100_000
    eval_rollouts: int = 100
    eval_horizon: int = 150
    # start from another model's weights and normalisation (fine-tuning): null (fresh),
    # "pretrained" (the shipped dlo_jax/pretrained/bilstm_paper) or a checkpoint directory
    init_from: typing.Optional[str] = None
    # the arithmetic of the training step's network (weights, optimizer and validation
    # stay float32): "bfloat16" trains faster on a GPU, with larger 50-150-step errors
    # (benchmarks/RESULTS.md, Dynamics model), so float32 is the default
    compute_dtype: str = "float32"

    def __post_init__(self):  # the Python API as strict as the command line
        check_types(self, "train")

    def validate(self, p: str = "train") -> None:
        for k in ("epochs", "batch_size", "rollout_steps", "steps_per_call",
                  "max_val_samples", "eval_rollouts", "eval_horizon"):
            if getattr(self, k) < 1:
                _fail(f"{p}.{k}", getattr(self, k), "must be an integer >= 1")
        check_seed(f"{p}.seed", self.seed)
        _positive(f"{p}.lr", self.lr)
        if not (math.isfinite(self.weight_decay) and self.weight_decay >= 0):
            _fail(f"{p}.weight_decay", self.weight_decay, "must be a finite number >= 0")
        if not 0 < self.val_fraction < 1:
            _fail(f"{p}.val_fraction", self.val_fraction, "must be in (0, 1)")
        if self.init_from is not None and not isinstance(self.init_from, str):
            _fail(f"{p}.init_from", self.init_from, "null, 'pretrained' or a checkpoint directory")
        if self.compute_dtype not in MODEL_DTYPES:
            _fail(f"{p}.compute_dtype", self.compute_dtype, f"allowed: {', '.join(MODEL_DTYPES)}")

    @classmethod
    def from_dict(cls, d, prefix: str = "train"):
        cfg = _from_dict(cls, d, prefix)
        cfg.validate(prefix)
        return cfg
