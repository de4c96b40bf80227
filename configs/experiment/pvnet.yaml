# @package _global_
# PVNet (Peng et al., CVPR 2019; its released training config): Adam lr 1e-3,
# 240 epochs, lr × 0.5 at epochs 20, 40, …, 220, gradient clipping at norm 40.
defaults:
  - override /model: pvnet
  - override /optim: adam
  - override /sched: multistep
optim:
  lr: 1.0e-3
trainer:
  epochs: 240
  grad_clip: 40.0
