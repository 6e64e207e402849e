"""Closed-loop trials in 3D: the C plant with the spatial cable, and the batched jax loop
with a 3D plant (the spatial jax plant itself: tests/eval/test_plant.py)."""
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from dlo_jax.config import ControllerConfig
from dlo_jax.control.mppi import make_mppi
from dlo_jax.eval import closed_loop
from dlo_jax.eval.plant import MujocoPlant
from dlo_jax.model.dynamics import ModelState
from tests.eval.test_plant import DT, REP, SIM

SHIFT = np.array([0.004, -0.003, 0.008])  # the target: the start nodes moved, z most
CTRL = ControllerConfig(n_samples=32, horizon=3, dt=0.04, noise_window=6, r=(0.0,),
                        noise_std=(0.01, 0.01, 0.01, 0.0), temperature_mode="adaptive",
                        warm_start="hold", x_bounds=(0.0, 0.04), y_bounds=(-0.02, 0.02),
                        z_bounds=(0.14, 0.17))


def _rigid(params, s, tcp_next):  # nodes rigid to the TCP: an optimum known by hand
    return ModelState(s.pos, jnp.zeros_like(s.vel), tcp_next)


def _mppi():
    CTRL.check_against_sim(SIM)
    cx, cz = SIM.clamp_vertex
    return make_mppi(CTRL, _rigid, {}, 2, DT, SIM.tcp_height, (cx, 0.0), SIM.reach, dim=3,
                     clamp_z=cz)


def test_3d_trials_on_the_c_plant():
    cp = MujocoPlant(SIM, REP, DT)
    start = cp.absolute_nodes(cp.init(1))[0]
    targets = np.stack([start + SHIFT] * 2).astype(np.float32)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    tc = closed_loop.run_mujoco_batch(cp, _mppi(), CTRL, DT, 8, {}, keys, targets)
    # errors in xyz: at t = 0 every node is |SHIFT| off, the 3D distance
    np.testing.assert_allclose(tc["err"][:, 0], np.linalg.norm(SHIFT), rtol=1e-5)
    assert tc["ok"].all() and tc["final_nodes"].shape == (2, 2, 3)
    a = tc["action"][..., 2]
    assert (a >= 0.14 - 1e-7).all() and (a <= 0.17 + 1e-7).all()
    # the controller lifts the TCP (the target is mostly up); the real cable lags what
    # the rigid model predicts, so the TCP goes beyond SHIFT while the error falls
    assert (tc["tcp"][:, -1, 2] - SIM.tcp_height > SHIFT[2]).all()
    assert (tc["err"][:, -1].mean(-1) < tc["err"][:, 0].mean(-1)).all()
    # success is judged on the 3D error: the start, |SHIFT| off in 3D but only
    # |SHIFT_xy| = 5 mm in xy, is no success at 0.6 |SHIFT| = 5.7 mm
    tol = 0.6 * np.linalg.norm(SHIFT)
    assert np.linalg.norm(SHIFT[:2]) < tol
    per = closed_loop.summarize(tc, CTRL.dt, tol)["per_trial"]
    assert not (per["success"] & (per["time_s"] == 0)).any()


@struct.dataclass
class _State:
    theta: jnp.ndarray
    tcp: jnp.ndarray
    rel: jnp.ndarray
    vel: jnp.ndarray
    ok: jnp.ndarray


class _RigidPlant:
    """A 3D plant whose nodes move rigidly with the TCP: the loop's plumbing by hand."""

    dim = 3

    def init(self):
        tcp = jnp.zeros((8,), jnp.float32).at[2].set(SIM.tcp_height)
        rel = jnp.asarray([[0.01, 0.0, 0.002], [0.03, 0.0, 0.006]], jnp.float32)
        return _State(jnp.zeros(1), tcp, rel, jnp.zeros_like(rel), jnp.asarray(True))

    def advance(self, ps, tcp_new):
        return ps.replace(tcp=tcp_new)

    def absolute_nodes(self, ps):
        return ps.rel + ps.tcp[None, :3]


def test_the_batched_loop_moves_z_for_a_3d_plant():
    """The jax loop with a 3D plant: the tracking law moves z (the plant's dim), errors
    are xyz; the rigid plant is the model, so the optimum TCP is the start + SHIFT."""
    plant = _RigidPlant()
    start = np.asarray(plant.absolute_nodes(plant.init()))
    targets = jnp.asarray(np.stack([start + SHIFT] * 2), jnp.float32)
    tr = closed_loop.make_jax_batch(plant, _mppi(), CTRL, DT, 25)(
        {}, jax.random.split(jax.random.PRNGKey(0), 2), targets)
    np.testing.assert_allclose(tr["err"][:, 0], np.linalg.norm(SHIFT), rtol=1e-5)
    # MPPI's own jitter (sigma 1 cm, K 32) stays: within 2.5 mm of the optimum, z risen
    np.testing.assert_allclose(tr["tcp"][:, -1, :3], [[0.0, 0.0, SIM.tcp_height] + SHIFT] * 2,
                               atol=2.5e-3)
    assert (tr["tcp"][:, -1, 2] - SIM.tcp_height > 0.5 * SHIFT[2]).all()
    assert (tr["err"][:, -1] < 2.5e-3).all()
