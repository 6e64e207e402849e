"""Evaluation: the driver (a task's trials on either kind of plant), batched closed-loop
trials (closed_loop), the camera and state estimator (observe), open-loop rollout metrics
(open_loop), reports and videos. The plants, targets and the oracle: ``dlo_jax.env``."""
