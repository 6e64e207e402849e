# Several random waypoints per trajectory: states that do not start straight for control.
name: waypoints
n_trajectories: 10000
seed: 0
duration: 5.0          # [s]
record_every: 20       # steps per sample: 50 Hz
shard_size: 500
protocol: waypoints
n_waypoints: 4
move_time: 1.25        # [s] per segment: 4 segments fill the 5 s
x_range: [0.05, 0.35]  # [m] TCP target box
y_range: [-0.2, 0.2]
z_range: [0.15, 0.15]
psi_range: [-1.0, 1.0] # [rad]
reach_margin: 0.99
max_grip_error: 0.005  # [m] reject beyond
max_speed: 5.0         # [m/s] reject beyond
representation: {n_nodes: 10, stride: 5, offset: 2}
# domain randomization (dataset=randomized, docs/data.md): [low, high] per key, empty = off
randomize: {radius: [], bending_stiffness: [], shear_ratio: [], damping: [], density: [],
            rest_curvature: [], gravity: [], clamp_height: []}
cache_dir: ~/.cache/dlo_jax
