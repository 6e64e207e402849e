# @package _global_
# The paper's 3D lab scenario (paper: 50 %, 28.3 s): the 6 mm lab cable clamped on a 7 cm platform, sagging under gravity, seen through 9 markers at 40 fps, 90 s per trial
# python -m dlo_jax.main +experiment=lab_3d_platform [controller=tuned ...]
# Spatial model (3D nodes, the TCP's z an action in controller.z_bounds), docs/control_3d.md.
# Controller: hold_spatial, controller=hold without the parts that need the planar
# equilibrium pose search (control/equilibrium.py), z explored, the TCP at most 0.25 m/s
# (paper_exp, the paper's, reached none of 25 trials: benchmarks/RESULTS.md).
# Its own model: on a GPU a spatial tracking dataset (TCP targets in a box with z) generated
# and a biLSTM trained here from scratch, >= 100 trials; on a CPU the shipped MLP of this
# dataset (mlp_lab_3d_platform, trained on an H200 on it) and eval.n_trials_cpu trials.
stage: control
defaults:
  - override /sim/cable: lab_cable
  - override /controller: hold_spatial
  - override /eval: u_shape
  - override /dataset: tracking
sim:
  model: spatial
  gravity: 9.81
  clamp_height: 0.07
  # the 2 ms weld diverged (C MuJoCo, so the jax step too) when the TCP pushed the
  # straight, raised lab cable along its axis (a pure +x move, as MPPI's first action can
  # be); 4 ms held on every such push tried (docs/control_3d.md)
  grip_solref: [0.004, 1.0]
dataset:
  name: lab_3d_platform
  # [m] TCP targets: 2 cm below the start height up to the platform's; x from 7 cm, so that
  # the box's far corners stay within the reach of the raised clamp
  x_range: [0.07, 0.35]
  z_range: [0.13, 0.22]
controller:
  z_bounds: [0.13, 0.22]
eval:
  scenario: lab_3d_platform # lab_table.md beside control.json: this run against the paper's 50 %, 28.3 s
  n_trials: 100
  max_time: 90.0            # [s] the paper's lab time limit
  model: auto               # GPU: train its biLSTM; CPU: the shipped mlp_lab_3d_platform
  u_shape_pose: [0.3, 0.0, 0.17, 1.0]   # (x, y, z, psi): its settled sag is the 3D target
  observation:
    kind: markers
    n_markers: 9
    fps: 40.0
train:
  init_from: null
  epochs: 30
