defaults:
  - u_shape
task: random_goals
n_trials: 1000
n_trials_cpu: 2
