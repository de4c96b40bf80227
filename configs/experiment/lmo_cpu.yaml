# @package _global_
# The CPU recipe for a real LM-O object (2 cores, judged at a 45-minute budget):
#   hvnet train experiment=lmo_cpu data.root=../shared/data/lmo data.split=test data.obj_id=8
#   hvnet export ckpt=outputs/train/<run>/checkpoints/best.pt output=driller.onnx
# Object-centric zoom-in (96-px crops of the object's box; a localiser finds the box on whole
# frames) on training data made from the training images only (every data.val.test_every-th image id
# is a test frame, every data.val.val_every-th of the rest validates; neither is used by any of them):
#   1. the real training images (data.root);
#   2. PVNet's cut-and-paste fusions: real instances pasted into other real frames at a random
#      shift, K's principal point shifted with them (exact), the frame's own instance removed,
#      other objects' instances pasted over it as occluders (hvnet.data.synth.sources.fusion_source);
#   3. switched off (data.extra.0.enabled=true turns it on): renders of the object's mesh at poses
#      jittered around the training images' poses, composited over the training frames with the
#      object removed (hvnet.data.synth.sources.render_source: made once into ${out_dir}/renders, reused by
#      a run in the same folder, e.g. trainer.resume=true).  Off because of the renders-vs-fusions
#      ablation, docs/RESULTS.md §0a-3: the renders take half the samples and look unlike the real
#      frames.
# Ablations: data.extra.1=null (no fusions), data.extra.0.enabled=true (with renders).  Renders, when
# on, are made before training starts; trainer.time_budget_min counts training only.
defaults:
  - override /model: hvnet
  - override /optim: adamw
  - override /sched: budget_cosine   # anneals to the end of the epochs or the 45 minutes, whichever comes first

model:
  backbone: {output_stride: 16}
  stage1: {fc_dim: 128, decoder_channels: [64, 32, 32, 16]}
  confidence: {channels: [8, 16, 32, 64]}
  localizer: {enabled: true, input_size: [120, 160], channels: [16, 32, 64]}
  voting: {num_seeds: 50, candidates: 1024}   # Hough voting over more seeds and heatmap candidates than the paper's 10
                                              # and 128: chosen on the validation frames (docs/RESULTS.md §0a-4)

pnp: ransac_weighted_mask   # the exported file's PnP (metadata pnp, the runtime's default): RANSAC over the
                            # keypoints, then LM on the inliers weighted by each keypoint's error spread on the
                            # validation samples (metadata keypoint_sigma_px; the voting covariances of a real scene
                            # are far too tight to weigh by), then that pose fitted to the inliers and the network's
                            # mask from both sides (hvnet.geometry.maskfit; pnp=ransac_weighted skips the fit and
                            # its cost per frame); each step chosen on the validation frames, docs/RESULTS.md §0a-4

loss:
  weights: {vector_field: 1.0, proxy_voting: 0.0, segmentation: 1.0, heatmap: 1.0, keypoint: 0.0, localizer: 1.0}
  heatmap_reduction: mean

optim:
  lr: 1.0e-3

data:
  min_visib_fract: 0.1
  zoom: {enabled: true, size: 96, padding: 0.5, scale_jitter: 0.25, shift_jitter: 0.25, roll_axis: null}
                            # 96 px, not 128: more steps in the same minutes and finer keypoints at the same
                            # CPU budget (chosen on the validation frames, docs/RESULTS.md §0a-4)
  sigma_px: 2.0
  batch_size: 8
  num_workers: 1
  val:
    test_every: 3           # 150 LM-O images: 50 test frames (index % 3 == 0 of the sorted ids), never trained on
                            # or validated on: report them (split.json test_images) …
    val_every: 6            # … and of the other 100, 17 validate (pick best.pt; index % 6 == 0), 83 train
    max_images: 50
  augment:                  # for real Kinect frames: the zoom draws scale and shift; mild roll and colour
    rotation_deg: 15.0
    color_prob: 0.8
    brightness: 0.25
    contrast: 0.25
    saturation: 0.2
    hue: 0.02
    blur_prob: 0.3
    blur_sigma: [0.3, 1.2]
    noise_prob: 0.3
    noise_std: [1.0, 5.0]
    background_prob: 0.0    # procedural backgrounds: none (the crops keep their real surroundings)
    occlusion_prob: 0.2
  extra:
    - _target_: hvnet.data.synth.sources.render_source
      enabled: false                        # off (docs/RESULTS.md §0a-3): data.extra.0.enabled=true
      root: ${data.root}
      cache_dir: ${out_dir}/renders
      num_images: 2000
      hold_out_every: ${data.val.val_every}
      test_every: ${data.val.test_every}
      exclude_image_ids: ${data.val.image_ids}
      seed: ${seed}
      scenes: ${data.scenes}
      image_ids: ${data.image_ids}
      split_file: ${data.split_file}
      lighting: [weak, normal, strong]      # hvnet synth presets, an equal share each
      rot_deg: 15.0                         # pose jitter: ≤ 15° about a random axis, depth ± 15 %
      dist_frac: 0.15
      fill: patch                           # how the object leaves the background frames (hvnet.data.synth.fusion)
      synth_overrides: ["distractors.count=[0,1]", "distractors.occluder_prob=0.3"]
      workers: 2
      progress: ${trainer.progress}
    - _target_: hvnet.data.synth.sources.fusion_source
      root: ${data.root}
      num_samples: 2000
      hold_out_every: ${data.val.val_every}
      test_every: ${data.val.test_every}
      exclude_image_ids: ${data.val.image_ids}
      seed: ${seed}
      scenes: ${data.scenes}
      image_ids: ${data.image_ids}
      split_file: ${data.split_file}
      real_prob: 0.2                        # a fifth are the real frame itself (the real images weigh more)
      occluder_prob: 0.5
      max_occluders: 2
      max_occluded_fraction: 0.5
      fill: patch
      progress: ${trainer.progress}

trainer:
  epochs: 26                # 26 "epochs" of limit_train_batches steps: 2 600 steps (training times: docs/RESULTS.md);
                            # a machine too slow for them is stopped by time_budget_min, and the
                            # schedule (budget_cosine) then anneals over the minutes instead of the steps
  limit_train_batches: 100  # 800 samples an epoch (a random subset of the 4 100: shuffle)
  val_every: 2
  time_budget_min: 45
  threads: 2               # + 1 DataLoader worker (renders and fusions are light items); on a machine busy
                           # with other jobs trainer.threads=1 can be faster (2 threads beside a busy core spin-wait)
  monitor: val/kp_err_px
  monitor_mode: min
  monitor_tiebreak: val/add_s_recall
  monitor_tiebreak_mode: max
