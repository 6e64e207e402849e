# @package _global_
# The paper's grid search (Table "Hyperparameters", bold values), with Hydra's basic sweeper:
#   python -m dlo_jax.main +experiment=sweep_bilstm --multirun
# 5 x 2 x 3 x 3 x 3 = 270 runs of 50 epochs; add hydra/launcher=joblib to run them in
# parallel here, or hydra/launcher=submitit_slurm on a cluster. main returns the best
# validation loss, so the Optuna sweeper can minimise it (sweep_bilstm_random).
stage: train
hydra:
  sweeper:
    params:
      model.layers: 2,3,4,5,6
      model.hidden: 128,256   # per direction: 256 and 512 units per layer
      train.batch_size: 128,256,512
      train.lr: 1.0e-3,1.0e-4,1.0e-5
      train.weight_decay: 1.0e-5,1.0e-6,1.0e-7
