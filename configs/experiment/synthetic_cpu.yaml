# @package _global_
# A model from the mesh alone (2 cores): no real image is read, not for training and not for validation.
#   hvnet train experiment=synthetic_cpu data.root=DIR data.obj_id=8 trainer.time_budget_min=45
#   hvnet eval ckpt=outputs/train/<run>/checkpoints/best.pt data.root=../shared/data/lmo data.split=test \
#       data.split_file=../shared/data/lmo/test_targets_bop19.json     # on real frames: bop19/hvnet_lmo-test.csv
# DIR holds only models/ (BOP models_info.json + obj_{id:06d}.ply, mm) and a BOP camera.json (fx, fy, cx, cy,
# width, height: the camera the model is for).  The model, crops and schedule are experiment=lmo_cpu's (the
# zoom-in's crops, the localiser), so the two compare; only the data differs:
#   training: data.num_images renders of the mesh (hvnet.data.synth.mesh_renders.mesh_source: hvnet synth at
#     poses over the view range pose_mode, distances where the diameter spans image_fraction of the width),
#     domain-randomised as SPNv2 / ZebraPose: procedural backgrounds, the lighting presets, distractors (the
#     root's other meshes, as BOP's PBR renders surround an object with the dataset's others; primitives when
#     models/ holds one mesh) and occluders, sensor noise and blur; colour / blur / noise / pasted occluders
#     at load time;
#   validation (best.pt): data.num_val_images renders from other seeds (data.val.split=val), never a real frame.
# Rendered once into ${out_dir}/renders/{train,val} (a progress bar, then a log line with the count and the
# seconds) and reused by a run in the same folder (trainer.resume=true).  The renders are made before
# training starts: trainer.time_budget_min counts training only.
defaults:
  - lmo_cpu

data:
  _target_: hvnet.data.synth.mesh_renders.mesh_source
  split: train
  scenes: null
  image_ids: null
  split_file: null
  mask_source: files
  cache_dir: ${out_dir}/renders
  num_images: 2000
  num_val_images: 50
  seed: ${seed}
  pose_mode: sphere                     # configs/synth.yaml poses.mode: a table-top object seen by an upright
                                        #   camera: the hemisphere above its base plane (BOP's LINEMOD meshes
                                        #   stand upright, z up), in-plane within 45° (synth_overrides); a
                                        #   tumbling target in orbit: uniform (every rotation)
  image_fraction: [0.15, 0.5]           # the object's diameter / the image width
  lighting: [normal, strong]            # indoor light; a spacecraft's: [weak, normal, strong, halogen]
  synth_overrides: ["poses.elevation_deg=[0,89]", "poses.inplane_deg=[-45,45]", "distractors.count=[1,5]",
                    "distractors.occluder_prob=0.4"]
  distractor_meshes: others             # others: the root's other models/obj_*.ply as the distractors; none: primitives
  workers: 2
  progress: ${trainer.progress}
  extra: []                             # nothing made from real frames
  val:
    split: val                          # the validation renders (another seed), a source of their own
    max_images: 50
    test_every: null                    # no test hold-out among the renders: the test frames are real ones
  augment:
    background_prob: 0.3                # a procedural texture behind the object's crop, beside the render's own
    occlusion_prob: 0.3
