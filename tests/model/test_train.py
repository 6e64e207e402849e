"""The dynamics models and their training: shapes, normalisation, the split, checkpoints and
resume, bfloat16, the fused biLSTM layer and its hand-written backward, shipped models (tiny, CPU)."""
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import ConfigError, ModelConfig, TrainConfig
from dlo_jax.model.checkpoint import CheckpointError
from dlo_jax.model.dynamics import ModelState, init_params, make_dynamics
from dlo_jax.model.train import fit_normalizer, load_model, split_by_trajectory, train
from tests.toys import DT, synthetic_state

SMALL = ModelConfig(kind="bilstm", hidden=8, layers=2)


TRAIN = TrainConfig(epochs=3, batch_size=16, lr=1e-2, steps_per_call=16, eval_rollouts=4,
                    eval_horizon=10)


def _meta(h="abc"):
    return {"hash": h, "model": SMALL.__dict__, "n_nodes": 3, "dt": DT}


def _fresh_model(kind, hidden):
    """Synthetic data, and a 2-layer model of it (3 nodes) with its normaliser."""
    st = synthetic_state()
    norm = fit_normalizer(st["pos"], st["vel"], st["tcp"])
    cfg = ModelConfig(kind=kind, hidden=hidden, layers=2)
    return st, cfg, init_params(cfg, 3, norm, jax.random.PRNGKey(0))


@pytest.mark.parametrize("kind", ["bilstm", "mlp"])
def test_model_shapes_and_rollout(kind):
    st, cfg, params = _fresh_model(kind, 8)
    velocity, step, rollout = make_dynamics(cfg, 3, DT)
    pos, vel, tcp = (jnp.asarray(st[k][:4, 0]) for k in ("pos", "vel", "tcp"))
    assert velocity(params, pos, vel, tcp).shape == (4, 3, 2)
    s1 = step(params, ModelState(pos, vel, tcp), tcp)
    np.testing.assert_allclose(s1.pos, pos + DT * s1.vel, rtol=1e-6, atol=1e-7)
    out = jax.jit(rollout)(params, ModelState(pos, vel, tcp), jnp.asarray(st["tcp"][:4, 1:8]).swapaxes(0, 1))
    assert out.pos.shape == (7, 4, 3, 2) and out.tcp.shape == (7, 4, 8)
    assert np.isfinite(out.pos).all()
    # one state without a batch axis works the same
    assert velocity(params, pos[0], vel[0], tcp[0]).shape == (3, 2)


