"""Evaluation: plants (the jax step, C MuJoCo), targets (U-shape, random goals), the camera
and state estimator (observe), batched closed-loop trials, the oracle (the simulator as
MPPI's model), open-loop rollout metrics, reports and videos."""
