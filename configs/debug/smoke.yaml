# @package _global_
# A few CPU steps on a tiny dataset generated into the run dir (everything a real run writes).
data:
  root: null                 # null: generated (smoke.num_images renders of smoke.object)
  obj_id: 1
  input_size: [64, 64]
  zoom: {size: 64}
  batch_size: 2
  num_workers: 0
  val: {val_every: 4, max_images: 4}
model:
  stage1: {fc_dim: 32, decoder_channels: [16, 16, 8, 8]}
  localizer: {input_size: [48, 64], channels: [8, 8, 16]}
trainer:
  epochs: 2
  limit_train_batches: 2
  limit_val_batches: 2
  device: cpu
  threads: null             # torch's default (every core; one under the test suite's xdist workers, which
                            # share two cores: two threads each made the training tests several times slower)
logger:
  log_every: 1
  image_every: 2
smoke:
  object: docking_ring
  num_images: 8
  width: 128
  height: 96
  confidence_channels: [8, 8, 8, 8]   # HVNet only
