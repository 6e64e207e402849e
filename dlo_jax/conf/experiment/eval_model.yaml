# @package _global_
# Evaluate a trained model's open-loop rollouts on held-out trajectories:
# python -m dlo_jax.main +experiment=eval_model [checkpoint=PATH]
stage: eval_model
