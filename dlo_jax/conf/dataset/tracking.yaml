# Closed-loop-like data: random TCP targets, each held for move_time, followed through the
# controller's tracking law (speed-limited, abrupt turns), as MPPI moves the TCP.
name: tracking
n_trajectories: 10000
seed: 0
duration: 5.0          # [s]
record_every: 20       # steps per sample: 50 Hz
shard_size: 500
protocol: tracking
n_waypoints: 12
move_time: 0.4         # [s] each commanded target is held this long (two 0.2 s control steps)
x_range: [0.05, 0.35]  # [m] TCP target box
y_range: [-0.2, 0.2]
z_range: [0.15, 0.15]
psi_range: [-1.0, 1.0] # [rad]
track_time_constant: 0.1      # [s]   = controller.time_constant
track_max_speed: 0.4          # [m/s] = controller.max_speed
track_max_angular_speed: 1.5  # [rad/s] = controller.max_angular_speed
reach_margin: 0.99
max_grip_error: 0.005  # [m] reject beyond
max_speed: 5.0         # [m/s] reject beyond
representation: {n_nodes: 10, stride: 5, offset: 2}
# domain randomization (dataset=randomized, docs/data.md): [low, high] per key, empty = off
randomize: {radius: [], bending_stiffness: [], shear_ratio: [], damping: [], density: [],
            rest_curvature: [], gravity: [], clamp_height: []}
cache_dir: ~/.cache/dlo_jax
