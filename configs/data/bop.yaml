# A BOP dataset (hvnet.data.io.bop.BopReader) → hvnet.data.samples.dataset.KeypointDataset crops.
# The source keys (_target_ … mask_source) are the source function's arguments
# (hvnet.data.io.sources.bop_source); hvnet.data.spec.DataSettings reads the rest.
_target_: hvnet.data.io.sources.bop_source   # data=linemod: hvnet.data.io.sources.linemod_source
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
                        # a null entry or one with enabled: false is left out (a recipe's ablation switch)
val:                    # validation images: a separate source, or a held-out fraction of the training images
  root: null            # null: same dataset as training
  split: null           # null: same split
  image_ids: null       # null with root/split null: every val_every-th image id of the training split is held out
  val_every: 10         # hold out image ids with index % val_every == 0 (disjoint from training, by image id)
  max_images: 200
  test_every: null      # N: every N-th image id (index % N == 0) is a test frame, held out of training AND validation
                        # (split.json test_images: the frames to report; best.pt is never chosen on them); val_every
                        # then counts over the rest.  null: no test hold-out (report on another split or dataset)
input_size: [128, 128]  # (H, W) crop around the ground-truth object when zoom is off (GPUs: [256, 256] or the full 480×640)
zoom:                   # object-centric zoom-in (hvnet.data.samples.augment.ZoomConfig): S×S crops of the object's box,
                        # side = max(w, h)·(1 + padding), so every object has one apparent size; a localiser
                        # (model.localizer) finds the box on whole frames at test time (hvnet eval, the runtime)
  enabled: true          # false: the fixed-size crops of input_size (whole-frame models)
  size: 128              # S px (the CPU default; GPUs: 256)
  padding: 0.5           # GDR-Net's DZI pad scale 1.5
  scale_jitter: 0.25     # training: side × U(1 ± 0.25) (GDR-Net DZI_SCALE_RATIO)
  shift_jitter: 0.25     # training: centre ± U(0.25) × box size (GDR-Net DZI_SHIFT_RATIO)
  roll_axis: null        # roll normalisation (hvnet.geometry.zoom): a model-frame direction, e.g. [1, 0, 0], for
                         # objects with every roll whose roll cue is small (the docking ring); test time adds a
                         # second pass on the crop turned so that this axis points up (null: off, one pass)
  roll_prob: 0.5         # training: this share of the crops is turned to the canonical roll …
  roll_jitter_deg: 30.0  # … ± U(30°) (the first pass's roll error the second pass must absorb)
sigma_px: 1.0           # heatmap σ (the HVNet paper uses 0.3 px; see hvnet/data/samples/targets.py)
batch_size: 8
num_workers: 2
symmetry_targets: canonical  # a symmetric object (models_info.json symmetries): each view labelled with its one
                        # canonical equivalent pose, the rotation closest to the camera frame (Pitteri et al.,
                        # 3DV 2019); a no-op for an object without symmetries | none: the ground-truth pose as is
on_error: skip          # skip: a bad sample is logged by name and counted (metrics.json: train_skipped, val_skipped);
                        # training replaces it by the next good one, validation leaves it out (never replaced) | raise
augment:                # hvnet.data.samples.augment.AugmentConfig, every field (geometry-consistent: K, R, t follow the pixels)
  enabled: true
  rotation_deg: 30.0            # camera roll θ ~ U(−r, r)
  scale_range: [0.8, 1.2]
  translate_frac: 0.1           # object-centre jitter, fraction of the output W / H
  min_visible_fraction: 0.8     # of the visible mask that must stay in the output
  max_tries: 20                 # draws before the centred fallback
  shrink_to_fit: true           # the fallback shrinks an object larger than the output
  border_value: 0               # 0–255 fill outside the source image
  color_prob: 0.8
  brightness: 0.2               # colour jitter: ± fractions
  contrast: 0.2
  saturation: 0.2
  hue: 0.03                     # ± a fraction of the hue circle
  blur_prob: 0.2
  blur_sigma: [0.3, 1.5]        # Gaussian blur σ px range
  noise_prob: 0.3
  noise_std: [1.0, 6.0]         # sensor noise std range (0–255 units)
  background_prob: 0.2
  background_images: []         # image paths (empty: a procedural texture)
  occlusion_prob: 0.2
  occlusion_max_patches: 2
  occlusion_size: [0.15, 0.45]  # patch side, fraction of the object's bounding box
  occlusion_max_fraction: 0.35  # of the visible mask hidden in total at most
