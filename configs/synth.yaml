# hvnet synth: render N images of one or more objects into a BOP dataset folder.
#   hvnet synth object=docking_ring num_images=200 out_dir=data/ring seed=0
#   hvnet synth object=[shore_plug,/path/obj.ply] lighting=random workers=2
#   hvnet synth object=/path/part.glb units=m           # OBJ, STL, glTF / GLB too; units: the file's length unit
#   hvnet synth object=docking_ring sequence=true        # the HVNet paper's 40-position approach
#   hvnet synth out_dir=data/ring append=true num_images=50   # 50 more images (ids after the last) in data/ring
#   hvnet synth out_dir=data/ring overwrite=true seed=1       # its scene rendered anew (the old run stays in hvnet_synth.json)
#   hvnet synth width=96 height=64                       # LINEMOD's camera scaled to 96×64
# The one place for these defaults: hvnet.data.synth.config.SynthConfig mirrors this file key
# for key (no defaults of its own) and rejects unknown or missing keys.
object: docking_ring          # docking_ring | docking_ring_ideal | shore_plug | PATH (.ply .obj .stl .glb .gltf) | a list (obj ids 1, 2, …)
units: mm                     # the mesh files' length unit: mm | cm | m | inch (glTF files are m); built-in objects are mm
num_images: 100
out_dir: ${hydra:runtime.output_dir}/dataset   # new or empty, or an hvnet synth dataset of the same objects (a new scene in it)
append: false                 # true: add images (new ids) to out_dir's hvnet synth dataset, new objects merged in
overwrite: false              # true: replace the images of the scene split/scene_id (else a scene with images is refused)
split: train
scene_id: 0
seed: 0
workers: 2                    # processes (0: one per core); the output does not depend on it
progress: true
render_backend: auto          # auto | egl | numpy
width: 640
height: 480
camera: {fx: 572.4114, fy: 573.57043, cx: 325.2611, cy: 242.04899}   # LINEMOD K (640×480); left so, scaled to width×height
dist_coeffs: null             # OpenCV's lens distortion k1 k2 p1 p2 [k3 …] (4, 5, 8, 12 or 14): render through it; scene_camera.json records it
depth_scale: auto             # mm per depth-PNG unit (BOP); auto: per image the smallest of 0.1, 0.2, 0.5, 1, … that fits uint16

poses:
  mode: sphere                # sphere: view sphere about view_axis (azimuth / elevation / in-plane ranges below; the
                              #   default elevation 15–89° sees one hemisphere)
                              # euler: an approach corridor (euler_deg)
                              # uniform: the full view sphere, a tumbling target: rotations uniform over SO(3)
                              #   (Shoemake's unit quaternions); distance and image position as below
                              # list: the poses of `file` as given, one image each (no drawing at all)
  euler_deg:                  # mode=euler: R = Rz(roll)·Ry(yaw)·Rx(pitch) (HVNet, Information 2022); identity = face-on
    pitch: [-30.0, 30.0]
    yaw: [-30.0, 30.0]
    roll: [-180.0, 180.0]
  view_axis: [0.0, 0.0, 1.0]  # view-sphere pole in the model frame (built-in objects: their face, -z)
  azimuth_deg: [0.0, 360.0]
  elevation_deg: [15.0, 89.0]
  inplane_deg: [-180.0, 180.0]
  distance_mm: null           # [near, far]; null: from image_fraction and the object's diameter
  image_fraction: [0.25, 0.7] # object diameter / image width
  center_jitter: 0.3          # image-position jitter, fraction of half the image size
  file: null                  # mode=list (used in any mode when set): a JSON list of {"R_m2c": 9 numbers, "t_m2c": 3
                              # numbers (mm)}, a BOP scene_gt.json (its first instance per image, by image id) or an
                              # .npz with R (N, 3, 3) and t (N, 3) mm: one image each

symmetries:                   # the object's symmetries, BOP models_info.json form (one object; written to models_info.json;
                              # they replace a built-in object's own): ADD-S and the canonical training labels use them
  discrete: []                # 4x4 row-major transforms, 16 numbers each (translation mm), identity implied
                              #   e.g. a 180° turn about z: [[-1,0,0,0, 0,-1,0,0, 0,0,1,0, 0,0,0,1]]
  continuous: []              # [{axis: [0, 0, 1], offset: [0, 0, 0]}]: every rotation about the axis (a cylinder's)

sequence: false               # HVNet (Information 2022) §4.2: camera moves along its own Z toward the object
sequence_cfg:
  steps: 40
  step_mm: 10.0
  start_t_mm: [20.0, -15.0, 1200.0]
  euler_deg: [15.0, -10.0, 30.0]   # (pitch, yaw, roll), the HVNet paper's order R = Rz·Ry·Rx

background:
  mode: procedural            # procedural | folder | none
  folder: null                # with mode=folder: images to crop backgrounds from
  kinds: null                 # subset of [noise, clutter, foil, gradient, dark]; null: all

lighting: normal              # weak | normal | strong (L–V, Sensors 2021) | halogen (HVNet, Information 2022) | random

distractors:
  count: [0, 3]               # random primitives per image (unannotated)
  size: [0.2, 0.6]            # × the object's diameter
  occluder_prob: 0.3          # probability of one primitive between camera and object
  meshes: []                  # mesh files (units as above) drawn instead of the primitives, each at its own
                              #   size and colours (e.g. a BOP models/ folder's other objects); []: primitives

noise:
  scale: 1.0                  # × the lighting preset's read noise σ
  shot: 0.0
  blur_prob: 0.3
  blur_sigma_max: 1.2
  motion_px_max: 4.0
  depth_sigma_at_1m: 1.0      # mm, grows with z²
  depth_dropout: 0.002

hydra:
  run:
    dir: outputs/synth/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/synth/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: synth
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
