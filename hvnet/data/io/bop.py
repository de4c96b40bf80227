"""BOP datasets: read (:class:`BopReader`) and write (:class:`BopWriter`, :func:`write_models`).

The public facade of three modules: :mod:`hvnet.data.io.bop_reader` (reading: the reader,
the ``parse_*`` / ``read_*`` functions, image and mask lookups),
:mod:`hvnet.data.io.bop_gt_info` (``scene_gt_info.json`` entries computed from masks) and
:mod:`hvnet.data.io.bop_writer` (the writer, ``write_*``).  Import from here.

Layout (bop_toolkit ``docs/bop_datasets_format.md``; ``datasets/README.md``)::

    ROOT/camera.json                      optional: fx, fy, cx, cy, width, height, depth_scale
    ROOT/keypoints_3d.json                optional (hvnet): {"obj_id": [[x, y, z], ...]} mm, centre last
    ROOT/models/obj_{obj_id:06d}.ply      mm; models_info.json beside them
    ROOT/{split}/{scene_id:06d}/
        rgb/{im_id:06d}.png (or .jpg)     8-bit RGB
        depth/{im_id:06d}.png             optional, uint16 × depth_scale = mm
        mask/{im_id:06d}_{gt:06d}.png     optional full silhouette; mask_visib/ the visible part
        scene_camera.json                 {im_id: {cam_K (row-major 9), depth_scale[, cam_R_w2c, cam_t_w2c]}}
        scene_gt.json                     {im_id: [{cam_R_m2c (row-major 9), cam_t_m2c (3, mm), obj_id}, ...]}
        scene_gt_info.json                optional: bbox_obj, bbox_visib, px_count_*, visib_fract

Conventions: docs/ARCHITECTURE.md §1 (mm, ``X_cam = R_m2c @ X_model + t_m2c``, OpenCV camera,
pixel centres at integers).  Bounding boxes are BOP's ``[x, y, w, h]`` with
``w = x_max − x_min`` (not + 1) over the mask's pixel coordinates, ``[-1, -1, -1, -1]``
when empty.

When a scene has no masks, the reader renders them (:mod:`hvnet.data.render`):
the full silhouette by ``render`` of the object alone, the visible mask by
``render_scene`` of *all* annotated objects of the image (each pixel goes to the
nearest one) and, when the image has a depth file, BOP's depth test against it
(:func:`depth_visible`: visible where the rendered surface is at most
:data:`VISIB_DELTA_MM` = 15 mm behind the recorded depth, or nothing was measured).
Without depth only the annotated objects occlude, and the rendered visible mask
errs both ways against BOP's depth-tested ``px_count_visib``: on LM-O's 1 162 test
instances it is 1.047× at the median, from 0.42× to 10.95× — larger where an
un-annotated object or clutter occludes (LM-O's benchvise is in the scene but not
in its ``scene_gt.json``), smaller where BOP's test (each object rendered alone)
counts pixels of an annotated occluder within the tolerance, or without a depth
measurement, as visible (measured in ``tests/data/test_bop.py``).

numpy + OpenCV + json only (no torch).
"""

from __future__ import annotations

from hvnet.data.io.bop_gt_info import VISIB_DELTA_MM, bbox_from_mask, depth_visible, gt_entries_for_image, gt_info_entry
from hvnet.data.io.bop_reader import (
    DEPTH_EXTS,
    RGB_EXTS,
    BopAnnotation,
    BopFormatError,
    BopImage,
    BopReader,
    cached_mesh,
    consensus_size,
    find_image,
    image_size,
    mask_filename,
    parse_camera_entry,
    parse_gt_entry,
    parse_gt_info_entry,
    read_camera_json,
    read_image,
    read_keypoints_json,
    read_mask,
    read_scene_camera,
    read_scene_gt,
    read_scene_gt_info,
    read_split_file,
    scene_images,
)
from hvnet.data.io.bop_writer import (
    BopWriter,
    depth_scale_for,
    write_camera_json,
    write_image_files,
    write_json_atomic,
    write_models,
    write_scene_json,
)

__all__ = [
    "BopFormatError",
    "BopAnnotation",
    "BopImage",
    "BopReader",
    "BopWriter",
    "RGB_EXTS",
    "DEPTH_EXTS",
    "parse_camera_entry",
    "parse_gt_entry",
    "parse_gt_info_entry",
    "read_scene_camera",
    "read_scene_gt",
    "read_scene_gt_info",
    "read_camera_json",
    "read_split_file",
    "read_keypoints_json",
    "image_size",
    "consensus_size",
    "scene_images",
    "read_image",
    "read_mask",
    "find_image",
    "bbox_from_mask",
    "gt_info_entry",
    "gt_entries_for_image",
    "depth_visible",
    "VISIB_DELTA_MM",
    "depth_scale_for",
    "write_image_files",
    "write_scene_json",
    "write_models",
    "write_camera_json",
    "write_json_atomic",
    "mask_filename",
    "cached_mesh",
]
