# Root config. Stages pick their groups; experiments (conf/experiment/*.yaml) are
# selected with +experiment=NAME and may override anything here.
defaults:
  - sim: default
  - dataset: paper
  - _self_

stage: generate

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