def test_normaliser_round_trip_and_statistics():
    st = synthetic_state()
    norm = fit_normalizer(st["pos"], st["vel"], st["tcp"])
    x = norm.inputs(st["pos"], st["vel"], st["tcp"])
    flat = np.asarray(x).reshape(-1, 12)
    np.testing.assert_allclose(flat[:, :4].mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(flat[:, :4].std(0), 1, atol=1e-4)
    assert np.allclose(flat[:, 6], 0)  # z is constant: std falls back to 1, value 0
    v = jnp.asarray(st["vel"][:2])
    np.testing.assert_allclose(norm.decode_out(norm.encode_out(v)), v, rtol=1e-5, atol=1e-7)


def test_split_is_by_trajectory():
    tr, va = split_by_trajectory(10, 0.2, 0)  # noqa
    assert len(va) == 2 and len(tr) == 8 and not set(tr) & set(va)
    assert sorted(np.concatenate([tr, va]).tolist()) == list(range(10))


def test_training_learns_and_resumes_bit_identically(tmp_path):
    st = synthetic_state()
    full = train(SMALL, TRAIN, st, DT, tmp_path / "a", tmp_path / "run_a", _meta(), progress=False)
    assert np.isfinite(full["val_loss"]) and full["epochs"] == 3
    hist = [json.loads(line) for line in (tmp_path / "run_a" / "metrics.jsonl").read_text().splitlines()]
    # normalised targets: predicting the mean scores ~1; the model must do much better
    assert hist[-1]["val_loss"] < 0.5 and hist[1]["train_loss"] < hist[0]["train_loss"]
    # an epoch's time beyond its steps, per epoch and summed into train.json
    assert all(h["val_s"] > 0 and h["checkpoint_s"] > 0 for h in hist)
    rest = sum(h["val_s"] + h["checkpoint_s"] for h in hist)
    assert abs(full["val_and_checkpoint_seconds_this_run"] - rest) < 1e-3 + 1e-3 * rest
    # interrupted after one epoch, then the same command again
    one = TrainConfig(**{**TRAIN.__dict__, "epochs": 2})
    train(SMALL, one, st, DT, tmp_path / "b", tmp_path / "run_b", _meta(), progress=False)
    resumed = train(SMALL, TRAIN, st, DT, tmp_path / "b", tmp_path / "run_b2", _meta(), progress=False)
    assert resumed["resumed_from_epoch"] == 1
    # the resumed run's metrics continue the earlier run's history (they held epoch 2 only)
    lines = [json.loads(x) for x in (tmp_path / "run_b2" / "metrics.jsonl").read_text().splitlines()]
    assert [h["epoch"] for h in lines] == [0, 1, 2]
    assert [h["val_loss"] for h in lines] == [h["val_loss"] for h in hist]
    a, b = load_model(tmp_path / "a"), load_model(tmp_path / "b")
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    again = train(SMALL, TRAIN, st, DT, tmp_path / "a", tmp_path / "run_c", _meta(), progress=False)
    assert again["reused"]


def test_diverging_training_stops_at_its_epoch_naming_the_learning_rate(tmp_path):
    """train.lr=1e10 used to end in "best: no checkpoint": now the epoch that goes
    non-finite stops the run, the key named, and nothing of it is saved or marked best."""
    from dlo_jax.config import ConfigError
    from dlo_jax.model.checkpoint import Checkpoints

    st = synthetic_state()
    cfg = TrainConfig(**{**TRAIN.__dict__, "lr": 1e10, "epochs": 2})
    with pytest.raises(ConfigError, match=r"^train\.lr=1e\+?10: training diverged in epoch 0 "):
        train(SMALL, cfg, st, DT, tmp_path / "ck", tmp_path / "run", _meta(), progress=False)
    assert Checkpoints(tmp_path / "ck").latest_epoch() is None


def test_multi_step_loss_trains(tmp_path):
    st = synthetic_state()
    cfg = TrainConfig(**{**TRAIN.__dict__, "rollout_steps": 3, "epochs": 1})
    out = train(SMALL, cfg, st, DT, tmp_path / "k3", tmp_path / "run", _meta(), progress=False)
    assert np.isfinite(out["val_loss"])


def test_bfloat16_training_step_learns_the_same_model_and_keeps_float32_hashes(tmp_path):
    from dlo_jax.stages.model import model_meta
    from dlo_jax.stages.pipeline import parse

    st = synthetic_state()
    out = {}
    for d in ("float32", "bfloat16"):
        cfg = TrainConfig(**{**TRAIN.__dict__, "epochs": 1, "compute_dtype": d})
        out[d] = train(SMALL, cfg, st, DT, tmp_path / d, tmp_path / f"run_{d}", _meta(d),
                       progress=False)["val_loss"]
    # same seed, same data: bf16 round-off moves the loss by far less than it falls
    assert np.isfinite(out["bfloat16"])
    assert abs(out["bfloat16"] - out["float32"]) < 0.02 * out["float32"], out
    # the default is left out of the checkpoint hash, so float32 checkpoints keep theirs
    cfg = parse({})
    meta = model_meta(cfg, "d" * 16, 10, 0.02)
    assert "compute_dtype" not in meta["train"]
    cfg16 = parse({"train": {"compute_dtype": "bfloat16"}})
    meta16 = model_meta(cfg16, "d" * 16, 10, 0.02)
    assert meta16["train"]["compute_dtype"] == "bfloat16" and meta16["hash"] != meta["hash"]


def test_checkpoint_of_another_config_is_not_overwritten(tmp_path):
    st = synthetic_state()
    one = TrainConfig(**{**TRAIN.__dict__, "epochs": 1})
    train(SMALL, one, st, DT, tmp_path / "m", tmp_path / "r", _meta("aaa"), progress=False)
    before = (tmp_path / "m" / "state.json").read_bytes()
    with pytest.raises(CheckpointError, match="another config"):
        train(SMALL, one, st, DT, tmp_path / "m", tmp_path / "r2", _meta("bbb"), progress=False)
    assert (tmp_path / "m" / "state.json").read_bytes() == before


def test_bad_data_is_rejected(tmp_path):
    st = synthetic_state()
    st["vel"][3, 4, 1, 0] = np.nan
    with pytest.raises(ConfigError, match="vel"):
        train(SMALL, TRAIN, st, DT, tmp_path / "x", tmp_path / "r", _meta(), progress=False)
    with pytest.raises(ConfigError, match="n_trajectories"):
        train(SMALL, TRAIN, synthetic_state(n_traj=1), DT, tmp_path / "y", tmp_path / "r", _meta(),
              progress=False)


def test_missing_or_corrupt_checkpoint_names_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="config.json"):
        load_model(tmp_path / "nothing")
    st = synthetic_state()
    one = TrainConfig(**{**TRAIN.__dict__, "epochs": 1})
    train(SMALL, one, st, DT, tmp_path / "m", tmp_path / "r", _meta(), progress=False)
    (tmp_path / "m" / "norm.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_model(tmp_path / "m")


def test_fused_bilstm_layer_equals_flax_bidirectional_lstm():
    """Our fused layer is nn.Bidirectional(RNN(LSTMCell)) x2 with the weights rearranged."""
    import flax.linen as nn

    from dlo_jax.model.networks import FusedBiLSTMLayer

    H, F, B, n = 5, 3, 4, 6
    x = jax.random.normal(jax.random.PRNGKey(0), (B, n, F))
    ours = FusedBiLSTMLayer(H)
    p = ours.init(jax.random.PRNGKey(1), x)["params"]
    ref = nn.Bidirectional(nn.RNN(nn.LSTMCell(H)), nn.RNN(nn.LSTMCell(H)))
    rp = ref.init(jax.random.PRNGKey(2), x)["params"]
    gates = ("i", "f", "g", "o")
    for d, name in enumerate(("forward_rnn", "backward_rnn")):
        cell = rp[name]["cell"]
        for j, gname in enumerate(gates):
            sl = slice(j * H, (j + 1) * H)
            cell["i" + gname]["kernel"] = p["wx"][d][:, sl]
            cell["h" + gname]["kernel"] = p["wh"][d][:, sl]
            cell["h" + gname]["bias"] = p["b"][d][sl] + 0.1 * (j + 1)
        p = jax.tree.map(lambda a: a, p)
        p["b"] = p["b"].at[d].set(jnp.concatenate(
            [p["b"][d][j * H:(j + 1) * H] + 0.1 * (j + 1) for j in range(4)]))
    np.testing.assert_allclose(ours.apply({"params": p}, x), ref.apply({"params": rp}, x),
                               atol=1e-5)


@pytest.mark.parametrize("node_major", [False, True])
def test_hand_written_backward_equals_autodiff(node_major):
    """The biLSTM's custom VJPs (the batch-major layer's and the node-major one's) give
    autodiff's gradients through the batch-major loop (weights and inputs)."""
    from dlo_jax.model.networks import BiLSTM

    x = jax.random.normal(jax.random.PRNGKey(0), (3, 5, 12))
    manual, auto = BiLSTM(6, 2, node_major=node_major), BiLSTM(6, 2, manual_vjp=False)
    p = manual.init(jax.random.PRNGKey(1), x)

    def grads(m):  # a loss that weighs every output differently
        w = jnp.linspace(-1.0, 2.0, 3 * 5 * 2).reshape(3, 5, 2)
        return jax.grad(lambda p, x: jnp.sum(w * jnp.sin(m.apply(p, x))), (0, 1))(p, x)

    g_manual, g_auto = grads(manual), grads(auto)
    assert jax.tree.structure(g_manual) == jax.tree.structure(g_auto)
    for a, b in zip(jax.tree.leaves(g_manual), jax.tree.leaves(g_auto)):
        assert float(jnp.max(jnp.abs(b))) > 0  # the comparison is not of zeros
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("kind", ["bilstm", "mlp"])
def test_bfloat16_compute_is_close_to_float32_and_returns_float32(kind):
    st, cfg, params = _fresh_model(kind, 16)
    pos, vel, tcp = (jnp.asarray(st[k][:8, 5]) for k in ("pos", "vel", "tcp"))
    v32 = make_dynamics(cfg, 3, DT)[0](params, pos, vel, tcp)
    v16 = make_dynamics(cfg, 3, DT, "bfloat16")[0](params, pos, vel, tcp)
    assert v16.dtype == jnp.float32
    # bf16 keeps 8 bits of mantissa: a few parts in a thousand of the output's scale
    scale = float(jnp.max(jnp.abs(v32)))
    assert 0 < float(jnp.max(jnp.abs(v16 - v32))) < 2e-2 * scale
    with pytest.raises(ValueError, match="float16"):
        make_dynamics(cfg, 3, DT, "float16")


def test_node_major_layout_matches_the_training_layout():
    """The controller's inference layout: the same weights give the same velocities, and
    the head, both directions and every layer take part (a 2-layer net, 5 nodes)."""
    from dlo_jax.model.networks import make_network

    cfg = ModelConfig(hidden=8, layers=2)
    x = jax.random.normal(jax.random.PRNGKey(0), (4, 5, 12))
    p = make_network(cfg, 5).init(jax.random.PRNGKey(1), x)
    ref = make_network(cfg, 5).apply(p, x)
    nm = make_network(cfg, 5, node_major=True).apply(p, x)
    assert nm.shape == ref.shape == (4, 5, 2)
    np.testing.assert_allclose(nm, ref, rtol=1e-5, atol=1e-6)
    # direction 1 read at node n-1-t: changing the last node's input moves the first
    # node's output (the backward direction), which a forward-only slip would not
    x2 = x.at[:, -1].add(1.0)
    d = make_network(cfg, 5, node_major=True).apply(p, x2) - nm
    assert float(jnp.max(jnp.abs(d[:, 0]))) > 1e-4
    np.testing.assert_allclose(make_network(cfg, 5, node_major=True).apply(p, x2),
                               make_network(cfg, 5).apply(p, x2), rtol=1e-5, atol=1e-6)


def test_pretrained_export_round_trip_and_corrupt_file(tmp_path):
    from dlo_jax.model.dynamics import LoadedModel
    from dlo_jax.model.pretrained import export, load_pretrained, round_weights

    cfg = ModelConfig(hidden=8, layers=1)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3, 2)).astype(np.float32)
    norm = fit_normalizer(x, x, rng.normal(size=(50, 8)).astype(np.float32))
    params = init_params(cfg, 3, norm, jax.random.PRNGKey(0))
    velocity, step, rollout = make_dynamics(cfg, 3, 0.02)
    meta = {"model": {"kind": "bilstm", "hidden": 8, "layers": 1}, "n_nodes": 3, "dt": 0.02}
    m = LoadedModel(params, cfg, 3, 0.02, step, rollout, velocity, meta)
    for dtype in ("float32", "bfloat16"):
        export(m, {"metrics": {}}, tmp_path, f"m_{dtype}", dtype)
        back = load_pretrained(f"m_{dtype}", tmp_path)
        want = round_weights(params["net"], dtype)
        jax.tree_util.tree_map(lambda a, b: np.testing.assert_array_equal(a, b), back.params["net"], want)
        s = ModelState(jnp.asarray(x[:4]), jnp.asarray(x[:4]), jnp.zeros((4, 8)))
        tol = 0 if dtype == "float32" else 0.05
        np.testing.assert_allclose(back.step(back.params, s, jnp.zeros((4, 8))).pos,
                                   step(params, s, jnp.zeros((4, 8))).pos, atol=tol)
    (tmp_path / "m_float32.npz").write_bytes(b"not a zip")
    with pytest.raises(CheckpointError, match="m_float32"):
        load_pretrained("m_float32", tmp_path)
    with pytest.raises(CheckpointError, match="missing"):
        load_pretrained("nope", tmp_path)


