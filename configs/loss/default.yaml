# Seed 001 §3.2: L_total = L_vf + L_sg + L_hm (all weights 1); PVNet: the first two.
# Terms a model does not produce (heatmap for PVNet) or a stage does not train are left out.
weights:
  vector_field: 1.0
  segmentation: 1.0
  heatmap: 1.0
  keypoint: 0.0         # > 0 with model.voting.mode=soft: L1 on the voted keypoints (differentiable Hough)
vector_field_beta: 1.0  # smooth-L1 transition (PVNet: 1)
heatmap_reduction: per_keypoint   # mean | per_keypoint (the paper's per-map sum, averaged) | sum
