# controller=hold for the spatial model (+experiment=lab_3d_platform's preset): hold's
# hysteresis and low-noise hold mode without what needs the planar equilibrium pose search
# (control/equilibrium.py): no pose prior, no plan library, no walk to the equilibrium
# pose. z is explored like x and y (the experiment sets controller.z_bounds), and the TCP
# moves at most 0.25 m/s: the sagging lab cable overshoots the target at hold's 0.4 m/s.
# Measured against paper_exp in benchmarks/RESULTS.md ("The 3D platform on a CPU").
defaults:
  - hold
name: hold_spatial
pose_prior_weight: 0.0
hold_to_ref: false
hold_ramps: []
hold_tol_weight: 0.0
noise_std: [0.5, 0.5, 0.5, 3.0]
max_speed: 0.25
