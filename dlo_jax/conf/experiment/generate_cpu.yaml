# @package _global_
# Small dataset with C MuJoCo, for a CPU machine: python -m dlo_jax.main +experiment=generate_cpu
defaults:
  - override /dataset: small
stage: generate
sim:
  backend: mujoco
