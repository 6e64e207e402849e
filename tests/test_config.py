"""Bad input is rejected before any work, with an error naming the key."""
import copy
import dataclasses
import json
import math

import pytest

from dlo_jax.config import ConfigError, DatasetConfig, SimConfig
from dlo_jax.stages.pipeline import parse

BAD = [
    ({"sim": {"timestep": 0}}, "sim.timestep"),
    ({"sim": {"timestep": -0.001}}, "sim.timestep"),
    ({"sim": {"backend": "cuda"}}, "sim.backend"),
    ({"sim": {"model": "rope"}}, "sim.model"),
    ({"sim": {"cable": {"radius": -0.001}}}, "sim.cable.radius"),
    ({"sim": {"cable": {"radius": 0.02}}}, "sim.cable.radius"),  # thicker than long
    ({"sim": {"cable": {"rest_curvature": 30.0}}}, "sim.cable.rest_curvature"),  # 0.3 rad/joint
    ({"sim": {"cable": {"rest_curvature": float("nan")}}}, "sim.cable.rest_curvature"),
    ({"sim": {"model": "spatial", "cable": {"rest_curvature": 5.0}}}, "sim.cable.rest_curvature"),
    ({"sim": {"gravity": -9.81, "model": "spatial"}}, "sim.gravity"),
    ({"sim": {"gravity": float("inf"), "model": "spatial"}}, "sim.gravity"),
    ({"sim": {"gravity": 9.81}}, "sim.gravity"),  # planar: out of its plane
    ({"sim": {"clamp_height": 0.07}}, "sim.clamp_height"),  # planar
    ({"sim": {"clamp_height": 0.45, "model": "spatial"}}, "sim.clamp_height"),  # out of reach
    ({"sim": {"clamp_height": float("nan"), "model": "spatial"}}, "sim.clamp_height"),
    ({"sim": {"cable": {"n_capsules": 0}}}, "sim.cable.n_capsules"),
    ({"sim": {"cable": {"youngs_modulus": -1.0}}}, "sim.cable.youngs_modulus"),
    ({"sim": {"cable": {"damping": float("nan")}}}, "sim.cable.damping"),
    ({"sim": {"grip_solref": [0.0005, 1.0]}}, "sim.grip_solref"),
    ({"sim": {"solver": {"iterations": 0}}}, "sim.solver.iterations"),
    ({"sim": {"mjx_batch": 0}}, "sim.mjx_batch"),
    ({"sim": {"stiffnes": 3}}, "sim.stiffnes"),
    ({"dataset": {"n_trajectories": 0}}, "dataset.n_trajectories"),
    ({"dataset": {"n_trajectories": -5}}, "dataset.n_trajectories"),
    ({"dataset": {"shard_size": 0}}, "dataset.shard_size"),
    ({"dataset": {"record_every": 0}}, "dataset.record_every"),
    ({"dataset": {"record_every": 3}}, "dataset.record_every"),  # 5000 % 3 != 0
    ({"dataset": {"duration": 0.0}}, "dataset.duration"),
    ({"dataset": {"x_range": [-0.3, 0.35]}}, "dataset.x_range"),  # overstretch
    # domain randomization: one bad range per key, each named
    ({"dataset": {"randomize": {"radius": [0.004, 0.002]}}}, "dataset.randomize.radius"),
    ({"dataset": {"randomize": {"radius": [0.001, 0.01]}}}, "dataset.randomize.radius"),  # overlap
    ({"dataset": {"randomize": {"bending_stiffness": [0.0, 1e-3]}}},
     "dataset.randomize.bending_stiffness"),  # log-uniform from 0
    ({"sim": {"model": "spatial"}, "dataset": {"randomize": {"shear_ratio": [0.0, 0.5]}}},
     "dataset.randomize.shear_ratio"),
    ({"dataset": {"randomize": {"shear_ratio": [0.2, 0.5]}}}, "dataset.randomize.shear_ratio"),
    ({"dataset": {"randomize": {"damping": [-1.0, 1.0]}}}, "dataset.randomize.damping"),
    ({"dataset": {"randomize": {"density": [1000.0]}}}, "dataset.randomize.density"),
    ({"dataset": {"randomize": {"rest_curvature": [-30.0, 5.0]}}},
     "dataset.randomize.rest_curvature"),  # 0.3 rad per joint
    ({"sim": {"model": "spatial"}, "dataset": {"randomize": {"rest_curvature": [0.0, 5.0]}}},
     "dataset.randomize.rest_curvature"),
    ({"dataset": {"randomize": {"gravity": [0.0, 9.81]}}}, "dataset.randomize.gravity"),  # planar
    ({"sim": {"model": "spatial"}, "dataset": {"randomize": {"gravity": [-9.81, 0.0]}}},
     "dataset.randomize.gravity"),
    ({"sim": {"model": "spatial"}, "dataset": {"randomize": {"clamp_height": [0.0, 0.45]}}},
     "dataset.randomize.clamp_height"),  # out of reach
    ({"dataset": {"randomize": {"clamp_height": [0.0, 0.07]}}}, "dataset.randomize.clamp_height"),
    ({"sim": {"backend": "mjx"}, "dataset": {"randomize": {"damping": [0.1, 1.0]}}},
     "dataset.randomize.damping"),  # one cable per call
    ({"dataset": {"randomize": {"dampng": [0.1, 1.0]}}}, "dataset.randomize.dampng"),
    ({"dataset": {"y_range": [-0.45, 0.45]}}, "dataset.y_range"),  # overstretch
    ({"dataset": {"x_range": [0.3, 0.1]}}, "dataset.x_range"),  # low > high
    ({"dataset": {"z_range": [0.1, 0.2]}}, "dataset.z_range"),  # planar cannot leave z
    ({"dataset": {"psi_range": [-4.0, 1.0]}}, "dataset.psi_range"),
    ({"dataset": {"protocol": "spiral"}}, "dataset.protocol"),
    ({"dataset": {"n_waypoints": 4}}, "dataset.n_waypoints"),  # protocol target has 1
    ({"dataset": {"protocol": "waypoints", "n_waypoints": 4, "move_time": 2.0}}, "dataset.move_time"),
    ({"dataset": {"representation": {"n_nodes": 11}}}, "dataset.representation.n_nodes"),
    ({"dataset": {"representation": {"offset": 0}}}, "dataset.representation.offset"),
    ({"dataset": {"n_trajectories": "many"}}, "dataset.n_trajectories"),
    ({"train": {"compute_dtype": "float16"}}, "train.compute_dtype"),
    # the cable parameters a model is told: known, once each, acting in this sim.model
    ({"model": {"condition": ["stiffness"]}}, "model.condition"),
    ({"model": {"condition": ["radius", "radius"]}}, "model.condition"),
    ({"model": {"condition": ["gravity"]}}, "model.condition"),  # planar: no gravity
    ({"model": {"condition": "radius"}}, "model.condition"),
    # its log is the feature: a cable without damping would feed -inf to the network
    ({"model": {"condition": ["damping"]}, "sim": {"cable": {"damping": 0.0}}},
     "sim.cable.damping"),
    # no shipped model is conditioned: the control stage would run an unconditioned one
    ({"stage": "control", "eval": {"model": "pretrained"}, "model": {"condition": ["radius"]}},
     "model.condition"),
    ({"stage": "fly"}, "stage"),
    ({"colour": "red"}, "colour"),
    ({"distributed": {"enabled": "yes"}}, "distributed.enabled"),
    ({"distributed": {"enabled": True}, "stage": "train"}, "distributed.enabled"),
    ({"distributed": {"nodes": 2}}, "distributed.nodes"),
    ({"distributed": {"enabled": True, "num_processes": 2}}, "distributed.coordinator_address"),
    ({"distributed": {"enabled": True, "coordinator_address": "h:1", "num_processes": 2,
                      "process_id": 2}}, "distributed.process_id"),
]


