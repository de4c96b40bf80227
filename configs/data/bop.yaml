# A BOP dataset (hvnet.data.bop.BopReader) → hvnet.data.dataset.KeypointDataset crops.
# The source keys (_target_ … mask_source) are the source function's arguments
# (hvnet.data.sources.bop_source); hvnet.apps.data.build_training_data reads the rest.
_target_: hvnet.data.sources.bop_source   # data=linemod: hvnet.data.sources.linemod_source
root: null              # required: the dataset folder (holds models/ and the split folders)
split: train
obj_id: 1
scenes: null            # scene ids (null: all)
image_ids: null         # training images: ints or [scene, im] pairs (null: all but the held-out ones)
split_file: null        # a BOP targets / image-list file restricting the images
min_visib_fract: 0.1
mask_source: auto       # files | render | auto
keypoints_file: null    # JSON {obj_id: (K, 3) mm}; null: keypoints_3d.json in the dataset, else PVNet's FPS 8 + centre
extra: []               # more training sources, each {root, type: bop|linemod or _target_, split, obj_id, image_ids, ...};
                        # keys not given come from this spec (not root, image_ids, scenes, split_file); same keypoints
val:                    # validation images: a separate source, or a held-out fraction of the training images
  root: null            # null: same dataset as training
  split: null           # null: same split
  image_ids: null       # null with root/split null: every val_every-th image id of the training split is held out
  val_every: 10         # hold out image ids with index % val_every == 0 (disjoint from training, by image id)
  max_images: 200
input_size: [128, 128]  # (H, W) crop around the object: the CPU default (GPUs: [256, 256] or the full 480×640)
sigma_px: 1.0           # heatmap σ (the HVNet paper uses 0.3 px; see hvnet/data/targets.py)
batch_size: 8
num_workers: 2
on_error: skip          # skip: a bad sample is logged by name and counted (metrics.json: train_skipped, val_skipped);
                        # training replaces it by the next good one, validation leaves it out (never replaced) | raise
augment:                # hvnet.data.augment.AugmentConfig (geometry-consistent: K, R, t follow the pixels)
  enabled: true
  rotation_deg: 30.0
  scale_range: [0.8, 1.2]
  translate_frac: 0.1
  color_prob: 0.8
  blur_prob: 0.2
  noise_prob: 0.3
  background_prob: 0.2
  occlusion_prob: 0.2
