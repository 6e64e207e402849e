"""A model conditioned on the cable's parameters (``model.condition``): its features, its
statistics in the checkpoint, the network's extra inputs in both layouts, training on
per-trajectory values, and the unconditioned path left as it was (tiny, CPU)."""
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import CableConfig, ConfigError, ModelConfig, SimConfig, TrainConfig
from dlo_jax.eval.open_loop import evaluate, rollout_starts
from dlo_jax.model import conditioning
from dlo_jax.model import train as train_mod
from dlo_jax.model.checkpoint import CheckpointError, _norm_from_json, _norm_to_json, read_norm
from dlo_jax.model.dynamics import ModelState, init_params, make_dynamics
from dlo_jax.model.pretrained import PRETRAINED_DIR, load_pretrained
from dlo_jax.model.train import fit_normalizer, load_model, split_by_trajectory, train
from dlo_jax.stages.model import model_meta
from dlo_jax.stages.pipeline import parse
from tests.toys import DT, synthetic_state

NAMES = ("radius", "rest_curvature")
# per trajectory (20 of synthetic_state): radius log-spaced 1..4 mm, curvature -2..2 1/m
COND = np.stack([np.geomspace(1e-3, 4e-3, 20), np.linspace(-2.0, 2.0, 20)], -1)


def _model(kind="mlp", names=NAMES, seed=0, layers=1):
    st = synthetic_state()
    cond = COND[:, :len(names)] if names else None
    norm = fit_normalizer(st["pos"], st["vel"], st["tcp"], cond, names)
    cfg = ModelConfig(kind=kind, hidden=8, layers=layers, condition=names)
    return st, cfg, init_params(cfg, 3, norm, jax.random.PRNGKey(seed))


