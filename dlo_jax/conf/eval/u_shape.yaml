task: u_shape
n_trials: 100
n_trials_cpu: 2        # without a GPU (0 = n_trials): the paper biLSTM costs ~3 s per control step on 2 cores
max_time: 30.0         # [s]
success_tol: 0.02      # [m] every node within this of its target
early_stop_hold_s: 2.0 # [s] C MuJoCo plant: stop a batch once every trial held the tolerance this long (>= max_time: never)
u_shape_pose: [0.3, 0.0, 1.0]   # TCP (x, y, psi) held: its settled equilibrium is the U target
goal_seed: 1
batch: 1000            # trials per compiled call
model: auto            # auto | train | pretrained
render: true
render_trials: 2
