# @package _global_
# The paper's random search over its full ranges, with the Optuna sweeper (TPE / random):
#   pip install hydra-optuna-sweeper
#   python -m dlo_jax.main +experiment=sweep_bilstm_random --multirun
defaults:
  - override /hydra/sweeper: optuna
stage: train
hydra:
  sweeper:
    sampler:
      _target_: optuna.samplers.RandomSampler
      seed: 0
    direction: minimize
    n_trials: 60
    n_jobs: 1
    params:
      model.layers: choice(1, 2, 3, 4, 5, 6)
      model.hidden: choice(4, 8, 16, 32, 64, 128, 256, 512)
      train.epochs: choice(10, 20, 30, 40, 50, 100)
      train.batch_size: choice(16, 32, 64, 128, 256, 512)
      train.lr: choice(1.0e-3, 1.0e-4, 1.0e-5, 1.0e-6)
      train.weight_decay: choice(1.0e-4, 1.0e-5, 1.0e-6, 1.0e-7)
