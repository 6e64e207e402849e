# The paper's protocol (section 3.1): 10,000 trajectories of 5 s, straight start, one
# random TCP target reached along a minimum-jerk path in move_time, then held.
name: paper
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
# protocol=tracking's TCP law (dataset=tracking: = the controller's); unused here
track_time_constant: 0.1      # [s]
track_max_speed: 0.4          # [m/s]
track_max_angular_speed: 1.5  # [rad/s]
reach_margin: 0.99
max_grip_error: 0.005  # [m] reject beyond
max_speed: 5.0         # [m/s] reject beyond
representation: {n_nodes: 10, stride: 5, offset: 2}
# domain randomization (dataset=randomized, docs/data.md): [low, high] per key, empty = off
randomize: {radius: [], bending_stiffness: [], shear_ratio: [], damping: [], density: [],
            rest_curvature: [], gravity: [], clamp_height: []}
cache_dir: ~/.cache/dlo_jax