@pytest.mark.parametrize("raw,key", BAD, ids=[k for _, k in BAD])
def test_bad_input_names_key(raw, key):
    with pytest.raises(ConfigError) as e:
        parse(raw)
    assert str(e.value).startswith(key + "="), str(e.value)


def test_defaults_are_the_paper():
    cfg = parse({})
    sim, ds = cfg["sim"], cfg["dataset"]
    assert sim.cable.n_capsules == 50 and sim.cable.length == 0.5
    assert sim.cable.radius == 0.005 and sim.timestep == 0.001
    assert (sim.cable.youngs_modulus, sim.cable.shear_modulus, sim.cable.damping) == (4e6, 1e6, 1.0)
    assert ds.x_range == (0.05, 0.35) and ds.y_range == (-0.2, 0.2) and ds.psi_range == (-1, 1)
    assert ds.n_trajectories == 10_000 and ds.duration == 5.0
    assert ds.representation.node_indices() == [2, 7, 12, 17, 22, 27, 32, 37, 42, 47]


def test_spatial_allows_out_of_plane_targets():
    sim = SimConfig.from_dict({"model": "spatial"})
    DatasetConfig.from_dict({"z_range": [0.14, 0.16]}, sim)


def test_reach_is_the_free_cable_length():
    sim = SimConfig()
    assert math.isclose(sim.reach, 0.485)


