# hvnet demo: synthesise a docking-ring set, train HVNet (+ the PVNet baseline on the same stage 1),
# evaluate both, export ONNX, run the onboard runtime on held-out images; report in out_dir.
#   hvnet demo                                   # the built-in default (its wall time: docs/BENCHMARKS.md)
#   hvnet demo out_dir=DIR train.time_budget_min=30 data.train_images=800
#   hvnet demo pvnet.train=true                  # also train a separate PVNet with the same budget
#   hvnet demo object=/path/part.glb units=m     # your own mesh (.ply .obj .stl .glb .gltf) in its unit → model.onnx
#   hvnet demo +stages.train.optim.weight_decay=1e-4  # any key of a stage's own config (+: not in the block yet)
# out_dir gets report.md, metrics.json (as `hvnet eval` writes it), metrics.md, model.onnx, data/ (BOP:
# train + test), train_hvnet/ (checkpoints, TensorBoard), overlays/, plots/, onboard/, timings.json.
#
# Two parts: the demo's knobs (the keys above: sizes, budgets, widths), and `stages:` — for each
# stage, overrides of that stage's own packaged config (configs/synth.yaml, train.yaml, eval.yaml,
# export.yaml) in that config's own keys, composed with hvnet.common.config.load_config.  Their
# values read the knobs.  The demo adds only the wiring: output folders, the dataset and
# checkpoint paths, the image count and seed of each split, the model (hvnet / pvnet), and the
# synthetic camera's principal point (the image centre).
object: docking_ring        # a built-in object (configs/synth.yaml) or a mesh file: PVNet's 8 FPS keypoints + centre
units: mm                   # the mesh file's length unit: mm | cm | m | inch (glTF files are m)
seed: 0                     # the test split is rendered with seed + 1000
out_dir: ${hydra:runtime.output_dir}
progress: true

data:
  train_images: 600
  test_images: 40
  width: 320
  height: 256
  focal_px: 286.0           # ≈ LINEMOD's 572 px focal length at half resolution: a far ring fills its 80² crop
                            # with pixels of its own, not upsampled ones (chosen over 160×128 on renders apart
                            # from the test ones: docs/RESULTS.md §0b)
  lighting: halogen         # the HVNet paper's harsh light
  workers: 2
  poses:                    # configs/synth.yaml poses.*: the HVNet paper's approach corridor (roll within ±15° of 30°);
    mode: euler             # mode: sphere gives every roll (add train.roll_axis: docs/RESULTS.md §0b)
    euler_deg: {pitch: [-35.0, 35.0], yaw: [-35.0, 35.0], roll: [15.0, 45.0]}

train:
  epochs: 30
  time_budget_min: 11.0     # training stops once this many minutes have passed (then validates and saves)
  limit_train_batches: null
  zoom: true                # object-centric zoom-in: pass 1 localises on the whole frame, pass 2 sees the
                            # box's zoom_size² crop (false: the network sees input_size, the whole frame)
  zoom_size: 80             # crop side px (the ring spans ≈ 80–220 px of the 320×256 frames: the crop shrinks it)
  localizer_size: [64, 80]  # the localiser's input: the frame at quarter size
  input_size: [256, 320]    # zoom=false: the whole 320×256 image
  batch_size: 8
  sigma_px: 2.0             # heatmap σ (data.sigma_px)
  augment_rotation_deg: 5.0 # in-plane augmentation (data.augment.rotation_deg): keeps roll in the corridor
  roll_axis: null           # roll normalisation (data.zoom.roll_axis): [1.0, 0.0, 0.0] (the ring's latch tab) for every
                            # roll: a second pass turns the crop so that the tab points up (docs/RESULTS.md §0b)
  num_workers: 0            # load the batches in the training process: on 2 cores a loader process competes with the
                            # two compute threads and the steps are slower (docs/RESULTS.md §0b)
  lr: 1.0e-3
  output_stride: 16         # the lighter stage 1 (≈ 0.45× the FLOPs of stride 8)
  confidence_channels: [16, 32, 64, 128]   # the narrow confidence net
  threads: null
  fc_dim: 256               # stage-1 widths (configs/model/hvnet.yaml)
  decoder_channels: [128, 64, 32, 32]

pvnet:
  train: false              # true: a separately trained PVNet (same budget) as a third method

eval:
  pnp: [weighted_mask, weighted, epnp, epnp_refine]   # the first is the report's (metrics.json's top level) and the
                            # exported file's (the onboard runtime's default): weighted_mask fits the weighted PnP's
                            # pose to the network's mask too, which tells the ring's planar mirror pose apart
                            # (chosen on renders apart from the test ones: docs/RESULTS.md §0b); it is for
                            # coplanar keypoints: an object=FILE's keypoints off one plane get weighted instead
  num_overlays: 6

export:
  precision: fp32           # fp32 | int8
  parity_images: 2
  dynamic: true

onboard:                    # hvnet.runtime.PoseEstimator on the held-out images
  num_images: null          # null: every held-out test render (the same frames `hvnet eval` scores)
  num_overlays: 8
  threads: null

stages:
  synth:                    # configs/synth.yaml (both splits)
    object: ${object}
    units: ${units}
    width: ${data.width}
    height: ${data.height}
    camera:
      fx: ${data.focal_px}
      fy: ${data.focal_px}
    lighting: ${data.lighting}
    workers: ${data.workers}
    progress: ${progress}
    poses: ${data.poses}
  train:                    # configs/train.yaml (the HVNet run and the PVNet one)
    seed: ${seed}
    pnp: ${eval.pnp.0}      # the exported file's PnP variant (its metadata pnp)
    sched: budget_cosine    # anneals over the epochs or train.time_budget_min, whichever ends first
    data:
      split: train
      obj_id: 1
      input_size: ${train.input_size}
      zoom:
        enabled: ${train.zoom}
        size: ${train.zoom_size}
        roll_axis: ${train.roll_axis}
      batch_size: ${train.batch_size}
      num_workers: ${train.num_workers}
      sigma_px: ${train.sigma_px}
      augment:
        rotation_deg: ${train.augment_rotation_deg}
      val: {val_every: 8, max_images: 16}
    trainer:
      epochs: ${train.epochs}
      time_budget_min: ${train.time_budget_min}
      limit_train_batches: ${train.limit_train_batches}
      device: cpu
      threads: ${train.threads}
      progress: ${progress}
    optim:
      lr: ${train.lr}
    logger: {image_every: 50}
    model:
      localizer:
        enabled: ${train.zoom}
        input_size: ${train.localizer_size}
      backbone:
        output_stride: ${train.output_stride}
      stage1:
        fc_dim: ${train.fc_dim}
        decoder_channels: ${train.decoder_channels}
  train_hvnet:              # configs/train.yaml, the HVNet run only
    model:
      confidence:
        channels: ${train.confidence_channels}
  eval:                     # configs/eval.yaml
    data: {split: test, obj_id: 1}
    pnp: ${eval.pnp}
    device: cpu
    num_overlays: ${eval.num_overlays}
    progress: ${progress}
  export:                   # configs/export.yaml
    precision: ${export.precision}
    dynamic: ${export.dynamic}
    progress: ${progress}
    parity:
      split: test
      num_images: ${export.parity_images}

hydra:
  run:
    dir: outputs/demo/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/demo/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: demo
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
