"""The one record every dataset reader hands to training: :class:`Sample`.

Readers (BOP, LINEMOD/PVNet layout, synthetic) expose ``len(reader)``,
``reader.get_sample(i) -> Sample`` and ``reader.keypoints_3d(obj_id) -> (K, 3)``;
the torch dataset (targets + augmentation) only sees this protocol.
Conventions: README "Conventions" (mm, ``X_cam = R_m2c @ X_model + t_m2c``,
OpenCV camera, pixels (x, y)).  numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from hvnet.common.checks import (
    as_float_array,
    check_camera_matrix,
    check_rotation,
    check_shape,
    check_translation,
)

__all__ = ["Sample", "SampleSource"]


@dataclass
class Sample:
    """One annotated object instance in one image.

    rgb: (H, W, 3) uint8.  mask: (H, W) bool, the object's *visible* pixels.
    K: (3, 3).  R_m2c: (3, 3).  t_m2c: (3,) mm.  obj_id: BOP object id.
    depth: (H, W) float32 mm (0 = no measurement) or None.
    mask_full: (H, W) bool full silhouette (ignoring occlusion) or None.
    source: where it came from (file paths / ids), used in every error message.
    """

    rgb: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    obj_id: int
    depth: np.ndarray | None = None
    mask_full: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = f" ({self.source})" if self.source else ""
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb{where}: expected (H, W, 3) uint8, got shape {rgb.shape} dtype {rgb.dtype}")
        h, w = rgb.shape[:2]
        mask = np.asarray(self.mask)
        check_shape(mask, (h, w), f"mask{where}")
        self.mask = mask.astype(bool, copy=False)
        if self.mask_full is not None:
            self.mask_full = check_shape(np.asarray(self.mask_full), (h, w), f"mask_full{where}").astype(
                bool, copy=False
            )
        if self.depth is not None:
            self.depth = check_shape(as_float_array(self.depth, f"depth{where}", np.float32), (h, w), f"depth{where}")
        self.K = check_camera_matrix(self.K, f"K{where}")
        self.R_m2c = check_rotation(self.R_m2c, f"R_m2c{where}")
        self.t_m2c = check_translation(self.t_m2c, f"t_m2c{where}")
        self.obj_id = int(self.obj_id)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])


class SampleSource(Protocol):
    """What a reader offers the training pipeline."""

    def __len__(self) -> int: ...

    def get_sample(self, index: int) -> Sample: ...

    def keypoints_3d(self, obj_id: int) -> np.ndarray: ...