# ---------------------------------------------------------------------------------------
# Issue 22: every value, list item, seed, size, cross-stage rule and path, refused by
# pipeline.parse before any work (each case: the error type, one line, the key first,
# nothing written). Sizes are refused against this machine's memory or disk with the
# estimate named; the cases are far beyond any machine.
nan, inf = float("nan"), float("inf")
BAD_MORE = [
    # list items: type, finiteness, range
    ({"sim": {"grip_solref": [0.002, nan]}}, "sim.grip_solref"),
    ({"sim": {"grip_solref": ["a", "b"]}}, "sim.grip_solref"),
    ({"sim": {"grip_solref": [0.002, -1.0]}}, "sim.grip_solref"),
    ({"sim": {"grip_solref": [inf, 1.0]}}, "sim.grip_solref"),
    ({"sim": {"grip_solref": [0.002]}}, "sim.grip_solref"),
    ({"sim": {"grip_solref": "0.002,1"}}, "sim.grip_solref"),
    ({"sim": {"grip_solref": [0.002, None]}}, "sim.grip_solref"),
    ({"sim": {"grip_solref": [0.002, True]}}, "sim.grip_solref"),
    ({"sim": {"grip_solimp": [0.9, 0.95, nan, 0.5, 2.0]}}, "sim.grip_solimp"),
    ({"sim": {"grip_solimp": [0.9, 0.95, 0.001, 0.5, nan]}}, "sim.grip_solimp"),
    ({"sim": {"grip_solimp": [0.9, 0.95, -0.001]}}, "sim.grip_solimp"),
    ({"sim": {"grip_solimp": [0.9, 0.95, 0.001, 1.5, 2.0]}}, "sim.grip_solimp"),
    ({"sim": {"grip_solimp": [0.9, 0.95, 0.001, 0.5, 0.5]}}, "sim.grip_solimp"),
    ({"sim": {"grip_solimp": [0.9, 1.0, 0.001]}}, "sim.grip_solimp"),
    ({"sim": {"grip_solimp": [0.9, 0.95, 0.001, 0.5]}}, "sim.grip_solimp"),
    ({"dataset": {"x_range": ["a", 0.3]}}, "dataset.x_range"),
    ({"dataset": {"x_range": [0.05, nan]}}, "dataset.x_range"),
    ({"dataset": {"y_range": [-inf, 0.2]}}, "dataset.y_range"),
    ({"dataset": {"psi_range": [-1.0]}}, "dataset.psi_range"),
    ({"dataset": {"x_range": {"lo": 0.1}}}, "dataset.x_range"),
    ({"controller": {"noise_std": [0.5, 0.5, 0.0, nan]}}, "controller.noise_std"),
    ({"controller": {"noise_std": [0.5, 0.5, 0.0]}}, "controller.noise_std"),
    ({"controller": {"noise_std": [0.5, 0.5, 0.0, -3.0]}}, "controller.noise_std"),
    ({"controller": {"q": [nan]}}, "controller.q"),
    ({"controller": {"q": [1e39]}}, "controller.q"),  # inf in float32
    # bounded work: refused up front instead of running until killed
    ({"sim": {"solver": {"tolerance": 0.0, "iterations": 1000000000}}}, "sim.solver.iterations"),
    ({"sim": {"solver": {"ls_iterations": 1000000000}}}, "sim.solver.ls_iterations"),
    ({"controller": {"dt": 100000.0}}, "controller.dt"),
    ({"eval": {"max_time": 1000000.0}}, "eval.max_time"),
    ({"stage": "control", "eval": {"observation": {"kind": "markers", "fps": 1000000.0}}},
     "eval.observation.fps"),
    ({"controller": {"temperature": 1e-46}}, "controller.temperature"),  # 0 in float32
    ({"controller": {"noise_std": [0.5, 0.5, 0.0, 1e30]}}, "controller.noise_std"),
    ({"controller": {"q": []}}, "controller.q"),
    ({"controller": {"r": [5.0, 5.0]}}, "controller.r"),
    ({"controller": {"r": ["x"]}}, "controller.r"),
    ({"controller": {"q": [1.0, 2.0, 3.0]}}, "controller.q"),  # 10 nodes
    ({"controller": {"x_bounds": [0.0, inf]}}, "controller.x_bounds"),
    ({"controller": {"psi_bounds": [-4.0, 1.0]}}, "controller.psi_bounds"),
    ({"controller": {"z_bounds": [0.2, 0.1]}}, "controller.z_bounds"),
    ({"controller": {"z_bounds": [0.1, 0.2]}}, "controller.z_bounds"),  # planar: no z
    ({"sim": {"model": "spatial"}, "controller": {"z_bounds": [0.1, 0.2]}},
     "controller.noise_std"),  # z in a range no sample explores
    ({"eval": {"u_shape_pose": [0.3, 0.0, 0.15, 1.0]}}, "eval.u_shape_pose"),  # planar: no z
    ({"sim": {"model": "spatial"}, "eval": {"u_shape_pose": [0.3, 0.0, 0.9, 1.0]}},
     "eval.u_shape_pose"),  # out of reach in 3D
    ({"eval": {"u_shape_pose": [0.3, 0.0, nan]}}, "eval.u_shape_pose"),
    ({"eval": {"u_shape_pose": [0.3, 0.0]}}, "eval.u_shape_pose"),
    ({"eval": {"u_shape_pose": ["x", 0.0, 1.0]}}, "eval.u_shape_pose"),
    ({"eval": {"u_shape_pose": [1.0, 0.0, 1.0]}}, "eval.u_shape_pose"),  # out of reach
    ({"stage": "control", "eval": {"u_shape_pose": [0.3, 0.0, 5.0]}}, "eval.u_shape_pose"),
    ({"stage": "control", "eval": {"u_shape_pose": [0.4, 0.0, 1.0]}}, "eval.u_shape_pose"),
    # the failure-mode tasks and the lab scenario (env/targets.py, eval/report.py)
    ({"eval": {"scenario": "lab_4d"}}, "eval.scenario"),
    ({"eval": {"scenario": "lab_3d_platform"}}, "eval.scenario"),  # a planar sim
    ({"eval": {"start_pose": [0.1, 0.0, nan]}}, "eval.start_pose"),
    ({"eval": {"task": "large_deformation", "large_deformation_pose": [1.0, 0.0, 1.0]}}, "eval.large_deformation_pose"),
    ({"eval": {"task": "against_prebend"}}, "eval.task"),  # a straight cable
    ({"sim": {"model": "spatial"}, "eval": {"task": "wrong_start"}}, "eval.task"),
    ({"stage": "control", "eval": {"task": "wrong_start", "start_pose": [0.1, 0.0, 1.5]}},
     "eval.start_pose"),
    # scalars: type, finiteness
    ({"sim": {"timestep": nan}}, "sim.timestep"),
    ({"sim": {"timestep": "fast"}}, "sim.timestep"),
    ({"sim": {"timestep": True}}, "sim.timestep"),
    ({"sim": {"solver": {"tolerance": nan}}}, "sim.solver.tolerance"),
    ({"sim": {"cable": {"n_capsules": 6.5}}}, "sim.cable.n_capsules"),
    ({"sim": {"tcp_height": inf}}, "sim.tcp_height"),
    ({"sim": {"cable": {"armature": -1e-4}}}, "sim.cable.armature"),
    ({"sim": {"integrator": "RK4"}}, "sim.integrator"),
    ({"sim": {"solver": {"name": "PGS"}}}, "sim.solver.name"),
    ({"sim": {"solver": {"jacobian": "banded"}}}, "sim.solver.jacobian"),
    ({"sim": {"cable": 3}}, "sim.cable"),
    ({"dataset": {"max_speed": inf}}, "dataset.max_speed"),
    ({"dataset": {"move_time": -1.0}}, "dataset.move_time"),
    ({"dataset": {"reach_margin": 1.5}}, "dataset.reach_margin"),
    ({"dataset": {"max_grip_error": 0.0}}, "dataset.max_grip_error"),
    ({"dataset": {"n_trajectories": 1e9}}, "dataset.n_trajectories"),  # a float
    ({"train": {"lr": nan}}, "train.lr"),
    ({"train": {"lr": "1e-3x"}}, "train.lr"),
    ({"train": {"weight_decay": -1.0}}, "train.weight_decay"),
    ({"train": {"val_fraction": 1.0}}, "train.val_fraction"),
    ({"train": {"epochs": 0}}, "train.epochs"),
    ({"train": {"init_from": 3}}, "train.init_from"),
    ({"model": {"kind": "gru"}}, "model.kind"),
    ({"model": {"hidden": 0}}, "model.hidden"),
    ({"model": {"layers": "3"}}, "model.layers"),
    ({"controller": {"temperature": nan}}, "controller.temperature"),
    ({"controller": {"noise_beta": 5.0}}, "controller.noise_beta"),
    ({"controller": {"warm_start": "last"}}, "controller.warm_start"),
    ({"controller": {"temperature_mode": "auto"}}, "controller.temperature_mode"),
    ({"controller": {"model_dtype": "float16"}}, "controller.model_dtype"),
    ({"eval": {"n_trials": 1e9}}, "eval.n_trials"),  # a float
    ({"eval": {"success_tol": 0.0}}, "eval.success_tol"),
    ({"eval": {"early_stop_hold_s": nan}}, "eval.early_stop_hold_s"),
    ({"eval": {"model": "oracle"}}, "eval.model"),
    ({"eval": {"render": "yes"}}, "eval.render"),
    ({"eval": {"n_trials_cpu": -1}}, "eval.n_trials_cpu"),
    ({"checkpoint": 5}, "checkpoint"),
    # seeds
    ({"dataset": {"seed": -1}}, "dataset.seed"),
    ({"dataset": {"seed": 2**32}}, "dataset.seed"),
    ({"dataset": {"seed": 10**30}}, "dataset.seed"),
    ({"train": {"seed": -7}}, "train.seed"),
    ({"train": {"seed": 2**63}}, "train.seed"),
    ({"controller": {"seed": -1}}, "controller.seed"),
    ({"controller": {"seed": 2**40}}, "controller.seed"),
    ({"eval": {"goal_seed": -1}}, "eval.goal_seed"),
    ({"eval": {"seed": 3}}, "eval.seed"),  # removed: controller.seed seeds MPPI
    ({"dataset": {"seed": 1.5}}, "dataset.seed"),
]
# sizes against memory / disk: each refusal names its estimate (GB)
BAD_SIZES = [
    ({"dataset": {"duration": 1e9}}, "dataset.duration"),
    ({"dataset": {"n_trajectories": 10**12}}, "dataset.n_trajectories"),
    ({"stage": "train", "dataset": {"n_trajectories": 10**8}}, "dataset.n_trajectories"),
    ({"stage": "train", "model": {"hidden": 1_000_000}}, "model.hidden"),
    ({"stage": "train", "model": {"layers": 100_000}}, "model.layers"),
    ({"stage": "train", "model": {"kind": "mlp", "hidden": 10_000_000}}, "model.hidden"),
    ({"stage": "control", "eval": {"n_trials": 10**9, "n_trials_cpu": 0}}, "eval.n_trials"),
    ({"stage": "control", "eval": {"n_trials": 10**9, "n_trials_cpu": 10**9}}, "eval.n_trials"),
    ({"stage": "control", "controller": {"noise_window": 10**9}}, "controller.noise_window"),
    ({"sim": {"backend": "jax", "mjx_batch": 10**8}}, "sim.mjx_batch"),
    ({"dataset": {"shard_size": 10**8, "n_trajectories": 10**8}}, "dataset.shard_size"),
    # the open-loop evaluation after training holds every rollout at once
    ({"stage": "train", "train": {"eval_rollouts": 10**8}}, "train.eval_rollouts"),
    ({"stage": "eval_model", "train": {"eval_rollouts": 10**8}}, "train.eval_rollouts"),
]
BAD_MORE += [
    # a horizon longer than the trial (it hung planning 10^6 steps ahead)
    ({"stage": "control", "controller": {"horizon": 10**6, "noise_window": 10**6}},
     "controller.horizon"),
    ({"sim": {"n_threads": 100_000}}, "sim.n_threads"),
    ({"dataset": {"shard_size": 600, "n_trajectories": 500}}, "dataset.shard_size"),
    ({"dataset": {"n_trajectories": 12, "shard_size": 500}}, "dataset.shard_size"),
    # cross-stage rules
    ({"stage": "train", "train": {"eval_horizon": 300}}, "train.eval_horizon"),
    ({"stage": "eval_model", "train": {"eval_horizon": 251}}, "train.eval_horizon"),
    ({"stage": "train", "train": {"rollout_steps": 251}}, "train.rollout_steps"),
    ({"stage": "train", "dataset": {"n_trajectories": 1, "shard_size": 1}}, "dataset.n_trajectories"),
    ({"stage": "train", "dataset": {"n_trajectories": 2, "shard_size": 1},
      "train": {"val_fraction": 0.9}}, "train.val_fraction"),
    ({"stage": "train", "dataset": {"n_trajectories": 4, "shard_size": 4},
      "train": {"batch_size": 10_000}}, "train.batch_size"),
    ({"stage": "control", "eval": {"model": "train"}, "dataset": {"n_trajectories": 1, "shard_size": 1}},
     "dataset.n_trajectories"),
    ({"stage": "control", "eval": {"model": "train"}, "train": {"eval_horizon": 251}},
     "train.eval_horizon"),
    ({"eval": {"max_time": 0.1}}, "eval.max_time"),  # controller.dt 0.2
    ({"eval": {"max_time": 0.4}, "controller": {"horizon": 5}}, "controller.horizon"),
    ({"controller": {"dt": 0.03}}, "controller.dt"),
    # paths
    ({"dataset": {"cache_dir": ""}}, "dataset.cache_dir"),
    ({"dataset": {"cache_dir": "   "}}, "dataset.cache_dir"),
    ({"dataset": {"cache_dir": "/proc/dlo_cache"}}, "dataset.cache_dir"),
    ({"dataset": {"cache_dir": "/sys/x"}}, "dataset.cache_dir"),
    ({"dataset": {"cache_dir": "/tmp/" + "n" * 256}}, "dataset.cache_dir"),
    ({"dataset": {"name": "../../../x"}}, "dataset.name"),
    ({"dataset": {"name": "a/b"}}, "dataset.name"),
    ({"dataset": {"name": ""}}, "dataset.name"),
    ({"dataset": {"name": ".hidden"}}, "dataset.name"),
    ({"dataset": {"name": ".."}}, "dataset.name"),
    ({"checkpoint": "/nonexistent/model"}, "checkpoint"),
    ({"stage": "eval_model"}, "checkpoint"),  # no model trained for this config: before generating
    ({"train": {"init_from": "/nonexistent/model"}, "stage": "train"}, "train.init_from"),
]

