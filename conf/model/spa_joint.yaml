# Stage 3 of the paper: completion and SPA-MVSNet fine-tuned together.
# python -m smapkit.train +model=spa_joint model.completion_weights=STAGE1.pt train.init=STAGE2.pt
defaults:
  - spa
  - _self_
finetune_completion: true