@pytest.mark.timeout(600)
def test_shipped_model_loads_and_predicts_fresh_simulations():
    """The shipped paper biLSTM, one step on 4 fresh trajectories (seed it never saw):
    mean node error below 0.01 cm (its validation figure: 0.0006 cm)."""
    import dataclasses

    import dlo_jax
    from dlo_jax.config import DatasetConfig, SimConfig
    from dlo_jax.data.generate import record
    from dlo_jax.data.representation import model_state
    from dlo_jax.sim import tcp_path
    from dlo_jax.sim.backends import MujocoSimulator

    m = dlo_jax.load_pretrained()
    assert m.cfg == ModelConfig() and m.n_nodes == 10 and m.meta["card"]["device"]
    sim, ds = SimConfig(backend="mujoco"), DatasetConfig(n_trajectories=4, seed=12345)
    ds = dataclasses.replace(ds, duration=1.0)
    wp = tcp_path.sample_waypoints(ds, sim, np.arange(4))
    rec = record(MujocoSimulator(sim, ds).simulate(wp), wp, sim, ds)
    st = model_state(rec["capsule_pos"], rec["tcp_pose"], rec["tcp_vel"], ds.representation, m.dt)
    s = ModelState(*(jnp.asarray(st[k][:, 5:-1]) for k in ("pos", "vel", "tcp")))
    pred = jax.jit(m.step)(m.params, s, jnp.asarray(st["tcp"][:, 6:]))
    err_cm = 100 * np.linalg.norm(np.asarray(pred.pos) - st["pos"][:, 6:], axis=-1).mean()
    print(f"one-step error {err_cm:.5f} cm")
    assert err_cm < 0.01, err_cm