def _parse_writes_nothing(raw, tmp_path):
    """parse(raw) with a fresh cache under tmp_path -> the error; the cache never appears."""
    raw = copy.deepcopy(raw)
    raw.setdefault("dataset", {}).setdefault("cache_dir", str(tmp_path / "cache"))
    with pytest.raises(ConfigError) as e:
        parse(raw)
    assert not (tmp_path / "cache").exists()
    return str(e.value)


@pytest.mark.parametrize("raw,key", BAD_MORE, ids=[f"{i}-{k}" for i, (_, k) in enumerate(BAD_MORE)])
def test_every_bad_value_is_refused_before_any_work(raw, key, tmp_path):
    msg = _parse_writes_nothing(raw, tmp_path)
    assert msg.startswith(key + "=") and "\n" not in msg, msg


@pytest.mark.parametrize("raw,key", BAD_SIZES, ids=[f"{i}-{k}" for i, (_, k) in enumerate(BAD_SIZES)])
def test_sizes_beyond_this_machine_are_refused_naming_the_estimate(raw, key, tmp_path):
    msg = _parse_writes_nothing(raw, tmp_path)
    assert msg.startswith(key + "=") and "\n" not in msg, msg
    assert " GB" in msg and ("of memory here" in msg or " disk of " in msg), msg


