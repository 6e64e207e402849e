# @package _global_
# Closed-loop control to 1000 random reachable goals (paper: 20.5 %, 13.3 s).
# Model as in u_shape: the paper biLSTM fine-tuned on the tracking dataset; the goals are
# final shapes of paper-protocol trajectories whatever the training data. Controller as in
# u_shape: controller=hold (controller=paper_sim: the paper's).
stage: control
defaults:
  - override /eval: random_goals
  - override /dataset: tracking
  - override /controller: hold
train:
  init_from: pretrained
  epochs: 10
