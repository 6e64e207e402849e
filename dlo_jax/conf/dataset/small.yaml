# CPU-sized dataset: 64 paper-protocol trajectories. It changes only the dataset; the
# CPU-sized model and training that go with it are +experiment=train_cpu.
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
# domain randomization (dataset=randomized, docs/data.md): [low, high] per key, empty = off
randomize: {radius: [], bending_stiffness: [], shear_ratio: [], damping: [], density: [],
            rest_curvature: [], gravity: [], clamp_height: []}
cache_dir: ~/.cache/dlo_jax