def test_size_refusals_name_the_estimate(tmp_path):
    msg = _parse_writes_nothing({"dataset": {"duration": 1e9}}, tmp_path)
    assert "500 trajectories x 50000000001 samples" in msg and "GB of memory here" in msg
    msg = _parse_writes_nothing({"dataset": {"n_trajectories": 10**12}}, tmp_path)
    assert "the dataset would take ~" in msg and "disk" in msg


def _file(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    return f


PATHS = [
    (lambda t: {"dataset": {"cache_dir": str(_file(t))}}, "dataset.cache_dir", "not a directory"),
    (lambda t: {"dataset": {"cache_dir": str(_file(t) / "sub")}}, "dataset.cache_dir", "is a file"),
    (lambda t: {"checkpoint": str(_file(t))}, "checkpoint", "no config.json"),
    (lambda t: {"stage": "eval_model", "checkpoint": str(_ckpt(t, n_nodes=5))}, "checkpoint",
     "5 nodes"),
    (lambda t: {"stage": "eval_model", "checkpoint": str(_ckpt(t, dt=0.05))}, "checkpoint",
     "0.05 s"),
    (lambda t: {"stage": "control", "checkpoint": str(_ckpt(t, kind="gru"))}, "checkpoint",
     "model.kind"),
    (lambda t: {"stage": "eval_model", "checkpoint": str(_ckpt(t, tamper=True))}, "checkpoint",
     "checksum mismatch"),
    (lambda t: {"stage": "eval_model", "checkpoint": str(_ckpt(t, drop="n_nodes"))}, "checkpoint",
     "lacks"),
]


def _ckpt(tmp_path, n_nodes=10, dt=0.02, kind="bilstm", tamper=False, drop=None, data=None):
    """A checkpoint directory holding only a (sealed) config.json; ``data``: the training
    data config it records (``content_configs``' form)."""
    from dlo_jax.data.store import seal

    d = tmp_path / "ckpt"
    d.mkdir()
    meta = {"model": {"kind": kind, "hidden": 8, "layers": 1}, "n_nodes": n_nodes, "dt": dt,
            "hash": "0" * 16}
    if data is not None:
        meta["data"] = data
    meta.pop(drop, None)
    meta = seal(meta)
    if tamper:
        meta["dt"] = 0.04
    (d / "config.json").write_text(json.dumps(meta))
    return d


@pytest.mark.parametrize("make,key,why", PATHS, ids=[f"{i}-{k}" for i, (_, k, _) in enumerate(PATHS)])
def test_bad_paths_and_foreign_checkpoints_are_refused_first(make, key, why, tmp_path):
    msg = _parse_writes_nothing(make(tmp_path), tmp_path)
    assert msg.startswith(key + "=") and why in msg and "\n" not in msg, msg


def _trained_on(edit=None, **ds):
    """The default config's training data (as a checkpoint's config.json records it),
    edited by ``edit(content)``."""
    from dlo_jax.config import DatasetConfig, SimConfig
    from dlo_jax.data.generate import content_configs

    c = json.loads(json.dumps(content_configs(SimConfig(), DatasetConfig(**ds))))
    if edit is not None:
        edit(c)
    return c


def _set(path, value):
    def edit(c):
        node = c
        *parents, leaf = path.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return edit


# a checkpoint is compared with the run by the training config it records (issue 34):
# (its training data, overrides of the run, allow_other_cable, the refusal or None)
COMPAT = [
    (_trained_on(), {}, False, None),
    (_trained_on(_set("sim.cable.youngs_modulus", 4e8)), {}, False,
     "trained on another cable (sim.cable.youngs_modulus=400000000.0 (here 4000000.0))"),
    (_trained_on(_set("sim.cable.youngs_modulus", 4e8)), {}, True, None),
    (_trained_on(), {"sim": {"cable": {"damping": 2.0}}}, False,
     "sim.cable.damping=1.0 (here 2.0)"),
    (_trained_on(), {"dataset": {"representation": {"offset": 3}}}, False,
     "trained with dataset.representation.offset=2 (here 3)"),
    (_trained_on(), {"dataset": {"representation": {"offset": 3}}}, True,
     "trained with dataset.representation.offset=2 (here 3)"),  # no transfer across nodes
    (_trained_on(_set("sim.model", "spatial")), {}, True, "trained with sim.model=spatial"),
    # a randomized training: any value within its range, none outside
    (_trained_on(_set("dataset.randomize", {"damping": [0.5, 3.0]})),
     {"sim": {"cable": {"damping": 2.0}}}, False, None),
    (_trained_on(_set("dataset.randomize", {"damping": [0.5, 3.0]})),
     {"sim": {"cable": {"damping": 5.0}}}, False, "damping in [0.5, 3] (dataset.randomize.damping; here 5)"),
    # the radius drawn alone: EI followed it at the trained E, so E is what must match
    (_trained_on(_set("dataset.randomize", {"radius": [0.002, 0.006]})),
     {"sim": {"cable": {"radius": 0.003}}}, False, None),
    (_trained_on(_set("dataset.randomize", {"radius": [0.002, 0.006]})),
     {"sim": {"cable": {"radius": 0.003, "youngs_modulus": 8e6}}}, False,
     "sim.cable.youngs_modulus=4000000.0 (here 8000000.0)"),
    # the planar chain has no shear: a planar model is not refused over G, drawn or not
    (_trained_on(), {"sim": {"cable": {"shear_modulus": 2e6}}}, False, None),
    (_trained_on(_set("dataset.randomize", {"damping": [0.5, 3.0], "shear_ratio": [0.2, 0.3]})),
     {"sim": {"cable": {"shear_modulus": 2.4e6}}}, False, None),
    # a record that is not a config: named as the checkpoint's, never a bare error
    (_trained_on(_set("sim", "garbage")), {}, False, "its recorded training config is not a valid one"),
    (_trained_on(_set("sim.future_key", 1)), {}, False, "its recorded training config is not a valid one"),
    (_trained_on(_set("dataset.randomize", {"damping": ["a", 2]})), {}, False,
     "its recorded training config is not a valid one"),
    (None, {}, False, "records no training config"),
    (None, {}, True, None),
]


@pytest.mark.parametrize("data,run,allow,why", COMPAT, ids=[str(w) for *_, w in COMPAT])
def test_a_checkpoint_is_matched_to_the_run_by_its_training_config(data, run, allow, why, tmp_path):
    raw = {"stage": "eval_model", "checkpoint": str(_ckpt(tmp_path, kind="mlp", data=data)),
           "allow_other_cable": allow, **run}
    if why is None:
        parse(raw)
        return
    msg = _parse_writes_nothing(raw, tmp_path)
    assert msg.startswith("checkpoint=") and why in msg and "\n" not in msg, msg


def test_run_dir_that_is_a_file_and_os_errors_name_the_key(tmp_path):
    from dlo_jax.stages import pipeline

    with pytest.raises(ConfigError, match=r"^hydra\.run\.dir=.*not a directory"):
        pipeline.run({"dataset": {"cache_dir": str(tmp_path / "c")}}, _file(tmp_path))
    assert not (tmp_path / "c").exists()
    cfg = parse({"dataset": {"cache_dir": str(tmp_path / "c")}})
    e = PermissionError(13, "Permission denied", str(tmp_path / "c" / "datasets" / "x"))
    line = pipeline._os_error_line(e, cfg, tmp_path / "run")
    assert line.startswith("dataset.cache_dir=") and "Permission denied" in line


def test_unwritable_cache_is_refused(tmp_path):
    import os

    if os.geteuid() == 0:
        pytest.skip("root writes anywhere")
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        msg = _parse_writes_nothing({"dataset": {"cache_dir": str(ro / "c")}}, tmp_path)
        assert msg.startswith("dataset.cache_dir=") and "not writable" in msg
    finally:
        ro.chmod(0o700)


def test_cable_values_invert_randomized_sim():
    """``cable_values`` against hand values of the lab cable preset (EI = E pi r^4 / 4),
    and as the inverse of ``randomized_sim`` (planar and spatial keys)."""
    from dlo_jax.config import (RANDOMIZE_KEYS, CableConfig, cable_values, randomized_sim)

    lab = SimConfig(cable=CableConfig(radius=0.003, youngs_modulus=2.0e7, shear_modulus=1.1e7,
                                      damping=6.4e-3, density=1260.0))
    v = cable_values(lab)
    assert list(v) == list(RANDOMIZE_KEYS)
    assert v["bending_stiffness"] == pytest.approx(2.0e7 * math.pi * 0.003**4 / 4, rel=1e-12)
    assert v["bending_stiffness"] == pytest.approx(1.2723e-3, rel=1e-4)
    assert (v["radius"], v["shear_ratio"], v["damping"], v["density"]) == (0.003, 0.55, 6.4e-3, 1260.0)
    assert (v["rest_curvature"], v["gravity"], v["clamp_height"]) == (0.0, 0.0, 0.0)
    assert cable_values(lab, ["damping", "radius"]) == {"damping": 6.4e-3, "radius": 0.003}
    draws = {"radius": 0.002, "bending_stiffness": 4e-4, "damping": 0.05, "density": 1500.0,
             "rest_curvature": -3.0}
    back = cable_values(randomized_sim(SimConfig(), draws), draws)
    assert back == pytest.approx(draws, rel=1e-12)
    spatial = {"shear_ratio": 0.4, "gravity": 9.81, "clamp_height": 0.07, "radius": 0.004}
    sim3 = SimConfig(model="spatial")
    assert cable_values(randomized_sim(sim3, spatial), spatial) == pytest.approx(spatial, rel=1e-12)
    # and the other way: a preset rebuilt from its own values is the preset
    rebuilt = randomized_sim(SimConfig(), cable_values(lab))
    assert dataclasses.asdict(rebuilt.cable) == pytest.approx(dataclasses.asdict(lab.cable),
                                                              rel=1e-12)
    with pytest.raises(ValueError, match="unknown keys"):
        cable_values(lab, ["stiffness"])


def test_a_dataset_beyond_the_free_disk_is_refused_unless_it_is_cached(tmp_path, monkeypatch):
    """Free space, not the disk's total, bounds a new dataset; bytes already cached under
    the dataset's name count as available (a resumed or reused dataset)."""
    import collections

    from dlo_jax.stages import preflight

    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(preflight.shutil, "disk_usage",
                        lambda p: usage(10**13, 10**13 - 10**6, 10**6))
    msg = _parse_writes_nothing({"stage": "generate"}, tmp_path)
    assert msg.startswith("dataset.n_trajectories=") and "free on the disk" in msg, msg
    cached = tmp_path / "cache" / "datasets" / "paper-0123456789abcdef"
    cached.mkdir(parents=True)
    with open(cached / "shard_00000.npz", "wb") as f:  # sparse: no real bytes written
        f.truncate(int(preflight.dataset_bytes(SimConfig(), DatasetConfig())))
    parse({"stage": "generate", "dataset": {"cache_dir": str(tmp_path / "cache")}})


def test_the_generalist_flow_is_accepted_on_the_lab_cables():
    """docs/model.md's generalist (a planar model trained on dataset=randomized) used with
    checkpoint= on the lab scenarios: every cable value the lab cables have lies in its
    trained ranges, and the planar chain's inert keys (G) are not compared."""
    from hydra import compose, initialize_config_module
    from omegaconf import OmegaConf

    from dlo_jax.data.generate import content_configs
    from dlo_jax.stages import pipeline, preflight

    def cfg(over):
        with initialize_config_module(config_module="dlo_jax.conf", version_base=None):
            return pipeline.parse(OmegaConf.to_container(compose("config", over), resolve=True),
                                  gpu=False)

    tr = cfg(["+experiment=train", "dataset=randomized"])
    trained = json.loads(json.dumps(content_configs(tr["sim"], tr["dataset"])))
    for e in ("lab_2d_cable", "lab_wire", "u_shape"):
        run = cfg([f"+experiment={e}"])
        assert preflight.training_differences(
            trained, content_configs(run["sim"], run["dataset"])) == ([], []), e
    # and the paper cable's own model is refused on the lab cable, naming its values
    pap = cfg(["+experiment=train"])
    lab = cfg(["+experiment=lab_2d_cable"])
    fixed, cable = preflight.training_differences(
        json.loads(json.dumps(content_configs(pap["sim"], pap["dataset"]))),
        content_configs(lab["sim"], lab["dataset"]))
    assert not fixed and any(c.startswith("sim.cable.radius=") for c in cable), cable
