task: u_shape         # u_shape | random_goals | against_prebend | wrong_start | large_deformation
n_trials: 100
n_trials_cpu: 2        # without a GPU (0 = n_trials): the biLSTM takes seconds a control step on a CPU
max_time: 30.0         # [s]
success_tol: 0.02      # [m] every node within this of its target
early_stop_hold_s: 10.0 # [s] a trial that held the tolerance this long (or diverged) stops, both plants; 0: at the first crossing; >= max_time: never (held judged to the end)
u_shape_pose: [0.3, 0.0, 1.0]   # TCP (x, y, psi) held: its settled equilibrium is the U target
# the paper's failure modes (eval.task, docs/lab_scenarios.md): against_prebend (the U
# mirrored against a pre-bent cable's bend), wrong_start, large_deformation
start_pose: [0.15, 0.0, -0.5]   # wrong_start: the start's TCP pose (or its mirror: the one bulging away from the U)
large_deformation_pose: [0.35, 0.15, 1.0]  # large_deformation: the target's TCP pose
scenario: none         # none | lab_2d_cable | lab_3d_platform | lab_wire: writes lab_table.md against the paper's lab
goal_seed: 1
batch: 1000            # trials per compiled call
model: auto            # auto | train | pretrained
cpu_model: mlp         # what auto runs without a GPU: mlp (the shipped MLP of this dataset and cable, where one ships) | same (the configured model's shipped one)
render: true
render_trials: 2
# what the controller sees (docs/observation.md): exact = the model's nodes as simulated
# (the paper's simulation); markers / markerless = the paper's lab camera, through a
# state estimator. Success is judged on the true cable either way.
observation:
  kind: exact          # exact | markers | markerless
  n_markers: 9         # evenly spaced between the TCP and the clamp (the paper's lab)
  fps: 40.0            # camera frames per second (the paper's 40)
  noise_std: 0.002     # [m] per coordinate of a marker / detected point
  latency_frames: 1    # frames from capture to the estimator
  dropout: 0.0         # probability a marker is missed in a frame (it keeps its last value)
  interpolation: cubic # nodes from markers along the arc: cubic (clamped spline) | linear
  estimator: kalman    # kalman (per marker, the TCP's motion as known input, predicted to now) | alpha_beta (the first one)
  kalman_accel: 0.3    # [m/s^2/sqrt(Hz)] white acceleration of the cable's own motion beyond the TCP prior
  kalman_tau: 0.05     # [s] decay time of that residual velocity (.inf: constant)
  kalman_prior_err: 0.5 # relative error of the TCP prior's displacement
  kalman_modes: 3      # residual velocity projected on this many sine modes along the cable (0: none)
  kalman_prior: tcp    # tcp: the TCP's motion as known input | none: constant velocity
  kalman_predict: true # predict to now (latency compensation); false: held at the frame's capture
  filter_alpha: 0.5    # estimator=alpha_beta: its filter per frame (node positions and velocities)
  filter_beta: 0.1
  predict: false       # estimator=alpha_beta: true extrapolates the held estimate to now with its velocity
  n_dense: 50          # markerless: detected polyline points
  end_offset: 0.01     # [m] markerless: each end of the detection short by U(0, this)
  seed: 0              # the camera's own PRNG stream
