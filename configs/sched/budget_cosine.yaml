# Cosine annealing over the run's progress, max(steps / (epochs x steps per epoch), time / time budget):
# the rate reaches eta_min when the epochs or trainer.time_budget_min run out, whichever comes first,
# stepped after every optimiser step (hvnet.engine.schedule.BudgetCosine).  cosine.yaml anneals over
# trainer.epochs only: a run the time budget stops early never reaches its low rates.
_target_: hvnet.engine.schedule.BudgetCosine
_partial_: true
eta_min: 1.0e-6
warmup: 0.0               # fraction of the progress spent ramping up linearly from lr / 10 (0: none)
