# hvnet export: checkpoint -> one self-contained ONNX file (weights, metadata, parity-checked).
#   hvnet export ckpt=outputs/train/.../checkpoints/best.pt output=model.onnx
#   hvnet export ckpt=best.pt output=model_int8.onnx precision=int8 parity.dataset=data/ring
#   hvnet export ckpt=best.pt output=pvnet.onnx variant=pvnet      # stage 1; RANSAC in the runtime
# Run the file with `hvnet infer --model model.onnx --image frame.png` (no torch needed).
# A zoom-in checkpoint (trained with data.zoom.enabled=true) exports to one file holding both passes:
# the localiser on the frame and the keypoint network on the S x S crop (dynamic shapes required);
# its parity images are whole frames with the object's box, checked on their crops and the frames.
ckpt: null                  # an hvnet checkpoint (hvnet.checkpoint format)
output: ${hydra:runtime.output_dir}/model.onnx
variant: null               # the graph's output contract. null: the model's own; keypoints (older name hvnet): the graph
                            # votes (HVNet: Hough voting); vector_field (pvnet): mask + vectors only (HVNet: stage 1)
precision: fp32             # fp32 | int8 (onnxruntime QDQ U8S8, the fp32 graph kept as <stem>.fp32.onnx) | fp16 (GPUs)
input_format: uint8         # uint8: RGB 0-255, normalisation in the graph | float32: RGB in [0, 1]
opset: 18                   # >= 18
include_voting: true        # keypoints graph: false exports only the fields (HVNet: mask / vectors / heatmaps)
dynamic: true               # symbolic batch, height, width (zoom-in: symbolic batch at the fixed crop and localiser
                            # sizes); false: fixed to the parity images (batch 1; whole-frame models only)
example_batch: 2            # trace batch (>= 2 so the exported batch stays dynamic)
pnp: null                   # the PnP variant the file recommends (metadata pnp: the runtime's default for it, hvnet eval's
                            # first column); null: the checkpoint's training config's pnp (the recipe's), else weighted
                            # (also for a variant other than the model's own: HVNet's stage 1 as a PVNet file)
mesh: null                  # PLY (mm) for the overlay's 3D box (default: the dataset's or the built-in object's);
                            # also rendered for parity when no dataset has images of the object
seed: 0
threads: null               # onnxruntime threads for the parity check (null: all cores)
progress: true

parity:                     # onnxruntime vs PyTorch on real images; a failure is an error
  enabled: true             # false: report only (never for files you ship)
  dataset: null             # a BOP dataset folder with images of the object; null: the checkpoint's training
                            # dataset (its config's data.root) while it exists, else renders of the object
                            # (the dataset's models/ mesh, the mesh above, or the built-in object)
  split: null               # null: the first of test, val, train, train_pbr
  num_images: 4
  image_size: null          # [H, W] of rendered images; null: the checkpoint's input size (zoom-in: its
                            # training frames' size, camera_size, else the localiser's input size)
  atol_fields: null         # max |Δ| of mask / vectors / heatmaps; null: 1e-4 (fp16: 2e-2)
  atol_px: 0.05             # keypoints
  max_near_tie_fraction: 0.05   # keypoints moved by an arg-max near tie (see hvnet/export/parity.py)

int8:                       # precision=int8
  num_calibration: 16       # calibration images (from parity.dataset or synthetic, disjoint from the parity ones;
                            # zoom-in: frames, each giving a crop and a localiser input)
  exclude: null             # Conv weight-name patterns kept fp32; null: the two output heads

hydra:
  run:
    dir: outputs/export/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/export/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: export
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
