# The cable and its simulator (dlo_jax.config.SimConfig). Paper values.
model: planar          # planar (hinges about z; exact for in-plane protocols) | spatial (ball joints + cable plugin)
backend: auto          # auto (planar on a GPU: jax, else mujoco) | mujoco (C, threaded) | mjx | jax
timestep: 0.001        # [s]
tcp_height: 0.15       # [m], z of the cable and the TCP
integrator: Euler      # Euler (damping implicit) | implicitfast
grip_solref: [0.002, 1.0]                       # weld TCP <-> gripped capsule: timeconst, dampratio
grip_solimp: [0.9999, 0.9999, 0.001, 0.5, 2.0]
solver: {name: Newton, iterations: 4, ls_iterations: 8, tolerance: 1.0e-10, jacobian: dense}
cable:
  n_capsules: 50
  length: 0.5          # [m]
  radius: 0.005        # [m]
  youngs_modulus: 4.0e6
  shear_modulus: 1.0e6
  damping: 1.0         # [Nms/rad] per joint
  density: 1000.0
  armature: 1.0e-4     # [kg m^2] per dof: makes the grip weld hold (README, "The grip")
n_threads: 0           # C backend threads, 0 = all cores
mjx_batch: 4096        # trajectories per compiled MJX call
