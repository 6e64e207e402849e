# @package _global_
# The paper's lab scenario 3, the pre-bent 1.5 mm wire in 2D seen without markers (paper: 60 %, 25.4 s): python -m dlo_jax.main +experiment=lab_wire
# Wire sim/cable=lab_wire (docs/cables.md: pre-bend radius 0.2 m); the paper's experiment
# preset is controller=paper_exp; this runs the project's controller=hold (it keeps the shape
# it reaches: docs/mppi.md), controller=paper_exp gives the paper's; markerless (a
# FastDLO-like detection resampled to 9 virtual markers, docs/observation.md); 90 s.
# Model: the paper biLSTM fine-tuned 10 epochs on the wire's own tracking dataset
# (trained and cached here on a GPU). CPU overrides: docs/lab_scenarios.md.
stage: control
defaults:
  - override /sim/cable: lab_wire
  - override /controller: hold
  - override /eval: u_shape
  - override /dataset: tracking
dataset:
  name: tracking_lab_wire
train:
  init_from: pretrained
  epochs: 10
eval:
  scenario: lab_wire
  n_trials: 100
  max_time: 90.0
  observation:
    kind: markerless
