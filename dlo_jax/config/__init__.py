"""Plain frozen configs: what Hydra composes becomes these before any work starts.

Each ``from_dict`` rejects unknown keys and each ``validate`` rejects bad values with a
``ConfigError`` naming the full key (``sim.timestep``), so a run fails before it writes
anything. Library code only ever sees these objects, never an OmegaConf node.

One module per stage's group, each holding its configs and their validation: ``base``
(the error, typed construction, number and seed rules, the hash), ``sim``, ``data``
(``dataset``), ``learn`` (``model``, ``train``), ``controller`` (and its presets),
``evaluation`` (``eval``). Every name is importable from ``dlo_jax.config``.
"""
from __future__ import annotations

from dlo_jax.config.base import (ConfigError, is_number, F32_TINY, F32_MAX, MAX_SEED,
                                 check_seed, to_dict, config_hash)
from dlo_jax.config.sim import (CableConfig, MAX_SOLVER_ITERATIONS, SolverConfig, MODELS,
                                MAX_THREADS_PER_CORE, BACKENDS, ROBOTS, ROBOT_BACKENDS,
                                ROBOT_SERVOS, IK_DAMPING_MAX, IK_POSTURE_MAX, INTEGRATORS,
                                SimConfig)
from dlo_jax.config.data import (PROTOCOLS, MAX_NODES, RepresentationConfig, RANDOMIZE_KEYS,
                                 RandomizeConfig, randomized_sim, cable_values, DatasetConfig,
                                 n_physics_steps, n_samples)
from dlo_jax.config.learn import (MODEL_KINDS, MAX_HIDDEN, MAX_LAYERS, ModelConfig, TrainConfig)
from dlo_jax.config.controller import (WARM_STARTS, TEMPERATURES, TCP_LAWS, PANDA_LAW_INPUTS,
                                       MODEL_DTYPES, MAX_CONTROL_DT, MAX_TRIAL_S,
                                       ControllerConfig, CONTROLLER_PRESETS_DIR,
                                       controller_presets, controller_preset)
from dlo_jax.config.evaluation import (OBSERVATION_KINDS, MAX_FRAMES_PER_STEP, INTERPOLATIONS,
                                       ObservationConfig, frame_ratio, TASKS, FAILURE_TASKS,
                                       SCENARIOS, MODEL_SOURCES, CPU_MODELS, EvalConfig)

__all__ = [
    "BACKENDS",
    "CONTROLLER_PRESETS_DIR",
    "CPU_MODELS",
    "CableConfig",
    "ConfigError",
    "ControllerConfig",
    "DatasetConfig",
    "EvalConfig",
    "F32_MAX",
    "F32_TINY",
    "FAILURE_TASKS",
    "IK_DAMPING_MAX",
    "IK_POSTURE_MAX",
    "INTEGRATORS",
    "INTERPOLATIONS",
    "MAX_CONTROL_DT",
    "MAX_FRAMES_PER_STEP",
    "MAX_HIDDEN",
    "MAX_LAYERS",
    "MAX_NODES",
    "MAX_SEED",
    "MAX_SOLVER_ITERATIONS",
    "MAX_THREADS_PER_CORE",
    "MAX_TRIAL_S",
    "MODELS",
    "MODEL_DTYPES",
    "MODEL_KINDS",
    "MODEL_SOURCES",
    "ModelConfig",
    "OBSERVATION_KINDS",
    "ObservationConfig",
    "PANDA_LAW_INPUTS",
    "PROTOCOLS",
    "RANDOMIZE_KEYS",
    "ROBOTS",
    "ROBOT_BACKENDS",
    "ROBOT_SERVOS",
    "RandomizeConfig",
    "RepresentationConfig",
    "SCENARIOS",
    "SimConfig",
    "SolverConfig",
    "TASKS",
    "TCP_LAWS",
    "TEMPERATURES",
    "TrainConfig",
    "WARM_STARTS",
    "cable_values",
    "check_seed",
    "config_hash",
    "controller_preset",
    "controller_presets",
    "frame_ratio",
    "is_number",
    "n_physics_steps",
    "n_samples",
    "randomized_sim",
    "to_dict",
]