def test_fine_tuning_starts_from_the_source_weights_and_normalisation(tmp_path):
    from dlo_jax.model.train import Trainer, load_init

    st = synthetic_state()
    one = TrainConfig(**{**TRAIN.__dict__, "epochs": 1})
    train(SMALL, one, st, DT, tmp_path / "src", tmp_path / "run_src", _meta(), progress=False)
    src = load_model(tmp_path / "src")
    other = synthetic_state(seed=3)  # other data: a fresh fit would give other statistics
    ft = TrainConfig(**{**one.__dict__, "init_from": str(tmp_path / "src")})
    tr = Trainer(SMALL, ft, other, DT, init=load_init(ft, SMALL, 3, DT))
    net, _ = tr.init()
    for x, y in zip(jax.tree_util.tree_leaves(net), jax.tree_util.tree_leaves(src.params["net"])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(tr.norm.vel_std, src.params["norm"].vel_std)
    fresh = Trainer(SMALL, one, other, DT)
    assert not np.allclose(fresh.norm.vel_std, src.params["norm"].vel_std)
    # fine-tuning on the source's own data lowers its loss from where it was
    out = train(SMALL, TrainConfig(**{**ft.__dict__, "lr": 1e-3}), st, DT, tmp_path / "ft",
                tmp_path / "run_ft", _meta("ft"), progress=False)
    assert out["val_loss"] < json.loads((tmp_path / "run_src" / "metrics.jsonl").read_text()
                                        .splitlines()[-1])["val_loss"]


def test_bad_init_from_names_the_key(tmp_path):
    from dlo_jax.model.train import load_init

    with pytest.raises(ConfigError, match="train.init_from.*config.json"):
        load_init(TrainConfig(init_from=str(tmp_path / "nothing")), SMALL, 3, DT)
    # the shipped model is a 3 x 256 biLSTM of 10 nodes, not this one
    with pytest.raises(ConfigError, match="train.init_from='pretrained'.*10 nodes"):
        load_init(TrainConfig(init_from="pretrained"), SMALL, 3, DT)
    with pytest.raises(ConfigError, match="train.init_from"):
        TrainConfig.from_dict({"init_from": 3})


def test_the_shipped_model_is_chosen_by_dataset_config_and_architecture():
    from pathlib import Path

    import yaml

    from dlo_jax.config import DatasetConfig, SimConfig
    from dlo_jax.data.generate import content_configs
    from dlo_jax.model.pretrained import shipped_for

    conf = Path(__file__).resolve().parents[2] / "dlo_jax" / "conf" / "dataset"
    sim = SimConfig()

    def content(name, **kw):
        d = {**yaml.safe_load((conf / f"{name}.yaml").read_text()), **kw}
        return content_configs(sim, DatasetConfig.from_dict(d, sim))["dataset"]

    assert shipped_for(content("paper"), ModelConfig()) == "bilstm_paper"
    assert shipped_for(content("tracking"), ModelConfig()) == "bilstm_tracking"
    mlp = ModelConfig(**yaml.safe_load((conf.parent / "model" / "mlp.yaml").read_text()))
    # model=mlp's architecture (512 x 3) matches the larger tracking MLP
    assert shipped_for(content("tracking"), mlp) == "mlp_tracking_h512"
    from dlo_jax.model.pretrained import load_pretrained
    assert load_pretrained("mlp_tracking_h512").cfg == mlp
    assert load_pretrained("mlp_tracking").cfg == ModelConfig(kind="mlp", hidden=128, layers=3)
    assert shipped_for(content("tracking"), ModelConfig(kind="mlp", hidden=128, layers=3)) == "mlp_tracking"
    assert shipped_for(content("paper"), mlp) is None
    # by kind alone (what a CPU runs under eval.cpu_model=mlp): the tracking MLP of 128
    # units (its name sorts first), none for the paper data
    assert shipped_for(content("tracking"), None, kind="mlp") == "mlp_tracking"
    assert shipped_for(content("paper"), None, kind="mlp") is None
    assert shipped_for(content("tracking", seed=1), ModelConfig()) is None
    assert shipped_for(content("paper"), SMALL) is None
    # the cable and scene count, the backend does not
    import dataclasses

    from dlo_jax.config import CableConfig

    def sim_of(s):
        return content_configs(s, DatasetConfig.from_dict(
            yaml.safe_load((conf / "tracking.yaml").read_text()), s))["sim"]

    assert shipped_for(content("tracking"), ModelConfig(), sim_content=sim_of(sim)) == \
        "bilstm_tracking"
    assert shipped_for(content("tracking"), ModelConfig(), sim_content=sim_of(
        dataclasses.replace(sim, backend="jax"))) == "bilstm_tracking"
    lab = dataclasses.replace(sim, cable=CableConfig(radius=0.003, damping=0.05))
    assert shipped_for(content("tracking"), ModelConfig(), sim_content=sim_of(lab)) is None
