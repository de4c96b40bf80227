# The HVNet paper (Information 2022) §3.2: L_total = L_vf + L_sg + L_hm (all weights 1); PVNet: the first two.
# hvnet.engine.settings.LossSettings reads this group.
# Terms a model does not produce (heatmap for PVNet) or a stage does not train are left out.
weights:
  vector_field: 1.0
  proxy_voting: 0.0     # > 0: DPVL (Yu et al. 2020), px from each keypoint to each object pixel's predicted line
  segmentation: 1.0
  heatmap: 1.0
  keypoint: 0.0         # > 0 with model.voting.mode=soft: L1 on the voted keypoints (differentiable Hough)
  localizer: 1.0        # zoom-in pass 1: BCE + soft Dice of the localiser's whole-frame mask (a model without one: no term)
vector_field_beta: 1.0  # smooth-L1 transition (PVNet: 1)
heatmap_reduction: mean # mean (per pixel) | per_keypoint (the paper's per-map sum, averaged) | sum
# Why mean by default: with the paper's per-map sum the heatmap term starts at
# prior² · H · W (≈ 770 at 240×320 with prior 0.1) against ≈ 0.3 + 0.7 for the
# other two (the values logged in a 240×320 run): the sum is then ~99.9 %
# heatmap term; experiment=hvnet_paper (or its alias seed001) keeps the paper's per-map sum.
