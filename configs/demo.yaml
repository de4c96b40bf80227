# hvnet demo: synthesise a docking-ring set, train HVNet (+ the PVNet baseline on the same stage 1),
# evaluate both, export ONNX, run the onboard runtime on held-out images; report in out_dir.
#   hvnet demo                                   # the built-in default (11 min on 2 Zen-1 cores, BENCHMARKS.md)
#   hvnet demo out_dir=DIR train.time_budget_min=30 data.train_images=800
#   hvnet demo pvnet.train=true                  # also train a separate PVNet with the same budget
# out_dir gets report.md, metrics.json (as `hvnet eval` writes it), metrics.md, model.onnx, data/ (BOP:
# train + test), train_hvnet/ (checkpoints, TensorBoard), overlays/, plots/, onboard/, timings.json.
object: docking_ring
seed: 0
out_dir: ${hydra:runtime.output_dir}
progress: true

data:
  train_images: 600
  test_images: 40
  width: 160
  height: 128
  focal_px: 143.0           # ≈ LINEMOD's 572 px focal length at quarter resolution
  lighting: halogen         # seed 001's harsh light
  workers: 2
  poses:                    # configs/synth.yaml poses.*: seed 001's approach corridor (roll within ±15° of 30°);
    mode: euler             # mode: sphere gives every roll, which a few CPU minutes cannot learn to read
    euler_deg: {pitch: [-35.0, 35.0], yaw: [-35.0, 35.0], roll: [15.0, 45.0]}

train:
  epochs: 30
  time_budget_min: 9.0      # training stops once this many minutes have passed (then validates and saves)
  limit_train_batches: null
  input_size: [128, 160]    # the whole 160×128 image
  batch_size: 8
  sigma_px: 2.0             # heatmap σ (data.sigma_px)
  augment_rotation_deg: 5.0 # in-plane augmentation (data.augment.rotation_deg): keeps roll in the corridor
  num_workers: 1
  lr: 1.0e-3
  output_stride: 16         # the lighter stage 1 (≈ 0.45× the FLOPs of stride 8)
  confidence_channels: [16, 32, 64, 128]   # the narrow confidence net
  threads: null
  fc_dim: 256               # stage-1 widths (configs/model/hvnet.yaml)
  decoder_channels: [128, 64, 32, 32]

pvnet:
  train: false              # true: a separately trained PVNet (same budget) as a third method

eval:
  pnp: [epnp, epnp_refine, weighted]
  num_overlays: 6

export:
  precision: fp32           # fp32 | int8
  parity_images: 2
  dynamic: true

onboard:
  num_images: 24
  num_overlays: 8
  threads: null

hydra:
  run:
    dir: outputs/demo/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/demo/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: demo
    chdir: false
