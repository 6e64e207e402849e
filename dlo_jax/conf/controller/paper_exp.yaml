# The paper's experiment preset (Table "MPPI parameters in experiment").
defaults:
  - paper_sim
name: paper_exp
n_samples: 200
horizon: 8
dt: 0.02
noise_std: [0.2, 0.2, 0.0, 0.02]
