# hvnet train: a plain training loop (hvnet/engine/train.py, adapter hvnet/apps/train.py) for HVNet or PVNet.
#   hvnet train data=bop data.root=DIR data.split=train data.obj_id=1 model=hvnet
#   hvnet train experiment=hvnet_paper data.root=DIR      # the HVNet paper's recipe (alias: experiment=seed001; Adam, lr 1e-3 halved / 20 epochs, 300 epochs)
#   hvnet train experiment=pvnet model=pvnet data.root=DIR  # PVNet's recipe (240 epochs, milestones 20…220, γ 0.5, clip 40)
#   hvnet train stage=stage1 ... ; hvnet train stage=confidence init_ckpt=RUN/checkpoints/best.pt ...   # stage-wise
#   hvnet train debug=smoke                                # a few CPU steps on a tiny dataset it makes itself
#   hvnet train trainer.devices=2 ...                      # DDP (gloo on CPU, NCCL on GPU); or torchrun -m hvnet train
# Outputs (Hydra's run dir, the working directory is not changed): checkpoints/last.pt,
# checkpoints/best.pt, tb/ (TensorBoard events), train.log, metrics.json, .hydra/config.yaml.
defaults:
  - data: bop
  - model: hvnet
  - loss: default
  - optim: adam
  - sched: step
  - trainer: default
  - logger: tensorboard
  - _self_
  - experiment: null
  - debug: null

seed: 0
out_dir: ${hydra:runtime.output_dir}
stage: joint            # joint: all terms | stage1: vector field + mask only | confidence: heatmaps on stage 1 (trainer.freeze_stage1)
init_ckpt: null         # weights to start from (e.g. a stage-1 run's best.pt for stage=confidence); not a resume
pnp: weighted           # the PnP variant the run's exported file recommends (metadata pnp: the runtime's default for it,
                        # hvnet eval's first column); a name of hvnet.pose.PNP_VARIANTS (weighted, epnp, epnp_refine, sqpnp, ransac,
                        # ransac_weighted: weighs by each keypoint's error spread at the validation that saved best.pt;
                        # weighted_mask: the weighted pose fitted to the network's mask too, for coplanar keypoints;
                        # ransac_weighted_mask: ransac_weighted's pose fitted to its inliers and the mask from both sides)
smoke: null             # set by debug=smoke: {object, num_images, width, height, confidence_channels}

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: train
    chdir: false
  callbacks:
    output_folder:            # the run folder made and tried before Hydra writes there (read-only: one line, exit 2)
      _target_: hvnet.apps.hydra_output.OutputFolderCheck
