# @package _global_
# Train a CPU-sized model on the small dataset (C MuJoCo):
# python -m dlo_jax.main +experiment=train_cpu
defaults:
  - override /dataset: small
stage: train
sim:
  backend: mujoco
model:
  hidden: 64
  layers: 2
train:
  epochs: 5
  batch_size: 256
  lr: 1.0e-3
  eval_rollouts: 20
