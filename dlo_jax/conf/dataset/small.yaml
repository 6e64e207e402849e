# @package _global_
# CPU-sized setup: 64 paper-protocol trajectories, and with them a CPU-sized model and
# training (a 2-layer biLSTM of 64 units, 5 epochs), so +experiment=train dataset=small
# finishes in about a minute on 2 cores. Any key can still be overridden as usual.
dataset:
  name: small
  n_trajectories: 64
  seed: 0
  duration: 5.0          # [s]
  record_every: 20       # steps per sample: 50 Hz
  shard_size: 16
  protocol: target
  n_waypoints: 1
  move_time: 2.0         # [s] per minimum-jerk segment
  x_range: [0.05, 0.35]  # [m] TCP target box
  y_range: [-0.2, 0.2]
  z_range: [0.15, 0.15]
  psi_range: [-1.0, 1.0] # [rad]
  reach_margin: 0.99
  max_grip_error: 0.005  # [m] reject beyond
  max_speed: 5.0         # [m/s] reject beyond
  representation: {n_nodes: 10, stride: 5, offset: 2}
  cache_dir: ~/.cache/dlo_jax
model:
  hidden: 64
  layers: 2
train:
  epochs: 5
  batch_size: 256
  lr: 1.0e-3
  eval_rollouts: 20
