# hvnet bench: speed and accuracy benchmarks; every number printed is measured in
# this run, on this machine (results: ${out_dir}/bench.json, bench.md, pnp_noise.png).
# Suites: geometry (ADD-S, EPnP, PnP noise study), data (renderer, synth, DataLoader),
# models (networks and voting layers) and inference (torch eager vs the onboard ONNX runtime,
# end to end) are not in the default list: they run for long on a CPU (docs/BENCHMARKS.md).
# Override any key, e.g. `hvnet bench geometry.adds.num_poses=100`.
suites: [geometry, data]
seed: 0
out_dir: ${hydra:runtime.output_dir}

geometry:
  adds:
    num_points: 10000      # model points (ADD-S nearest-neighbour search)
    num_poses: 1000        # pose pairs evaluated with the k-d tree
    brute_poses: 20        # subset timed with chunked brute force (the exact cross-check)
    memory_points: 100000  # model size for the brute-force peak-memory measurement
  epnp:
    num_problems: 10000
    num_points: 9          # PVNet's K = 9
  noise_study:
    sigmas_px: [0.0, 0.5, 1.0, 2.0, 4.0]
    trials: 200
    num_points: 9
    noisy_factor: 10.0     # one keypoint this many times noisier (uncertainty-weighted PnP)

data:
  render_frames: 50
  extra_meshes:            # rendered too when the file exists
    lmo_driller: ../shared/data/lmo/models/obj_000008.ply
  synth_images: 24
  synth_workers: 2
  crop_size: [256, 256]
  batch_size: 8
  loader_workers: 2
  loader_batches: 10

models:                    # `hvnet bench suites=[models]` (long on a CPU: docs/BENCHMARKS.md)
  sizes: [[480, 640], [240, 320]]
  repeats: 10
  warmup: 2
  threads: 2
  trials: 5
  memory: true
  bf16: true

inference:                 # `hvnet bench suites=[inference]` (long on a CPU: docs/BENCHMARKS.md)
  configs: [hvnet, pvnet, hvnet_light]   # hvnet_light: output stride 16, confidence net 16-128, 240x320
  backends: [torch, torch_cl, torch_bf16_cl, ort_fp32, ort_int8]
  repeats: 30              # timed calls (median, p90) after warm-up
  warmup: 3
  threads: 2
  num_images: 4            # distinct synthetic docking-ring images cycled through (also the export's parity images)
  num_calibration: 8       # int8 calibration images (disjoint)
  bf16: auto               # auto: only on CPUs with AVX512-BF16/AMX (emulated bf16 is 5-100x slower)
  memory: true             # peak RSS per backend in a fresh process
  ckpt: null               # a trained checkpoint (full architecture): weights for hvnet / pvnet + accuracy table
  light_ckpt: null         # a trained light-architecture checkpoint for hvnet_light
  dataset: null            # BOP folder with ground truth for the accuracy table (with ckpt)
  split: test
  accuracy_images: 30
  sizes: null              # {config: [H, W]} overrides, e.g. {hvnet: [120, 160]} for a quick run

hydra:
  run:
    dir: outputs/bench/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/bench/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: bench
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
