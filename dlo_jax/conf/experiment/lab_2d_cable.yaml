# @package _global_
# The paper's lab scenario 1, the 6 mm cable in 2D seen through 9 markers (paper: 85 %, 15.7 s): python -m dlo_jax.main +experiment=lab_2d_cable
# Cable sim/cable=lab_cable (docs/cables.md); the paper's experiment preset is
# controller=paper_exp (K 200, H 8, dt 0.02); this runs the project's controller=hold_lab (it
# keeps the shape it reaches: docs/mppi.md), controller=paper_exp gives the paper's; 9
# markers at 40 fps through the state estimator (docs/observation.md); the lab's 90 s.
# controller=hold_lab is hold with its plan library offered to the approach within 5 cm:
# the lab cable swings through the U at speed, and a crossing on the way is not an
# arrival (conf/controller/hold_lab.yaml).
# Model: the paper biLSTM fine-tuned 10 epochs on this cable's own tracking dataset
# (trained and cached here on a GPU). CPU overrides: docs/lab_scenarios.md.
stage: control
defaults:
  - override /sim/cable: lab_cable
  - override /controller: hold_lab
  - override /eval: u_shape
  - override /dataset: tracking
dataset:
  name: tracking_lab_cable
train:
  init_from: pretrained
  epochs: 10
eval:
  scenario: lab_2d_cable
  n_trials: 100
  max_time: 90.0
  observation:
    kind: markers
