# Local parallel sweeps: joblib runs n_jobs training jobs side by side on this machine
# (pip install hydra-joblib-launcher). Use: hydra/launcher=local_gpus --multirun
defaults:
  - joblib
n_jobs: 4
backend: loky
