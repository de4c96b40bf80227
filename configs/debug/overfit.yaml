# @package _global_
# Overfit one batch: the first 4 unaugmented training images, unshuffled, one step per
# epoch; the loss must fall by ≥ 10× (tests/engine/test_train.py).  A broken loss,
# target or optimiser wiring shows up here in seconds.
defaults:
  - smoke
data:
  batch_size: 4
  val: {val_every: 5, max_images: 1}
  augment: {enabled: false}
optim:
  lr: 1.0e-2
sched:
  step_size: 1000
trainer:
  epochs: 100
  limit_train_batches: 1
  shuffle: false
  val_every: 1000
  ckpt_every: 1000
logger:
  enabled: false
  image_every: 0
smoke:
  num_images: 5
