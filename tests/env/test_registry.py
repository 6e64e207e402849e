"""The environment layer: the scene derived once, the one plant dispatch, tasks from config
objects, and docs/env.md's trial run as written."""
import re

import numpy as np
import pytest

import dlo_jax.env as E
from dlo_jax.config import (CableConfig, ConfigError, ControllerConfig, DatasetConfig,
                            EvalConfig, RepresentationConfig, SimConfig)
from dlo_jax.env import targets
from dlo_jax.env.plant import (ArmMujocoPlant, JaxArmPlant, JaxPlant, MujocoPlant,
                               SpatialJaxPlant)
from tests.conftest import ROOT

REP = RepresentationConfig(n_nodes=2, stride=2, offset=1)
TINY = CableConfig(n_capsules=6, length=0.06, damping=0.01)


def test_the_scene_is_the_cells_geometry():
    sim, ds = SimConfig(), DatasetConfig()
    s = E.Scene.from_config(sim, ds)
    seg = 0.5 / 50  # the paper cable: 50 capsules over 0.5 m
    assert s.dim == 2 and s.n_nodes == 10 and s.sample_dt == pytest.approx(0.02)
    assert s.clamp_xy == pytest.approx((48.5 * seg, 0.0)) and s.clamp_z is None
    assert s.reach == pytest.approx(0.99 * 48.5 * seg)  # the straight cable, x reach_margin
    assert s.grip_arc == pytest.approx(ds.representation.offset * seg)
    lo, hi = s.action_box(ControllerConfig(z_bounds=(0.1, 0.2)))
    assert lo[2] == hi[2] == sim.tcp_height  # planar: z never moves, whatever z_bounds say
    # spatial with a raised clamp: xyz nodes, the ball around the vertex, z inside z_bounds
    sim3 = SimConfig(model="spatial", gravity=9.81, clamp_height=0.01, cable=TINY)
    s3 = E.Scene.from_config(sim3, DatasetConfig(representation=REP))
    # the straight cable rises 0.01 m over the 5 segments to the clamped capsule's centre;
    # its inner vertex lies 4.5 segments along it
    sin = 0.01 / 0.05
    assert s3.dim == 3 and s3.clamp_z == pytest.approx(sim3.tcp_height + 0.045 * sin)
    assert s3.clamp_xy == pytest.approx((0.045 * (1 - sin**2) ** 0.5, 0.0))
    assert s3.reach == pytest.approx(0.99 * 4.5 * 0.01)
    lo, hi = s3.action_box(ControllerConfig(z_bounds=(0.1, 0.2)))
    assert (lo[2], hi[2]) == (0.1, 0.2)
    with pytest.raises(ValueError, match="clamp_z"):
        E.Scene(2, 0.02, 0.15, dim=3)


@pytest.mark.parametrize("kw, cls", [
    ({"backend": "jax"}, JaxPlant),
    ({"backend": "mujoco"}, MujocoPlant),
    ({"backend": "mjx"}, MujocoPlant),  # MJX generates data; trials run on C MuJoCo
    ({"backend": "jax", "model": "spatial", "gravity": 9.81}, SpatialJaxPlant),
    ({"backend": "mujoco", "model": "spatial", "gravity": 9.81}, MujocoPlant),
    ({"backend": "jax", "robot": "panda", "integrator": "implicitfast"}, JaxArmPlant),
    ({"backend": "mujoco", "robot": "panda", "integrator": "implicitfast"}, ArmMujocoPlant),
])
def test_one_dispatch_picks_every_plant(kw, cls):
    p = E.make_plant(SimConfig(cable=TINY, **kw), REP, 0.02)
    assert type(p) is cls
    assert p.kind == ("jax" if cls in (JaxPlant, SpatialJaxPlant, JaxArmPlant) else "mujoco")


def test_a_start_state_is_refused_where_no_plant_takes_one():
    sim = SimConfig(cable=TINY, backend="jax", robot="panda", integrator="implicitfast")
    with pytest.raises(ConfigError, match="sim.robot=panda"):
        E.make_plant(sim, REP, 0.02, start=(np.zeros(6), np.zeros(4)))


def test_make_builds_the_task_the_stage_runs():
    env = E.make("u_shape", 3, sim=SimConfig(backend="jax"))
    u = targets.u_shape_equilibrium(SimConfig(), EvalConfig(), DatasetConfig().representation)
    assert env.task.targets.shape == (3, 10, 2)
    np.testing.assert_array_equal(env.task.targets, np.repeat(u.nodes, 3, 0))
    np.testing.assert_array_equal(env.task.target_poses[0], u.pose[0])
    assert env.task.start is None and env.task.info["u_target"] == u.info()
    assert (env.task.success_tol, env.task.max_time, env.task.hold_s) == (0.02, 30.0, 10.0)
    assert type(env.plant) is JaxPlant and env.scene.n_nodes == 10


def test_make_refuses_bad_input_first():
    with pytest.raises(ConfigError, match="'nope'"):
        E.make("nope")
    for n in (0, 1.5, True):
        with pytest.raises(ConfigError, match="n_trials"):
            E.make("u_shape", n)
    with pytest.raises(ConfigError, match="eval.success_tol"):
        E.make("u_shape", eval=EvalConfig(success_tol=-1.0))


def test_the_docs_trial_runs_as_written(capsys):
    text = (ROOT / "docs" / "env.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) == 1
    exec(compile(blocks[0], "docs/env.md", "exec"), {})
    out = capsys.readouterr().out
    m = re.search(r"(\d)/2 reached, (\d)/2 held", out)
    assert m, out
    assert int(m.group(2)) <= int(m.group(1)) <= 2
