"""How a camera frame maps onto the network's input, and back (numpy + OpenCV only).

A frame of ``(H, W)`` px is resized to the network input ``(h, w)``; the scale factors
``sx = W / w`` and ``sy = H / h`` are exact (per axis, after the rounding of ``h``, ``w``) and
pixel centres stay pixel centres (docs/ARCHITECTURE.md §1: pixel (col, row) is the point
(x, y) = (col, row)):

    x_frame = (x_net + 0.5) · sx − 0.5,        y_frame = (y_net + 0.5) · sy − 0.5

so a camera ``K`` of the frame is ``A K`` for the network input, with
``A = [[1/sx, 0, 0.5/sx − 0.5], [0, 1/sy, 0.5/sy − 0.5], [0, 0, 1]]``, and a PnP on the
network's keypoints with ``A K`` gives the pose a PnP on the frame's keypoints with ``K``
gives.  :class:`PoseEstimator <hvnet.runtime.PoseEstimator>` uses it to run huge frames at
the model's working resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["FrameScale"]


@dataclass(frozen=True)
class FrameScale:
    """frame: (H, W) px of the camera frame; network: (h, w) px of the network input."""

    frame: tuple[int, int]
    network: tuple[int, int]

    def __post_init__(self):
        for name in ("frame", "network"):
            size = tuple(int(v) for v in getattr(self, name))
            if len(size) != 2 or min(size) < 1:
                raise ValueError(f"{name}: expected (H, W) px ≥ 1, got {getattr(self, name)!r}")
            object.__setattr__(self, name, size)

    @property
    def sx(self) -> float:
        """Frame pixels per network pixel along x."""
        return self.frame[1] / self.network[1]

    @property
    def sy(self) -> float:
        """Frame pixels per network pixel along y."""
        return self.frame[0] / self.network[0]

    @property
    def identity(self) -> bool:
        return self.frame == self.network

    def resize(self, image: np.ndarray) -> np.ndarray:
        """The frame (H, W, C) resized to the network input (h, w, C): pixel-area averaging
        (``cv2.INTER_AREA``, alias-free when shrinking); the frame itself when sizes agree."""
        if self.identity:
            return image
        h, w = self.network
        return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)

    def camera_to_network(self, K) -> np.ndarray:
        """(3, 3) camera of the frame → the camera of the network input (``A K``, module docstring)."""
        return self._network_from_frame() @ np.asarray(K, dtype=np.float64)

    def points_to_frame(self, points) -> np.ndarray:
        """(N, 2) px [x, y] in the network input → the frame's pixels."""
        p = np.asarray(points, dtype=np.float64)
        return (p + 0.5) * np.array([self.sx, self.sy]) - 0.5

    def covariances_to_frame(self, cov) -> np.ndarray:
        """(N, 2, 2) px² in the network input → the frame's px² (``S Σ S``, ``S = diag(sx, sy)``)."""
        s = np.array([self.sx, self.sy])
        return np.asarray(cov, dtype=np.float64) * s[:, None] * s[None, :]

    def _network_from_frame(self) -> np.ndarray:
        ax, ay = 1.0 / self.sx, 1.0 / self.sy
        return np.array([[ax, 0.0, 0.5 * ax - 0.5], [0.0, ay, 0.5 * ay - 0.5], [0.0, 0.0, 1.0]])