def test_features_are_the_log_of_log_uniform_keys_standardised_over_trajectories():
    st, _, params = _model()
    norm = params["norm"]
    logr = np.log(COND[:, 0])
    np.testing.assert_allclose(norm.cond_mean, [logr.mean(), 0.0], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(norm.cond_std, [logr.std(), COND[:, 1].std()], rtol=1e-6)
    np.testing.assert_allclose(norm.cond_min, [1e-3, -2.0], rtol=1e-6)
    np.testing.assert_allclose(norm.cond_max, [4e-3, 2.0], rtol=1e-6)
    # the 4 mm, +2 1/m cable: both features at (max - mean) / std, on every node
    c = jnp.asarray([4e-3, 2.0], jnp.float32)
    x = norm.inputs(jnp.asarray(st["pos"][0, :2]), jnp.asarray(st["vel"][0, :2]),
                    jnp.asarray(st["tcp"][0, :2]), conditioning.features(c, NAMES))
    assert x.shape == (2, 3, 12 + 2)
    want = [(math.log(4e-3) - logr.mean()) / logr.std(), 2.0 / COND[:, 1].std()]
    np.testing.assert_allclose(x[..., 12:], np.broadcast_to(want, (2, 3, 2)), rtol=1e-5)
    # a key that never varies (conditioned on an unrandomized dataset): std 1, value 0
    const = conditioning.fit(np.full((5, 1), 0.005), ("radius",))
    assert float(const["cond_std"][0]) == 1.0
    assert float(const["cond_mean"][0]) == pytest.approx(math.log(0.005))


@pytest.mark.parametrize("kind", ["bilstm", "mlp"])
def test_prediction_follows_cond_in_both_layouts(kind):
    st, cfg, params = _model(kind)
    pos, vel, tcp = (jnp.asarray(st[k][:4, 5]) for k in ("pos", "vel", "tcp"))
    velocity = jax.jit(make_dynamics(cfg, 3, DT)[0])
    node_major = jax.jit(make_dynamics(cfg, 3, DT, node_major=True)[0])
    a = jnp.asarray([[2e-3, 0.5]] * 4, jnp.float32)
    b = a.at[2].set(jnp.asarray([3e-3, -1.0]))  # only trajectory 2's cable differs
    va, vb = velocity(params, pos, vel, tcp, a), velocity(params, pos, vel, tcp, b)
    np.testing.assert_array_equal(np.asarray(va)[[0, 1, 3]], np.asarray(vb)[[0, 1, 3]])
    assert np.abs(np.asarray(va[2] - vb[2])).max() > 1e-4
    # the inference layout takes the same inputs and gives the same outputs
    np.testing.assert_allclose(node_major(params, pos, vel, tcp, b), vb, rtol=1e-5, atol=1e-6)
    # a rollout carries cond unchanged; its first step is the velocity above
    rollout = make_dynamics(cfg, 3, DT)[2]
    out = jax.jit(rollout)(params, ModelState(pos, vel, tcp, b),
                           jnp.asarray(st["tcp"][:4, 6:8]).swapaxes(0, 1))
    assert out.cond.shape == (2, 4, 2)
    np.testing.assert_array_equal(out.cond, np.broadcast_to(b, (2, 4, 2)))
    np.testing.assert_allclose(out.vel[0], velocity(params, pos, vel, jnp.asarray(st["tcp"][:4, 6]), b),
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="needs the cable's values"):
        make_dynamics(cfg, 3, DT)[0](params, pos, vel, tcp)


def test_unconditioned_model_ignores_cond_bit_for_bit():
    st, cfg, params = _model(names=())
    assert params["norm"].n_cond == 0 and cfg.condition == ()
    pos, vel, tcp = (jnp.asarray(st[k][:4, 5]) for k in ("pos", "vel", "tcp"))
    _, step, _ = make_dynamics(cfg, 3, DT)
    plain = step(params, ModelState(pos, vel, tcp), tcp)
    told = step(params, ModelState(pos, vel, tcp, jnp.ones((4, 2))), tcp)
    np.testing.assert_array_equal(plain.pos, told.pos)
    assert plain.cond is None
    # the same weights as a model built before cond existed: 12 inputs per node
    assert params["net"]["dense0"]["kernel"].shape == (3 * 12, 8)


def test_norm_json_round_trip_and_refusals():
    _, _, params = _model()
    d = _norm_to_json(params["norm"])
    back = _norm_from_json(json.loads(json.dumps(d)))
    for k in ("cond_mean", "cond_std", "cond_min", "cond_max"):
        np.testing.assert_array_equal(getattr(back, k), getattr(params["norm"], k))
    # an unconditioned model writes what it wrote before (no cond keys) and reads it back
    _, _, plain = _model(names=())
    old = _norm_to_json(plain["norm"])
    assert sorted(old) == sorted(["pos_mean", "pos_std", "vel_mean", "vel_std", "tcp_mean",
                                  "tcp_std", "out_mean", "out_std"])
    assert _norm_from_json(old).n_cond == 0
    bad = [({"cond_std": [1.0, 0.0]}, "<= 0"), ({"cond_mean": [0.0, float("nan")]}, "non-finite"),
           ({"cond_min": [1.0, 5.0]}, "exceeds"), ({"cond_max": [1.0]}, "differ in length")]
    for change, why in bad:
        with pytest.raises(CheckpointError, match=why):
            _norm_from_json({**d, **change})
    with pytest.raises(CheckpointError, match="expected the statistics"):
        _norm_from_json({k: v for k, v in d.items() if k != "cond_max"})


def test_shipped_models_load_unconditioned_and_their_cards_unchanged():
    for card in sorted(PRETRAINED_DIR.glob("*.card.json")):
        name = card.name[:-len(".card.json")]
        m = load_pretrained(name)
        assert m.cfg.condition == () and m.params["norm"].n_cond == 0
        assert _norm_to_json(m.params["norm"]).keys() == json.loads(card.read_text())["norm"].keys()


def test_hashes_of_unconditioned_configs_are_unchanged():
    cfg = parse({})
    meta = model_meta(cfg, "d" * 16, 10, 0.02)
    # what the code before model.condition hashed: the model without the key
    assert meta["model"] == {"kind": "bilstm", "hidden": 256, "layers": 3}
    assert meta["hash"] == "3275380c642eab45"  # model_meta's hash at 557cf2b, before the key
    cond = model_meta(parse({"model": {"condition": list(NAMES)}}), "d" * 16, 10, 0.02)
    assert cond["model"]["condition"] == list(NAMES) and cond["hash"] != meta["hash"]


def test_conditioned_training_checkpoints_resumes_and_reloads(tmp_path):
    st = {**synthetic_state(), "cond": COND}
    cfg = ModelConfig(kind="mlp", hidden=8, layers=1, condition=NAMES)
    meta = {"hash": "c1", "model": {**cfg.__dict__, "condition": list(NAMES)}, "n_nodes": 3,
            "dt": DT}
    t2 = TrainConfig(epochs=2, batch_size=64, lr=1e-2, steps_per_call=16, eval_rollouts=4,
                     eval_horizon=10)
    train(cfg, TrainConfig(**{**t2.__dict__, "epochs": 1}), st, DT, tmp_path / "m",
          tmp_path / "r1", meta, progress=False)
    out = train(cfg, t2, st, DT, tmp_path / "m", tmp_path / "r2", meta, progress=False)
    assert out["resumed_from_epoch"] == 0 and np.isfinite(out["val_loss"])
    m = load_model(tmp_path / "m")
    assert m.cfg.condition == NAMES
    norm = read_norm(tmp_path / "m")
    tr, _ = split_by_trajectory(20, t2.val_fraction, t2.seed)
    np.testing.assert_allclose(norm.cond_min, COND[tr].min(0), rtol=1e-6)
    np.testing.assert_allclose(norm.cond_mean[1], COND[tr, 1].mean(), rtol=1e-5, atol=1e-6)
    pos, vel, tcp = (jnp.asarray(st[k][:2, 5]) for k in ("pos", "vel", "tcp"))
    v = m.velocity(m.params, pos, vel, tcp, jnp.asarray(COND[:2], jnp.float32))
    assert v.shape == (2, 3, 2) and np.isfinite(v).all()
    # a conditioned model without the values is refused before any step
    with pytest.raises(ConfigError, match=r"^model\.condition="):
        train(cfg, t2, synthetic_state(), DT, tmp_path / "m2", tmp_path / "r3",
              {**meta, "hash": "c2"}, progress=False)


def test_cable_cond_and_out_of_range_warnings():

    _, _, params = _model()
    sim = SimConfig(cable=CableConfig(radius=0.003, rest_curvature=2.5))
    c = conditioning.cable_cond(NAMES, sim)
    np.testing.assert_allclose(c, [0.003, 2.5], rtol=1e-6)
    assert conditioning.cable_cond((), sim) is None
    w = conditioning.out_of_range(params["norm"], NAMES, np.asarray(c))
    assert len(w) == 1 and "rest_curvature=2.5" in w[0] and "[-2, 2]" in w[0]
    assert conditioning.out_of_range(params["norm"], NAMES, np.asarray([0.004, 2.0])) == []


def _told_its_cable():
    """Data whose every velocity is its trajectory's radius, and a spy velocity model that
    predicts the radius it is told: the loss is 0 (to round-off) only when each sample is
    told its own trajectory's cable."""
    st = dict(synthetic_state())
    st["cond"] = COND[:, :1]
    st["vel"] = np.broadcast_to(COND[:, None, None, :1], st["vel"].shape).astype(np.float32)

    def velocity(params, pos, vel, tcp, cond=None):
        return jnp.broadcast_to(cond[..., None, :1], pos.shape)

    def rollout(params, s0, tcp_traj):  # [H, R, ...]: the told radius at every step
        v = jnp.broadcast_to(s0.cond[None, :, None, :1], (tcp_traj.shape[0],) + s0.pos.shape)
        return ModelState(v, v, tcp_traj, s0.cond)

    return st, velocity, rollout


def test_each_training_and_validation_sample_is_told_its_own_trajectorys_cable(monkeypatch):
    st, velocity, _ = _told_its_cable()
    monkeypatch.setattr(train_mod, "make_dynamics", lambda *a, **k: (velocity, None, None))
    tr = train_mod.Trainer(ModelConfig(kind="mlp", hidden=4, layers=1, condition=NAMES[:1]),
                           TrainConfig(batch_size=16, steps_per_call=8), st, DT)
    carry, losses = tr._chunk(tr.init(), tr.epoch_batches(0)[:8])
    # float32 round-off of the normalisation only (the loss is of normalised velocities)
    assert float(jnp.max(losses)) < 1e-10
    assert tr.val_loss(carry[0]) < 1e-10
    # the same data told another trajectory's cable is not a zero loss
    st["cond"] = np.roll(COND[:, :1], 1, 0)
    tr = train_mod.Trainer(ModelConfig(kind="mlp", hidden=4, layers=1, condition=NAMES[:1]),
                           TrainConfig(batch_size=16, steps_per_call=8), st, DT)
    assert float(jnp.min(tr._chunk(tr.init(), tr.epoch_batches(0)[:8])[1])) > 1e-3


def test_each_open_loop_rollout_is_told_its_own_trajectorys_cable():
    st, _, rollout = _told_its_cable()
    _, traces = evaluate({}, rollout, st, n_rollouts=12, horizon=5, seed=0)
    ii, _ = rollout_starts(20, st["pos"].shape[1], 12, 5, 0)
    np.testing.assert_array_equal(traces["pos_pred"],
                                  np.broadcast_to(COND[ii, None, None, :1],
                                                  traces["pos_pred"].shape).astype(np.float32))


def test_fit_refuses_a_log_key_at_or_below_zero():
    with pytest.raises(ValueError, match="damping"):  # its log would be -inf
        conditioning.fit(np.zeros((3, 1)), ("damping",))
