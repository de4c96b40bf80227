# HVNet (the HVNet paper, §3): ResNet18 vector-field stage + confidence net + Hough voting.
# One object: hvnet.models.HVNet (hvnet/models/assemblies.py); the nested blocks are
# its keyword arguments.  Stage 1 defaults equal configs/model/pvnet.yaml, so one
# stage-1 checkpoint serves both assemblies (PVNet.from_stage1 / HVNet.from_stage1).
_target_: hvnet.models.HVNet
num_keypoints: 9            # 8 surface / circle points + the centre (last)
keypoints_3d: null
localizer:                  # zoom-in pass 1 (hvnet.models.localizer.Localizer): whole-frame segmentation → the box
  enabled: true             # false: no localiser (whole-frame models, data.zoom.enabled=false)
  input_size: [120, 160]    # (H, W) the frame is resized to (480×640 / 4)
  channels: [16, 32, 64]    # widths at strides 2, 4, 8          # (K, 3) mm, model frame; set by the training run from the data
norm: batch                 # batch | group: every BatchNorm as GroupNorm (hvnet.models.norm: batch-size independent)
confidence_features: false  # also feed the stage-1 decoder features (32 ch) to the confidence net
backbone:
  weights: null             # LOCAL torchvision resnet18 state_dict (.pth); null = random init, nothing downloaded
  output_stride: 8          # 8: layer3/layer4 dilated 2/4 (PVNet); 16: layer4 dilated 2 (≈ 0.45× the FLOPs)
stage1:                     # hvnet.models.VectorFieldStage
  seg_channels: 1           # 1: sigmoid + BCE; 2: PVNet's softmax + CE
  fc_dim: 256
  decoder_channels: [128, 64, 32, 32]   # PVNet's widths at strides 8, 4, 2, 1
  decoder_res_blocks: 1     # HVNet §3.1 residual blocks after each fusion (0: PVNet's plain decoder)
  normalize_vectors: false  # raw head output (as PVNet); voting normalises
  pad_mode: replicate       # H, W padded right/bottom to a multiple of the output stride, outputs cropped
  input_scale: 1.0          # < 1: run on a downscaled image (lighter), outputs upsampled back
confidence:                 # hvnet.models.ConfidenceNet (in_channels derived: 2K + 1 [+ 32])
  channels: [32, 64, 128, 256]   # light variant: [16, 32, 64, 128]
  num_res_blocks: 2
  prior: 0.1                # initial heatmap value (head bias = logit(prior))
voting:                     # hvnet.voting.hough_voting keyword arguments
  num_seeds: 10
  mode: hard                # hard: arg-max (the paper); soft: differentiable local soft-argmax
  mask_threshold: 0.5
  candidates: 128           # top-M heatmap positions scored (null: every pixel, exact)
  border_margin: 0          # px the candidate grid extends beyond the image
  temperature: 0.5           # soft: weights ∝ score^(1/τ) (hvnet/voting/hough.py docstring)
  soft_radius: 4.0           # soft: px around the hard winner that enter the soft-argmax
