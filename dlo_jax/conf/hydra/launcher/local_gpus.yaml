# Local parallel sweeps: joblib runs n_jobs jobs side by side on this machine
# (pip install hydra-joblib-launcher). One job per GPU: set n_jobs to the number of GPUs and
#   DLO_JAX_GPUS=0,1,2,3 python -m dlo_jax.main ... hydra/launcher=local_gpus --multirun
# (job k sees GPU k mod 4 only; see dlo_jax/main.py).
defaults:
  - joblib
n_jobs: 4
backend: loky
