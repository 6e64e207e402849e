# @package _global_
# Closed-loop U-shape control (paper: 93 %, 7.26 s): python -m dlo_jax.main +experiment=u_shape
# Model: the paper biLSTM fine-tuned on the tracking dataset (closed-loop-like TCP motion,
# which the paper-data model predicts badly: benchmarks/RESULTS.md): trained here on a GPU
# (10 epochs from the shipped paper model, cached), the shipped bilstm_tracking (the same
# config) on a CPU.
# Controller: controller=hold, the paper's sampler with a hold mode and the quasi-static
# outer loop (it reaches the U and keeps it); controller=paper_sim is the paper's own.
stage: control
defaults:
  - override /eval: u_shape
  - override /dataset: tracking
  - override /controller: hold
train:
  init_from: pretrained
  epochs: 10
