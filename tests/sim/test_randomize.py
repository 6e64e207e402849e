"""Domain randomization: the draws, and a randomized cable simulated as the config that
sets its parameters by hand (C MuJoCo bit for bit; the planar jax step against C)."""
import dataclasses
import math

import numpy as np
import pytest

from dlo_jax import load_dataset
from dlo_jax.config import RANDOMIZE_KEYS, CableConfig, RandomizeConfig, SimConfig
from dlo_jax.data.generate import generate, record
from dlo_jax.sim import tcp_path
from dlo_jax.sim.backends import MujocoSimulator
from dlo_jax.sim.model import capsule_centers, chain
from dlo_jax.sim.planar_jax import JaxPlanarSimulator
from dlo_jax.sim.randomize import draw_params, param_names, trajectory_sims
from tests.conftest import tiny_ds, tiny_sim

PLANAR = RandomizeConfig(radius=(0.001, 0.005), bending_stiffness=(1e-6, 1e-4),
                         damping=(1e-3, 1.0), density=(900.0, 2400.0),
                         rest_curvature=(-6.0, 6.0))
SPATIAL = RandomizeConfig(radius=(0.001, 0.005), bending_stiffness=(1e-6, 1e-4),
                          shear_ratio=(0.25, 0.6), damping=(1e-2, 1.0), density=(900.0, 2400.0),
                          gravity=(0.0, 9.81), clamp_height=(-0.01, 0.02))


def test_draws_lie_in_their_ranges_and_depend_on_seed_and_id_only(tmp_path):
    ds = tiny_ds(tmp_path, randomize=PLANAR)
    ids = np.arange(400)
    p = draw_params(ds, ids)
    assert param_names(ds) == ["radius", "bending_stiffness", "damping", "density",
                               "rest_curvature"] and p.shape == (400, 5)
    for j, k in enumerate(param_names(ds)):
        lo, hi = getattr(PLANAR, k)
        assert lo <= p[:, j].min() and p[:, j].max() <= hi, k
        # log-uniform keys: the median is the geometric mean, uniform ones the mean
        mid = math.sqrt(lo * hi) if RANDOMIZE_KEYS[k][1] else (lo + hi) / 2
        assert abs(np.mean(p[:, j] < mid) - 0.5) < 0.1, k
    np.testing.assert_array_equal(draw_params(ds, [7, 3]), p[[7, 3]])  # keyed by the id
    assert not np.array_equal(draw_params(dataclasses.replace(ds, seed=1), ids), p)
    # randomizing one key more leaves the others' draws; a point range is its value
    more = dataclasses.replace(PLANAR, density=(), damping=(0.5, 0.5))
    q = draw_params(dataclasses.replace(ds, randomize=more), ids)
    np.testing.assert_array_equal(q[:, [0, 1, 3]], p[:, [0, 1, 4]])
    assert (q[:, 2] == 0.5).all()


def _by_hand(sim: SimConfig, row: dict) -> SimConfig:
    """The config a draw stands for, written out (E = EI / (pi r^4 / 4), G = ratio E)."""
    r = row.get("radius", sim.cable.radius)
    E = row["bending_stiffness"] / (math.pi * r**4 / 4.0)
    G = row.get("shear_ratio", sim.cable.shear_modulus / sim.cable.youngs_modulus) * E
    cable = CableConfig(n_capsules=6, length=0.06, radius=r, youngs_modulus=E, shear_modulus=G,
                        damping=row["damping"], density=row["density"],
                        rest_curvature=row.get("rest_curvature", 0.0))
    return SimConfig(model=sim.model, backend="mujoco", cable=cable,
                     gravity=row.get("gravity", 0.0), clamp_height=row.get("clamp_height", 0.0))


@pytest.mark.parametrize("model,rand", [("planar", PLANAR), ("spatial", SPATIAL)])
def test_a_randomized_trajectory_is_the_hand_set_configs_bit_for_bit(model, rand, cache):
    """Generated, stored and loaded (C MuJoCo): each trajectory's capsules are those of
    the config with its drawn parameters set by hand, simulated alone without randomization."""
    sim = tiny_sim(model=model, backend="mujoco")
    ds = tiny_ds(cache, n_trajectories=4, randomize=rand)
    data = load_dataset(generate(sim, ds, progress=False)["dataset_dir"])
    assert data.param_names == param_names(ds)
    np.testing.assert_array_equal(data.params, draw_params(ds, data.traj_id))
    plain = dataclasses.replace(ds, randomize=RandomizeConfig())
    for i, tid in enumerate(data.traj_id):
        hand = _by_hand(sim, dict(zip(data.param_names, map(float, data.params[i]))))
        wp = tcp_path.sample_waypoints(plain, hand, [tid])
        rec = record(MujocoSimulator(hand, plain).simulate(wp), wp, hand, plain)
        np.testing.assert_array_equal(data.capsule_pos[i], rec["capsule_pos"][0])
    # the cables differ: the same paths with sim's own cable move otherwise
    same = MujocoSimulator(sim, plain).simulate(data.waypoints.astype(np.float64))
    own = capsule_centers(same, chain(sim))
    assert np.abs(own - data.capsule_pos).max(axis=(1, 2, 3)).min() > 1e-4


def test_jax_planar_step_equals_c_on_randomized_cables(tmp_path):
    """Per-trajectory cables as vmapped inputs of the jax step, against C MuJoCo with a
    model per trajectory: float32 <= 0.5 mm, float64 <= 1e-3 mm (the stress paths' bounds)."""
    import jax

    sim = tiny_sim()
    ds = tiny_ds(tmp_path, duration=1.0, move_time=0.8, randomize=PLANAR)
    ids = np.arange(4)
    sims = trajectory_sims(sim, ds, draw_params(ds, ids))
    wp = tcp_path.sample_waypoints(ds, sim, ids)
    ch = chain(sim)
    c = capsule_centers(MujocoSimulator(sim, ds).simulate(wp, sims=sims), ch)
    assert np.abs(c - c[:, :1]).max(axis=(1, 2, 3)).min() > 0.01  # each cable really moved
    for x64, tol in ((False, 0.5), (True, 1e-3)):
        with jax.enable_x64(x64):
            q = JaxPlanarSimulator(sim, ds).simulate(wp, sims=sims)
        dev = 1e3 * np.linalg.norm(capsule_centers(q.astype(np.float64), ch) - c, axis=-1).max()
        assert dev < tol, (x64, dev)
