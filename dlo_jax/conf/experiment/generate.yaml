# @package _global_
# Generate a dataset: python -m dlo_jax.main +experiment=generate [dataset=small]
stage: generate
