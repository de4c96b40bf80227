# PVNet: milestones 20, 40, …, 220, γ 0.5 (stepped once per epoch).
_target_: torch.optim.lr_scheduler.MultiStepLR
_partial_: true
milestones: [20, 40, 60, 80, 100, 120, 140, 160, 180, 200, 220]
gamma: 0.5
