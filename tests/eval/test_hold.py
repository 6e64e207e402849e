"""Arrive and hold on the real cable (the jax plant, the U target of the project): the
`hold` preset keeps the U it starts in, with a bounded motion of the commanded TCP, where
the paper's `paper_sim` drives the cable out of it; with the simulator itself as the
model (slow) it also reaches the U from the straight start and holds it."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dlo_jax.config import DatasetConfig, EvalConfig, SimConfig, controller_preset
from dlo_jax.control.mppi import make_mppi
from dlo_jax.env.scene import Scene
from dlo_jax.eval import closed_loop
from dlo_jax.env import targets
from dlo_jax.env.oracle import make_oracle
from dlo_jax.env.plant import JaxPlant
from dlo_jax.model.dynamics import inference_step
from dlo_jax.model.pretrained import load_pretrained

SIM, DS, EV = SimConfig(), DatasetConfig(), EvalConfig()
DT = DS.record_every * SIM.timestep
TOL = EV.success_tol


@pytest.fixture(scope="module")
def u_target():
    return targets.u_shape_equilibrium(SIM, EV, DS.representation)


@pytest.fixture(scope="module")
def mlp():
    return load_pretrained("mlp_tracking")


def _run(preset, step, params, plant, target, n_trials, seconds, observe=None, pose_model=None):
    cfg = controller_preset(preset)
    mppi = make_mppi(cfg, step, params, Scene.from_config(SIM, DS), pose_model=pose_model)
    run = closed_loop.make_jax_batch(plant, mppi, cfg, DT, int(round(seconds / cfg.dt)), observe)
    keys = jax.random.split(jax.random.PRNGKey(0), n_trials)
    tr = run(params, keys, jnp.asarray(np.repeat(target.nodes, n_trials, 0)))
    return cfg, tr


def test_hold_keeps_the_u_it_starts_in_where_the_paper_preset_leaves_it(u_target, mlp):
    """Started at rest in the U (the TCP on its pose), 10 s with mlp_tracking as the
    model: every node stays within the 2 cm tolerance at every check with `hold`, and the
    commanded TCP moves at most 1 cm / 0.06 rad a control step while it does (4 sigma of
    hold mode's samples, half the tolerance); `paper_sim`
    (sigma 0.5 m) takes the cable out of the tolerance."""
    plant = JaxPlant(SIM, DS.representation, DT, (u_target.qpos, u_target.pose[0]))
    step = inference_step(mlp, "float32")
    cfg, tr = _run("hold", step, mlp.params, plant, u_target, 4, 10.0)
    err = tr["err"].max(-1)  # [B, T + 1]
    assert err.max() <= TOL, err.max(1)
    du = np.abs(np.diff(tr["action"], axis=1))  # [B, T - 1, 4]
    assert du[..., :2].max() <= 0.01 and du[..., 3].max() <= 0.06, du.max((0, 1))
    _, tr0 = _run("paper_sim", step, mlp.params, plant, u_target, 4, 10.0)
    assert tr0["err"].max(-1).max() > TOL


@pytest.mark.slow
def test_hold_with_the_simulator_as_model_keeps_and_reaches_the_u(u_target, mlp):
    """The oracle (the plant's own step as MPPI's model; the equilibrium pose from
    mlp_tracking's equilibrium condition): 4 trials started in the U stay within the
    tolerance for 10 s, and 4 trials from the straight start reach it and hold it."""
    pose_model = (inference_step(mlp, "float32"), mlp.params)
    for start, seconds in (((u_target.qpos, u_target.pose[0]), 10.0), (None, 20.0)):
        plant = JaxPlant(SIM, DS.representation, DT, start)
        step, observe = make_oracle(plant)
        cfg, tr = _run("hold", step, jnp.zeros(()), plant, u_target, 4, seconds, observe,
                       pose_model)
        s = closed_loop.summarize(tr, cfg.dt, TOL)
        assert s["n_held_success"] == 4, (start is None, s["per_trial"]["end_max_err_m"])
