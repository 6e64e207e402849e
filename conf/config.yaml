# Root config. Stages pick their groups; experiments (conf/experiment/*.yaml) are
# selected with +experiment=NAME and may override anything here.
defaults:
  - sim: default
  - model: bilstm
  - train: paper
  - controller: paper_sim
  - eval: u_shape
  - dataset: paper   # after model/train: dataset=small also sizes them for a CPU
  - _self_

stage: generate
checkpoint: null   # eval_model: a model directory; null = the one trained for this config
# true: jax.distributed.initialize() first; one process per host shares the dataset
# directory (dataset.cache_dir on a shared filesystem), stage=generate only
distributed: false

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
