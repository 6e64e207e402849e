# The cable and its simulator (dlo_jax.config.SimConfig). Paper values.
# The cable itself comes from the group sim/cable (paper | lab_cable | lab_wire): sim/cable=lab_wire
defaults:
  - cable: paper

model: planar          # planar (hinges about z; exact for in-plane protocols) | spatial (ball joints + cable plugin)
backend: auto          # auto (on a GPU: jax, else mujoco) | mujoco (C, threaded) | mjx | jax
timestep: 0.001        # [s]
tcp_height: 0.15       # [m], z of the cable and the TCP
gravity: 0.0           # [m/s^2] along -z (spatial model only); 0 as in the paper's simulation, 9.81 for the lab
clamp_height: 0.0      # [m] the clamped capsule above the TCP's start (spatial only; the lab's platform: 0.07)
integrator: Euler      # Euler (damping implicit) | implicitfast
grip_solref: [0.002, 1.0]                       # weld TCP <-> gripped capsule: timeconst, dampratio
grip_solimp: [0.9999, 0.9999, 0.001, 0.5, 2.0]
solver: {name: Newton, iterations: 4, ls_iterations: 8, tolerance: 1.0e-10, jacobian: dense}
n_threads: 0           # C backend threads, 0 = all cores
mjx_batch: 4096        # trajectories per compiled MJX call
robot: none            # none (the ideal mocap TCP) | panda (a Franka Panda holds the cable through differential IK; C MuJoCo, or backend=jax for closed loop (one-way); docs/robot.md)
robot_base: [-0.37, 0.0, 0.0]  # [m] the arm's base (link0) in the scene's frame: checked to reach the TCP box
robot_base_yaw: 0.0    # [rad] the base turned about z
robot_ik_damping: 1.0e-4  # IK: Levenberg-Marquardt damping, [0, 0.01]
robot_ik_posture: 1.0e-3  # IK: posture-task cost on the redundant dof, [0, 0.003]
robot_servo: model     # the one-way jax arm plant's servos: model (implicit PD, start-posture inertia, torque limits) | ideal (q = q_cmd)
