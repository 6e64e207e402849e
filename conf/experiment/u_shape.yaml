# @package _global_
# Closed-loop U-shape control (paper: 93 %, 7.26 s): python -m dlo_jax.main +experiment=u_shape
# Model: trained here on a GPU (cached), the shipped pretrained model on a CPU.
stage: control
defaults:
  - override /eval: u_shape
