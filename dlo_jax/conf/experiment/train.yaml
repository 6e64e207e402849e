# @package _global_
# Train the dynamics model (and generate its dataset if not cached), then evaluate
# open-loop rollouts: python -m dlo_jax.main +experiment=train [dataset=small]
stage: train
