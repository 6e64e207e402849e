"""Open-loop metrics: hand-computed errors and a perfect model's zero rollout error."""

import jax.numpy as jnp
import numpy as np

from dlo_jax.eval.open_loop import errors, evaluate
from dlo_jax.model.dynamics import ModelState
from tests.toys import synthetic_state


def test_metrics_on_hand_computed_values():
    pt = np.zeros((2, 3, 4, 2))
    pp = pt.copy()
    pp[..., 0] = 0.03  # every node 3 cm off
    vt = np.ones((2, 3, 4, 2))
    vp = vt * 1.5  # 50 % velocity error
    e_shape, e_vel = errors(pt, pp, vt, vp)
    np.testing.assert_allclose(e_shape, [3.0, 3.0, 3.0])
    np.testing.assert_allclose(e_vel, [50.0, 50.0, 50.0])


def test_perfect_model_has_zero_rollout_error():
    st = synthetic_state()

    def rollout(params, s0, tcp):  # replays the truth: the metrics must be zero
        return params

    from dlo_jax.eval import open_loop as ev

    N, T = st["pos"].shape[:2]
    ii, t0 = ev.rollout_starts(N, T, 5, 10, 0)
    idx = t0[:, None] + np.arange(1, 11)[None]
    truth = ModelState(jnp.asarray(st["pos"][ii[:, None], idx].swapaxes(0, 1)),
                       jnp.asarray(st["vel"][ii[:, None], idx].swapaxes(0, 1)),
                       jnp.asarray(st["tcp"][ii[:, None], idx].swapaxes(0, 1)))
    m, _ = evaluate(truth, rollout, st, 5, 10, 0)
    assert m["e_shape_cm"]["1"] == 0.0 and m["e_vel_pct"]["10"] == 0.0
