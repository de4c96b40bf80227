# @package _global_
# The HVNet paper (Zhang, Xiao, Li, "Satellite Pose Estimation via Only a Single Spatial
# Circle", Information 2022, §4.1): Adam, lr 1e-3 halved every 20 epochs, 300 epochs,
# L = L_vf + L_sg + L_hm.  `experiment=seed001` is the same recipe (its older name).
defaults:
  - override /model: hvnet
  - override /optim: adam
  - override /sched: step
optim:
  lr: 1.0e-3
sched:
  step_size: 20
  gamma: 0.5
trainer:
  epochs: 300
loss:
  weights: {vector_field: 1.0, proxy_voting: 0.0, segmentation: 1.0, heatmap: 1.0, keypoint: 0.0, localizer: 1.0}
  heatmap_reduction: per_keypoint   # the paper's Σ_p per map
