epochs: 20                  # ≥ 1 (every numeric key is type- and range-checked before any work, naming the key)
time_budget_min: null       # stop once this many minutes have passed (mid-epoch on one process; after the epoch under DDP), then validate and save
limit_train_batches: null   # at most this many steps per epoch (null: the whole epoch)
limit_val_batches: null
shuffle: true               # false: the same order every epoch (debug=overfit)
val_every: 1                # validate every N epochs (and after the last)
device: auto                # auto: cuda if available, else cpu | cpu | cuda | cuda:1
devices: 1                  # > 1: DistributedDataParallel with N processes spawned from this job
dist_backend: auto          # auto: nccl on GPU, gloo on CPU
dist_port: null             # TCP port for the spawned group (null: a free one)
amp: false                  # autocast: bf16 on CPU (fast only on AVX-512/AMX CPUs), fp16 + GradScaler on CUDA
amp_dtype: auto             # auto | bf16 | fp16
channels_last: false        # NHWC memory format (CPU timings: docs/BENCHMARKS.md, "Models and voting layers")
threads: null               # torch intra-op threads (null: torch's default)
grad_clip: null             # max gradient norm (PVNet: 40)
freeze_stage1: true         # stage=confidence: frozen stage 1 (false: fine-tuned with all loss terms)
ckpt_every: 1               # write checkpoints/last.pt every N epochs (and after the last epoch)
resume: false               # continue from checkpoints/last.pt in out_dir (model, optimiser, scheduler, RNG, epoch);
                            # a run already at trainer.epochs is reported and left as it is; a changed architecture
                            # (model.*, stage, smoke.confidence_channels) is refused, naming each setting that differs
monitor: val/add_s_recall   # best.pt: the checkpoint with the best value of this validation metric
                            # (val/<one of hvnet.engine.settings.VAL_METRICS> or val/loss/<term | total>)
monitor_mode: max
monitor_tiebreak: val/kp_err_px   # decides equal monitor values (e.g. recall 0 early on); null: the first one stays
monitor_tiebreak_mode: min
deterministic: false        # torch.use_deterministic_algorithms (slower; exact reruns on GPU)
progress: true              # tqdm bars (epoch and step)
sync_batchnorm: auto        # auto: SyncBatchNorm only for DDP on GPUs (plain BatchNorm on CPU)
ema_decay: null             # a number in (0, 1), e.g. 0.999: validate, keep (best.pt / last.pt) and export an exponential
                            # moving average of the weights (hvnet.engine.ema: ramped in over the first steps); null: off
