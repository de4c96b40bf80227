# hvnet beacon: the L–V paper's beacon solver (eqs. 7–15 and our exact variant) against its
# corner baselines C–H, C–IPPE, C–EPnP on rendered shore-plug frames: Tables 1–5 and the §6 extension.
#   hvnet beacon                      # the full reproduction (its wall time: docs/BENCHMARKS.md)
#   hvnet beacon smoke=true           # the smallest setting: a few frames of everything (seconds)
#   hvnet beacon tables=[table2] static.valid_frames=20
#   hvnet beacon detector=localizer detector_ckpt=RUN/checkpoints/best.pt   # a trained localiser finds the plug
#                                     # (hvnet train ... model.localizer.enabled=true; docs/RESULTS.md §3,
#                                     # "L–V Table 1 with a trained detector"; scripts/reproduce_beacon.py --detector)
# Writes results.json, tables.md and the plots (beacon_*.png) into out_dir.
seed: 0
workers: 2                    # processes (0: one per core; 1: in this process); results do not depend on it
progress: true
smoke: false                  # true: smoke_sizes (bottom) merged over the nodes below: 1 repetition of 6 frames
                              # per Table-1 condition, 4 valid frames per static row, two rows per table
tables: [table1, table2, table3, table4, extension]   # table5 is computed from table4
out_dir: ${hydra:runtime.output_dir}
render_backend: auto          # auto | egl | numpy
plots: true
detector: gt                  # gt: the ground-truth mask's box stands in for the paper's YOLOv3 |
                              # localizer: the pass-1 localiser of detector_ckpt on each whole frame (torch, CPU);
                              # its box is grown like the mask's (pipeline.roi_margin_*); a miss (no box, or IoU < 0.5
                              # with the mask box) is a detection failure: not in N_P (Table 1 reports the rate beside)
detector_ckpt: null           # detector=localizer: an hvnet train checkpoint with model.localizer

width: 640
height: 480
camera: {fx: 615.0, fy: 615.0, cx: 319.5, cy: 239.5}   # RealSense-D435-like colour camera; L–V uses one focal length

background:
  kinds: [noise, clutter, gradient, dark]   # hvnet.data.synth.backgrounds procedural kinds
  beacon_colours: false       # false: background surfaces of the beacon's hue band get another hue; true: interference

sensor:                       # hvnet.data.synth.scenes conventions (read noise σ from the lighting preset)
  noise_scale: 1.0
  psf_sigma_px: 0.6           # optics blur
  depth_sigma_at_1m: 1.0      # mm, grows with z²
  depth_dropout: 0.002
  exposure_frac: 0.5          # motion blur = image motion during half a frame

pipeline:
  radius_mm: null             # null: the plug's beacon radius (44.5 mm, hvnet.data.synth.objects.PLUG_BEACON_RADIUS_MM)
  center_mode: centroid       # centroid | box: C from the target mask (ground truth here; the paper: a YOLOv3 box)
  center_window: 3            # depth median over a (2w+1)² window
  axis_offset_mm: null        # seen surface → axis along the ray; null: the plug radius (43 mm)
  roi_margin_frac: 0.05       # detector box = mask box grown by this × its size + roi_margin_px
  roi_margin_px: 4
  region: box                 # box (the paper: segment inside the detector box) | mask (inside the target mask too)

extraction:                   # hvnet.baselines.lv.extraction.ExtractionParams
  hue: [18, 33]               # T₁, T₂ on OpenCV's hue (0 … 179); the beacon is hue ≈ 24 (30 when saturated)
  saturation: [90, 255]
  value: [30, 255]
  min_pixels: 10
  rho_px: 1.0
  theta_deg: 1.0              # PPHT angle bins (0.5° lost 1-px-wide lines: its walk along a bin's line drifts off)
  min_votes_frac: 0.08        # × the box's longer side (floor min_votes_px)
  min_votes_px: 8
  min_length_frac: 0.15
  min_length_px: 10.0
  max_gap_px: 4.0
  fill_holes: true            # ours: fill pinholes of the segmentation before thinning (false: the paper as described)
  slope_tol_deg: 5.0          # the paper's "segments of similar slope"
  max_offset_frac: 0.1        # ours: … and near the longest one's line (× the box's longer side); null: slope only
  fit: endpoints              # endpoints (the paper: LS through the 2n segment ends) | band (ours: the band's centre line)

success:                      # Table 1: a frame's line counts when it lies on the beacon:
  max_angle_deg: 3.0          # direction within this of the true centre line's,
  band_frac: 0.5              # both true ends within this × the beacon's image width f·12 mm/z of L (on the stripe),
  min_offset_px: 1.0          # but at least this many pixels

table1:                       # §4.1: 300 frames × 3 repetitions per depth × light, the plug "shaken"
  frames: 300
  repetitions: 3
  depths_mm: [480, 790, 1100]
  lights: [weak, normal, strong]
  offset_mm: [60.0, 40.0]     # |x|, |y| of the rest position
  motion:                     # amplitudes and periods (frames at 30 frames/s), phases random per sequence
    theta_deg: 60.0           # turning about the axis (the beacon at every angle the paper describes)
    theta_period: 150
    phi_deg: 15.0             # pendulum in the image plane
    phi_period: 48
    psi_deg: 5.0              # pendulum towards the camera
    psi_period: 62
    xyz_mm: [40.0, 20.0, 30.0]
    xyz_period: [90, 110, 130]

static:                       # §4.2: static scenes, 100 valid frames averaged per row
  valid_frames: 100
  max_frames: 300             # give up a row after this many frames
  light: normal
  depth_mm: [550.0, 850.0]    # the plug's rest depth, drawn per row
  offset_mm: [60.0, 40.0]     # |x|, |y|, drawn per row

table2: {theta_deg: [10, -10, 20, -20, 30, -30, 40, -40, 50, -50]}
table3: {phi_deg: [10, -10, 20, -20, 30, -30]}
table4: {theta_phi_deg: [[0, 0], [10, -10], [-10, 10], [20, -20], [-20, 20], [30, -30], [-30, 30]]}

extension:                    # ours (§6 future work): the rotation ψ about X_C
  psi_deg: [-30, -20, -10, -5, 5, 10, 20, 30]
  theta_deg: 20.0
  phi_deg: -10.0
  valid_frames: 50

smoke_sizes:                  # smoke: true merges each node over the node of the same name above
  table1: {frames: 6, repetitions: 1, depths_mm: [790], lights: [normal]}
  static: {valid_frames: 4, max_frames: 12}
  table2: {theta_deg: [20, -20]}
  table3: {phi_deg: [10, -10]}
  table4: {theta_phi_deg: [[0, 0], [20, -20]]}
  extension: {psi_deg: [-10, 10], valid_frames: 4}

hydra:
  run:
    dir: outputs/beacon/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/beacon/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: beacon
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
