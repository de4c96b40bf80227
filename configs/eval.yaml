# hvnet eval: HVNet (Hough voting) vs the PVNet baseline (RANSAC voting on the same stage 1), hvnet/apps/eval.py.
#   hvnet eval ckpt=RUN/checkpoints/best.pt data.root=DIR data.split=test data.obj_id=8
#   hvnet eval ckpt=HV.pt pvnet_ckpt=PV.pt data.root=DIR        # + a separately trained PVNet ("pvnet_own")
#   hvnet eval ckpt=HV.pt data.root=data/ring_seq data.split=train # a `hvnet synth sequence=true` set: the HVNet paper's Tables 1-2
#   hvnet eval oracle=true data.root=../shared/data/lmo data.obj_id=8   # ground-truth keypoints → PnP (a pipeline check)
#   hvnet eval ckpt=HV.pt 'onnx=[model.onnx,model_int8.onnx]' data.root=DIR  # + the exported files (int8 accuracy cost)
#   hvnet eval data=linemod data.root=DIR data.obj_name=cat ckpt=HV.pt  # a LINEMOD / PVNet-layout folder
#   hvnet eval debug=smoke                                        # a tiny self-made sequence + random-weight checkpoint
#   hvnet eval ckpt=ZOOM.pt data.root=data/ring_seq track=true    # a zoom-in model: localiser → crop → keypoints, + tracking
#   hvnet eval ckpt=ZOOM.pt crop=gt data.root=DIR                 # the oracle-localisation ablation (ground-truth boxes)
# Outputs (Hydra's run dir): metrics.json {"hvnet": {...}, "pvnet": {...}}, metrics.md, per_image.csv,
# bop19/<method>_<dataset>-<split>.csv (bop_toolkit's rule; LINEMOD layout: _lm-test), eval_info.json, plots/ (error CDFs; Fig. 16/17 curves), overlays/.
defaults:
  - data: bop              # the dataset: configs/data/*.yaml (its source keys; the training keys go unused here)
  - _self_
  - debug: null            # debug=smoke (configs/debug/smoke.yaml, shared with hvnet train: its smoke: block)

ckpt: null                 # an HVNet checkpoint (→ methods hvnet + pvnet) or a PVNet one (→ pvnet)
pvnet_ckpt: null           # a separately trained PVNet checkpoint (→ method pvnet_own)
onnx: []                   # `hvnet export` files, each a method "onnx_<stem>" (the onboard runtime: fp32 vs int8)
oracle: false              # also evaluate the ground-truth keypoints through the same PnP (method "oracle")
allow_object_mismatch: false  # true: evaluate a checkpoint (or export) whose object diameter is not the dataset's
                           #   object's (another object under the same obj id): refused otherwise; metrics.json's
                           #   "object_mismatch" and eval_info.json record it
data:                      # what evaluation changes in the data group (root, scenes, image_ids, split_file, mask_source: as there)
  type: null               # bop | linemod: names the source instead of the group's _target_ (or choose data=linemod)
  obj_name: null           # linemod: the object folder (e.g. cat)
  split: test
  obj_id: null             # null: the checkpoint's object
  min_visib_fract: 0.0
  max_images: null         # evaluate at most this many instances (evenly spaced)
pnp: null                  # columns of the tables, e.g. [ransac, weighted]; the first is the top level of metrics.json and
                           #   what the files run; null: the variant the methods recommend (the checkpoint's training config's
                           #   pnp, else the file's metadata pnp, else weighted), then epnp, epnp_refine, weighted
input_size: null           # null: whole images; [H, W]: crops centred on the object's visible mask (GT localisation; whole-frame models)
crop: auto                 # a zoom-in checkpoint (ckpt zoom set) on whole frames: auto = localizer (pass 1 → its S×S crop →
                           #   pass 2, keypoints back to the frame) | gt = the ground-truth visible-mask box (the oracle-localisation
                           #   ablation, labelled so in every report) | none = whole frames (auto for a whole-frame checkpoint)
track: false               # zoom-in only: also a tracking pass (next box = the previous estimate's projected model box while ok,
                           #   else pass 1 again); the sequence tables for both
track_min_iou: 0.5         # track=true: a tracked pose whose box overlaps its crop's box by less is estimated again from pass 1
track_relocalize_every: 10 # track=true: pass 1 again after this many tracked frames in a row (0: only when lost or in doubt)
roll_pass: true            # a roll-normalised checkpoint (zoom.roll_axis): true = pass 2 again on the crop turned by the first
                           #   pass's pose (the deployed pipeline) | false = the first pass only (the ablation; torch methods only:
                           #   an exported file runs what its metadata says)
roll_passes: 4             # at most this many turned passes: each turned pass's pose turns the next crop until the turn
                           #   settles within 2° (hvnet.geometry.zoom.settle_roll; 1 = one turned pass); exports too
recentre_passes: 0         # zoom-in only: pass 2 again, at most this many times, on the crop of the box the pose projects
                           #   (the tracker's next box; after the turned passes, with their turn); kept when it gives a
                           #   pose; 0 = none; exports too (metrics.json and eval_info.json say it)
batch_size: 1
device: auto               # auto | cpu | cuda
threads: null              # torch intra-op threads (null: torch's default)
num_overlays: 6
model_points_max: null     # ADD(-S) over at most this many model vertices (null: all)
eval:                      # the metrics' conventions (metrics.json records them: model_points, diameters)
  diameters: bop           # bop: models_info.json's (models_eval/'s when the BOP dataset has that folder, whose
                           #   points ADD(-S) then uses, as bop_toolkit) | pvnet: clean-pvnet's LINEMOD diameters
                           #   (for PVNet's published tables; other objects are refused)
progress: true
seed: 0
out_dir: ${hydra:runtime.output_dir}
smoke: null                # set by debug=smoke: {object, num_images, width, height, confidence_channels}

hydra:
  run:
    dir: outputs/eval/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/eval/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: eval
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
