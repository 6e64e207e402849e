# Arrive and hold (docs/mppi.md "Arrive and hold"; the ablation: benchmarks/RESULTS.md
# "Arrive and hold"). The paper's sampler (K 20, sigma [0.5, 0.5, 0, 3], lambda 0.002) at
# twice its horizon in control steps of 0.1 s (H 10: the same 1 s ahead), plus:
# * the quasi-static outer loop: every plan's last pose is pulled towards the pose whose
#   equilibrium is the target, as the learned model finds it once per episode
#   (control/equilibrium.py): the plan ends where the cable would stay, in the basin the
#   target buckles into;
# * a hold mode with hysteresis: from a max node error of hold_enter the plan becomes a
#   ramp over the horizon from the TCP's pose to the equilibrium pose (hold_to_ref; the
#   shape is held where it stays), the current plan is always one of the samples (kept
#   unless a sample is predicted better) and sigma shrinks to hold_noise_scale x; past
#   hold_exit the approach resumes;
# * the hold's plan library: in hold mode six of the K samples are ramps from the TCP's
#   pose to the equilibrium pose over 1 .. 20 control steps, so the model picks how fast
#   to walk there (the one ramp over the horizon left the tolerance on the way), and the
#   worst node's error past 1.5 cm costs (hold_tol_weight) on top of the sum of squares;
# * the plan's last pose is kept after each shift (warm_start hold), never the rest pose.
defaults:
  - paper_sim
name: hold
dt: 0.1
horizon: 10
warm_start: hold
hold_enter: 0.02
hold_exit: 0.03
hold_noise_scale: 0.005
pose_prior_weight: 100.0
hold_to_ref: true
hold_ramps: [1, 3, 5, 10, 15, 20]
hold_tol_weight: 20000.0
hold_tol: 0.015
