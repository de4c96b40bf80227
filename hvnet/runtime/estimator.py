"""The onboard pose estimator: an exported ``.onnx`` file → 6D pose, with numpy, OpenCV and onnxruntime only.

``PoseEstimator(onnx_path).estimate(image_rgb, K=None) -> PoseResult``:

1. the image is checked (``(H, W, 3)`` uint8 RGB, at least ``min_size`` px each side)
   and laid out as the graph wants (``(1, 3, H, W)``; uint8, or float32 in [0, 1]);
2. the graph runs (onnxruntime).  ``variant = "hvnet"``: it holds the Hough voting of
   the HVNet paper (Information 2022) and returns keypoints, confidences and
   covariances; ``"pvnet"``: it returns the mask and the vector field and
   :func:`hvnet.runtime.ransac.ransac_voting_np` votes here (the parameters the
   checkpoint was trained with, from the metadata, as a :class:`~hvnet.pose.RansacParams`);
3. keypoints → pose by :func:`hvnet.pose.keypoints_to_pose`, the policy ``hvnet eval``
   uses too: ``"no_object"`` (fewer than ``min_mask_pixels`` object pixels),
   ``"too_few_keypoints"`` (fewer than 4 keypoints that are ``valid`` and have
   confidence ≥ ``min_confidence``), then PnP (:class:`~hvnet.pose.PnPSpec`: EPnP by
   default, weighted by the voting covariances floored at
   :data:`~hvnet.pose.COVARIANCE_FLOOR_PX2`, as ``hvnet eval``'s "weighted" variant,
   optional LM refinement and RANSAC); a solver failure or a pose behind the camera is
   ``"pnp_failed"`` (the message says why).

``PoseResult.R`` / ``.t`` are ``R_m2c`` (3, 3) and ``t_m2c`` (3,) mm (``X_cam = R X_model + t``)
when ``status == "ok"``, else None.  ``timings`` (ms): ``preprocess``, ``network`` (the graph,
Hough voting included for HVNet), ``voting`` (RANSAC, PVNet only), ``pnp``, ``total``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hvnet.common.checks import check_camera_matrix, check_int
from hvnet.pose.postprocess import (
    COVARIANCE_FLOOR_PX2,
    STATUSES,
    PnPSpec,
    RansacParams,
    floor_covariance,
    keypoints_to_pose,
)
from hvnet.runtime.metadata import ModelInfo, parse_metadata
from hvnet.runtime.ransac import ransac_voting_np
from hvnet.runtime.session import open_session

__all__ = ["PoseEstimator", "PoseResult", "open_session", "floor_covariance", "STATUSES", "COVARIANCE_FLOOR_PX2"]

_MAX_SIDE = 16384


@dataclass
class PoseResult:
    """One image's result (module docstring).

    R, t: ``R_m2c`` (3, 3), ``t_m2c`` (3,) mm, or None when ``status != "ok"``.
    keypoints: (K, 2) px [x, y] (all K, also those not used); confidences: (K,) in [0, 1];
    covariances: (K, 2, 2) px²; valid: (K,) the voting's flag; used: (K,) used by PnP.
    status: one of :data:`STATUSES`; message: why, when not ok.  timings: ms.
    """

    R: np.ndarray | None
    t: np.ndarray | None
    keypoints: np.ndarray
    confidences: np.ndarray
    status: str
    timings: dict
    covariances: np.ndarray | None = None
    valid: np.ndarray | None = None
    used: np.ndarray | None = None
    reprojection_error: float = math.inf
    mask_pixels: int = 0
    message: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict:
        """JSON-ready (lists, floats; ``R_m2c`` / ``t_m2c`` null when there is no pose)."""
        def arr(a):
            return None if a is None else np.asarray(a).tolist()
        return {
            "status": self.status, "message": self.message,
            "R_m2c": arr(self.R), "t_m2c": arr(self.t),
            "reprojection_error_px": None if not math.isfinite(self.reprojection_error) else self.reprojection_error,
            "keypoints": arr(self.keypoints), "confidences": arr(self.confidences),
            "valid": arr(self.valid), "used": arr(self.used), "mask_pixels": int(self.mask_pixels),
            "timings_ms": {k: round(float(v), 3) for k, v in self.timings.items()},
        }


class PoseEstimator:
    """Pose from one RGB image with an ``hvnet export`` file (module docstring).

    Args:
        onnx_path: the ``.onnx`` file; everything else (keypoints, object, camera,
            normalisation, voting parameters) is read from its metadata.
        providers: onnxruntime execution providers (None: CUDA when available, then CPU).
        threads: intra-op threads (None: onnxruntime's default).
        memory_pattern: onnxruntime's memory-pattern planner (off: lower peak memory, see :func:`open_session`).
        settings: the post-processing settings, keyword arguments of :meth:`configure`
            (``min_confidence``, ``min_mask_pixels``, ``pnp``, ``weighted``, ``refine``,
            ``ransac``, ``ransac_threshold_px``, ``voting``).
    """

    def __init__(self, onnx_path, providers=None, threads: int | None = None, *, memory_pattern: bool = False,
                 **settings):
        self.path = Path(onnx_path)
        self.session, self.providers = open_session(self.path, providers, threads, memory_pattern)
        self.info: ModelInfo = parse_metadata(self.session.get_modelmeta().custom_metadata_map, str(self.path))
        names = [o.name for o in self.session.get_outputs()]
        need = ("keypoints", "confidence", "covariance", "valid", "mask") if self.info.variant == "hvnet" else ("mask", "vectors")
        missing = [n for n in need if n not in names]
        if missing:
            raise ValueError(f"model: {self.path} ({self.info.variant}) lacks the outputs {missing} (has {names})")
        self._outputs = list(need)
        inp = self.session.get_inputs()
        if len(inp) != 1:
            raise ValueError(f"model: {self.path} has {len(inp)} inputs, expected one image input")
        self._input_name = inp[0].name
        self._static_hw = tuple(d if isinstance(d, int) else None for d in inp[0].shape[2:4])
        self.configure(**settings)

    def configure(self, *, min_confidence: float = 0.0, min_mask_pixels: int = 10, pnp: str = "epnp",
                  weighted: bool = True, refine: bool = False, ransac: bool = False,
                  ransac_threshold_px: float = 8.0, voting: Mapping | None = None) -> None:
        """Set the post-processing (statuses, PnP, RANSAC voting), checked; ``self.info`` must be set.

        min_confidence: keypoints below this confidence are not used for PnP.
        min_mask_pixels: fewer object pixels (mask > 0.5) → ``"no_object"``.
        pnp: ``"epnp"`` | ``"sqpnp"`` | ``"iterative"`` (:func:`hvnet.geometry.solve_pnp`).
        weighted: weight PnP by the voting covariances (replaces ``refine``).
        refine: LM refinement after the solver (unweighted).
        ransac: RANSAC PnP over the keypoints (threshold ``ransac_threshold_px``).
        voting: overrides of the RANSAC voting parameters (PVNet variant; fields of
            :class:`~hvnet.pose.RansacParams`).

        Sets ``pnp_spec`` (:class:`~hvnet.pose.PnPSpec`), ``min_confidence``,
        ``min_mask_pixels``, ``voting`` (the metadata's voting arguments with ``voting``
        applied) and ``ransac_params`` (PVNet variant; None for HVNet, whose graph votes).
        A subclass with another :meth:`predict` (e.g. a torch model, for benchmarks) calls this."""
        if not 0.0 <= float(min_confidence) <= 1.0:
            raise ValueError(f"min_confidence: expected a value in [0, 1], got {min_confidence}")
        self.pnp_spec = PnPSpec(method=pnp, refine=bool(refine), weighted=bool(weighted), ransac=bool(ransac),
                                ransac_threshold_px=ransac_threshold_px)
        self.min_confidence = float(min_confidence)
        self.min_mask_pixels = check_int(min_mask_pixels, "min_mask_pixels", 0)
        self.voting = {**self.info.voting, **dict(voting or {})}
        self.ransac_params: RansacParams | None = (
            RansacParams.from_mapping(self.voting) if self.info.variant == "pvnet" else None)

    _configure = configure  # the former private name

    # ------------------------------------------------------------------ checks

    def check_image(self, image_rgb) -> np.ndarray:
        """The image as (H, W, 3) uint8, or a ValueError saying what is wrong with it."""
        img = image_rgb
        if not isinstance(img, np.ndarray):
            raise ValueError(f"image_rgb: expected a numpy array (H, W, 3) uint8 RGB, got {type(img).__name__}")
        if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
            raise ValueError(f"image_rgb: got a single-channel (grayscale) image of shape {img.shape}; the model "
                             "needs RGB (H, W, 3) — convert with cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)")
        if img.ndim != 3 or img.shape[2] != 3:
            hint = " (RGBA? drop the alpha channel: img[..., :3])" if img.ndim == 3 and img.shape[2] == 4 else ""
            raise ValueError(f"image_rgb: expected shape (H, W, 3) RGB, got {img.shape}{hint}")
        if img.dtype != np.uint8:
            raise ValueError(f"image_rgb: expected dtype uint8 (RGB 0-255), got {img.dtype}; a float image in "
                             "[0, 1] needs (img * 255).round().astype(np.uint8)")
        h, w = img.shape[:2]
        lo = self.info.min_size
        if min(h, w) < lo or max(h, w) > _MAX_SIDE:
            raise ValueError(f"image_rgb: size {h}x{w} is outside what the model takes "
                             f"(each side {lo}…{_MAX_SIDE} px)")
        sh, sw = self._static_hw
        if (sh is not None and sh != h) or (sw is not None and sw != w):
            raise ValueError(f"image_rgb: size {h}x{w}, but {self.path.name} was exported for {sh}x{sw} only")
        return img

    def camera(self, K=None) -> np.ndarray:
        """``K`` checked (finite, positive focal lengths, last row [0, 0, 1]), or the metadata's camera."""
        if K is None:
            if self.info.camera_K is None:
                raise ValueError(f"K: {self.path.name} carries no camera matrix; pass K (3, 3) (or --camera K.json)")
            return self.info.camera_K
        return check_camera_matrix(K, "K")

    # ------------------------------------------------------------------ inference

    def _input_tensor(self, img: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(img.transpose(2, 0, 1)[None])  # (1, 3, H, W)
        return x if self.info.input_format == "uint8" else x.astype(np.float32) / np.float32(255.0)

    def predict(self, image_rgb) -> dict:
        """Keypoints of one image without PnP: ``keypoints (K, 2)``, ``confidence (K,)``,
        ``covariance (K, 2, 2)``, ``valid (K,)``, ``mask (H, W)`` probability, ``timings`` (ms)."""
        t0 = time.perf_counter()
        x = self._input_tensor(self.check_image(image_rgb))
        t1 = time.perf_counter()
        outs = dict(zip(self._outputs, self.session.run(self._outputs, {self._input_name: x})))
        t2 = time.perf_counter()
        mask = outs["mask"][0, 0]
        if self.info.variant == "hvnet":
            res = {"keypoints": outs["keypoints"][0].astype(np.float64),
                   "confidence": outs["confidence"][0].astype(np.float64),
                   "covariance": outs["covariance"][0].astype(np.float64), "valid": outs["valid"][0].astype(bool)}
        else:
            v = ransac_voting_np(mask, outs["vectors"][0], self.ransac_params)
            res = {"keypoints": v["keypoints"], "confidence": v["inlier_ratio"], "covariance": v["covariance"],
                   "valid": v["valid"]}
        t3 = time.perf_counter()
        res["mask"] = mask
        res["timings"] = {"preprocess": 1e3 * (t1 - t0), "network": 1e3 * (t2 - t1), "voting": 1e3 * (t3 - t2)}
        return res

    def estimate(self, image_rgb, K=None) -> PoseResult:
        """Pose of the model's object in one (H, W, 3) uint8 RGB image; ``K`` (3, 3) or the exported camera."""
        t0 = time.perf_counter()
        K = self.camera(K)
        p = self.predict(image_rgb)
        timings = p["timings"]
        kp, conf, cov, valid = p["keypoints"], p["confidence"], p["covariance"], p["valid"]
        mask_px = int(np.count_nonzero(p["mask"] > 0.5))
        est = keypoints_to_pose(kp, self.info.keypoints_3d, K, valid=valid, confidence=conf, covariance=cov,
                                spec=self.pnp_spec, min_confidence=self.min_confidence, mask_pixels=mask_px,
                                min_mask_pixels=self.min_mask_pixels)
        timings["pnp"] = 1e3 * est.time_pnp_s
        timings["total"] = 1e3 * (time.perf_counter() - t0)
        return PoseResult(R=est.R, t=est.t, keypoints=kp, confidences=conf, status=est.status, timings=timings,
                          covariances=cov, valid=valid, used=est.used, reprojection_error=est.reprojection_error,
                          mask_pixels=mask_px, message=est.message)
