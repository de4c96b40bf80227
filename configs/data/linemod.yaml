# The original LINEMOD / PVNet layout (hvnet.data.io.linemod.LinemodReader; metres → mm).
defaults:
  - bop
  - _self_
_target_: hvnet.data.io.sources.linemod_source
obj_name: cat           # LINEMOD folder name (root/<obj_name>/JPEGImages, mask/, pose/, ...)
obj_id: null            # null: LINEMOD's id of obj_name
split: train            # train.txt / test.txt of the PVNet layout (null: all images)
# bop.yaml's BOP-only source keys, off: linemod_source takes none of them (a value set here is an error)
scenes: null
split_file: null
min_visib_fract: null
mask_source: null
val:
  split: test
