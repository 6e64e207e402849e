# Domain randomization (docs/data.md, "Domain randomization"): the paper's protocol, each
# trajectory with its own cable drawn from ranges that hold the three cable presets
# (sim/cable=paper, lab_cable, lab_wire; docs/cables.md) with a margin. For the planar
# model (the default sim); the platform scene (spatial, gravity, raised clamp) is the
# override line in docs/data.md.
name: randomized
n_trajectories: 10000
seed: 0
duration: 5.0          # [s]
record_every: 20       # steps per sample: 50 Hz
shard_size: 500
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
randomize:
  radius: [0.0007, 0.0055]            # [m], log-uniform; presets 0.75, 3, 5 mm
  bending_stiffness: [3.0e-5, 2.5e-3] # [N m^2] EI, log-uniform; presets 3.7e-5, 1.27e-3, 1.96e-3
  shear_ratio: []                     # spatial only (twist)
  damping: [1.5e-4, 1.2]              # [Nms/rad], log-uniform; presets 1.9e-4, 6.4e-3, 1.0
  density: [900.0, 2400.0]            # [kg/m^3], log-uniform; presets 1000, 1260, 2260
  rest_curvature: [-6.0, 6.0]         # [1/m], uniform; presets 0 and 5 (the wire's pre-bend)
  gravity: []                         # spatial only
  clamp_height: []                    # spatial only
cache_dir: ~/.cache/dlo_jax
