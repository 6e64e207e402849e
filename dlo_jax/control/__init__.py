"""The controller: colored noise and MPPI over a learned model (the TCP law it predicts with is ``dlo_jax.sim.tracking``)."""
