"""The simulator itself as MPPI's model: an upper bound for the learned one.

``make_oracle(plant)`` returns ``(step, observe)`` in the shape ``make_mppi`` and
``closed_loop.make_jax_batch`` take: the controller then predicts with the exact planar
dynamics (``JaxPlant``), so a failure with the oracle is the controller's (cost, noise,
horizon), not the learned model's. It costs a physics step per millisecond of horizon,
which is cheap on a CPU for the planar cable, unlike the biLSTM.
"""
from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from dlo_jax.env.plant import JaxPlant, PlantState


@struct.dataclass
class OracleState:
    """The plant's full state under the model's field names (``pos`` TCP-relative)."""

    pos: object  # [n, 2]
    vel: object  # [n, 2]
    tcp: object  # [8]
    theta: object  # [m]
    omega: object  # [m]


def make_oracle(plant: JaxPlant):
    def observe(ps: PlantState) -> OracleState:
        return OracleState(ps.rel, ps.vel, ps.tcp, ps.theta, ps.omega)

    def step(_net, s: OracleState, tcp_next) -> OracleState:
        ps = plant.advance(PlantState(s.theta, s.omega, s.tcp, s.pos, s.vel, jnp.asarray(True)),
                           tcp_next)
        return observe(ps)

    return step, observe
