# @package _global_
# A model a CPU trains in minutes: output stride 16, narrow confidence net, 96×96 crops.
model:
  backbone: {output_stride: 16}
data:
  input_size: [96, 96]
  zoom: {size: 96}
  batch_size: 8
