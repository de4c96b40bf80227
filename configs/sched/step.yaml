# The HVNet paper (Information 2022): lr halved every 20 epochs (stepped once per epoch).
_target_: torch.optim.lr_scheduler.StepLR
_partial_: true
step_size: 20
gamma: 0.5
