# `python -m smapkit.train +model=NAME`: the training app's primary config (schema: smapkit/training/config.py).
# Models are installed `smapkit.models` entry points (completion, simplerecon, spa) or the
# presets in conf/model/ (the paper's stage 3 and ablations).
defaults:
  - train_schema
  - model: completion
  - _self_

hydra:
  job:
    name: train
  run:
    dir: outputs/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra:job.num}_${smapkit_dirname:${hydra:job.override_dirname}}
