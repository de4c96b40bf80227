# PVNet (Peng et al., CVPR 2019): ResNet18 vector-field stage + RANSAC voting.
# One object: hvnet.models.PVNet (hvnet/models/assemblies.py).  Stage 1 equals
# configs/model/hvnet.yaml's so the two assemblies share a stage-1 checkpoint;
# the original PVNet decoder is `model.stage1.decoder_res_blocks=0 model.stage1.seg_channels=2`.
_target_: hvnet.models.PVNet
num_keypoints: 9
keypoints_3d: null
norm: batch                 # batch | group: every BatchNorm as GroupNorm (hvnet.models.norm: batch-size independent)
localizer:                  # zoom-in pass 1 (hvnet.models.localizer.Localizer): whole-frame segmentation → the box
  enabled: true             # false: no localiser (whole-frame models, data.zoom.enabled=false)
  input_size: [120, 160]    # (H, W) the frame is resized to (480×640 / 4)
  channels: [16, 32, 64]    # widths at strides 2, 4, 8
backbone:
  weights: null             # LOCAL torchvision resnet18 state_dict (.pth); null = random init
  output_stride: 8
stage1:                     # hvnet.models.VectorFieldStage
  seg_channels: 1
  fc_dim: 256
  decoder_channels: [128, 64, 32, 32]
  decoder_res_blocks: 1
  normalize_vectors: false
  pad_mode: replicate
  input_scale: 1.0
voting:                     # hvnet.pose.RansacParams fields (hvnet.voting.ransac_voting parameters)
  num_hypotheses: 128
  inlier_threshold: 0.99
  seed: 0
  max_rounds: 20
  confidence: 0.99
  max_pixels: 2048
  mask_threshold: 0.5
  uncertainty_hypotheses: 4096   # PVNet's separate set for the covariance (0: the rounds' hypotheses)
  uncertainty_pixels: 512        # object pixels that score that set
