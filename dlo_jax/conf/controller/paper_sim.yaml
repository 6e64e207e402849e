# The paper's simulation preset (Table "MPPI parameters in simulation").
name: paper_sim
n_samples: 20          # K
horizon: 5             # H control steps
dt: 0.2                # [s] control interval (10 model steps of 20 ms)
temperature: 0.002     # lambda
temperature_mode: fixed   # adaptive: lambda = adaptive_scale * (mean - min cost)
adaptive_scale: 0.1
noise_std: [0.5, 0.5, 0.0, 3.0]   # sigma for (x, y, z, psi)
noise_beta: 1.0        # 1/f^beta noise: 1 pink, 0 white
noise_window: 256      # control steps per noise buffer
q: [150.0]             # shape weight (one value = every node)
r: [5.0]               # control weight on the commanded displacement
terminal_weight: 1.0
warm_start: zero       # zero (paper) | hold
nominal_sample: false  # true: sample 0 is the current plan without noise (keeps a plan no sample beats)
# regulation (docs/mppi.md "Arrive and hold"; the hold preset): all off here
n_iterations: 1        # MPPI updates per control step
noise_anneal_err: 0.0  # [m] sigma x clip(e / this, noise_min_scale, 1), e the observed max node error; 0 off
noise_min_scale: 0.1
hold_enter: 0.0        # [m] hold mode from e <= hold_enter until e > hold_exit; 0 off
hold_exit: 0.0
hold_noise_scale: 0.1  # sigma's factor in hold mode
hold_max_speed: 0.0    # [m/s] enter hold mode only with every node slower than this; 0 any
hold_reset_plan: true  # entering hold mode, the plan becomes "stay at the TCP's pose"
hold_to_ref: false  # ... or a ramp from it to the equilibrium pose (pose_prior_weight > 0)
hold_ramps: []         # hold mode's plan library: ramps to the equilibrium pose over these control steps
hold_ramps_within: 0.0 # [m] the library offered to the approach too within this max node error; 0 off
hold_tol_weight: 0.0   # hold mode: the worst node's error past hold_tol costs 1/2 w (e - hold_tol)^2 per step; 0 off
hold_tol: 0.015        # [m]
settle_steps: 0        # model steps each sample's last state is rolled on with its last action held; 0 off
settle_weight: 1.0     # weight of that settled shape's cost
pose_prior_weight: 0.0 # the plan's last pose costs 1/2 w (|dxy|^2 + (lever dpsi)^2) from the target's equilibrium pose (control/equilibrium.py); 0 off
pose_prior_lever: 0.1  # [m]
terminal_velocity_time: 0.0  # [s] the last state's node/TCP velocity costs as the shape error it makes in this time; 0 off
x_bounds: [0.0, 0.35]  # [m] the data's workspace in our frame
y_bounds: [-0.2, 0.2]
psi_bounds: [-1.0, 1.0]
z_bounds: []           # [m] TCP z of the actions (sim.model=spatial); [] = held at sim.tcp_height
time_constant: 0.1     # [s] TCP tracking law
max_speed: 0.4         # [m/s]
max_angular_speed: 1.5 # [rad/s]
tcp_law: ideal         # the prediction's TCP law: ideal (the law above) | panda (fitted to the arm's measured TCP, sim/tracking.py PANDA_FIT; docs/robot.md)
model_dtype: float32   # rollouts' arithmetic: float32 | bfloat16 (GPU)
seed: 0
