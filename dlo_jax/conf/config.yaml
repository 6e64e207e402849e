# Root config. Stages pick their groups; experiments (dlo_jax/conf/experiment/*.yaml) are
# selected with +experiment=NAME and may override anything here.
defaults:
  - sim: default
  - model: bilstm
  - train: paper
  - controller: paper_sim
  - eval: u_shape
  - dataset: paper
  - override hydra/job_logging: dlo_jax
  - _self_

stage: generate
checkpoint: null   # eval_model: a model directory; null = the one trained for this config
allow_other_cable: false  # true: checkpoint= may be a model trained on another cable (a deliberate transfer)
dry_run: false     # true: validate, print what the command would do (data, model, trials), stop; nothing is written
# Generation over several processes (hosts) sharing dataset.cache_dir (stage=generate):
# enabled=true calls jax.distributed.initialize() first. Under Slurm, Open MPI or on Cloud
# TPU leave the rest null; elsewhere give all three (process_id differs per process).
distributed:
  enabled: false
  coordinator_address: null   # host:port of process 0
  num_processes: null
  process_id: null

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
