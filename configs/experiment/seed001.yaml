# @package _global_
# The HVNet paper's recipe (Information 2022) under its older name: configs/experiment/hvnet_paper.yaml.
defaults:
  - hvnet_paper
