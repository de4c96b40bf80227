"""The onboard pose estimator: an exported ``.onnx`` file → 6D pose, with numpy, OpenCV and onnxruntime only.

``PoseEstimator(onnx_path).estimate(image_rgb, K=None) -> PoseResult``:

1. the image is checked (``(H, W, 3)`` uint8 RGB, at least ``min_size`` px each side)
   and laid out as the graph wants (``(1, 3, H, W)``; uint8, or float32 in [0, 1]);
2. the graph runs (onnxruntime).  ``variant = "hvnet"``: it holds seed 001's Hough
   voting and returns keypoints, confidences and covariances; ``"pvnet"``: it returns
   the mask and the vector field and :func:`hvnet.runtime.ransac.ransac_voting_np` votes
   here (the parameters the checkpoint was trained with, from the metadata);
3. statuses before PnP: ``"no_object"`` (fewer than ``min_mask_pixels`` object pixels),
   ``"too_few_keypoints"`` (fewer than 4 keypoints that are ``valid`` and have
   confidence ≥ ``min_confidence``);
4. PnP (:func:`hvnet.geometry.solve_pnp`, torch-free): EPnP by default, weighted by the
   voting covariances (their eigenvalues floored at 1/12 px², the variance of a
   position uniform in a pixel, as ``hvnet eval``'s "weighted" variant), optional LM
   refinement and RANSAC; a solver failure or a pose behind the camera is
   ``"pnp_failed"`` (the message says why).

``PoseResult.R`` / ``.t`` are ``R_m2c`` (3, 3) and ``t_m2c`` (3,) mm (``X_cam = R X_model + t``)
when ``status == "ok"``, else None.  ``timings`` (ms): ``preprocess``, ``network`` (the graph,
Hough voting included for HVNet), ``voting`` (RANSAC, PVNet only), ``pnp``, ``total``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hvnet.common.checks import check_camera_matrix
from hvnet.runtime.metadata import ModelInfo, parse_metadata
from hvnet.runtime.ransac import ransac_voting_np

__all__ = ["PoseEstimator", "PoseResult", "open_session", "floor_covariance", "STATUSES", "COVARIANCE_FLOOR_PX2"]

STATUSES = ("ok", "no_object", "too_few_keypoints", "pnp_failed")
#: Smallest covariance eigenvalue (px²) used as a PnP weight: a position uniform within one pixel.
COVARIANCE_FLOOR_PX2 = 1.0 / 12.0
_MAX_SIDE = 16384


def floor_covariance(cov, floor: float = COVARIANCE_FLOOR_PX2) -> np.ndarray:
    """(N, 2, 2) covariances → symmetric, eigenvalues ≥ ``floor`` (a zero RANSAC spread stays usable)."""
    sym = 0.5 * (np.asarray(cov, dtype=np.float64) + np.swapaxes(cov, -1, -2))
    vals, vecs = np.linalg.eigh(sym)
    return np.einsum("nij,nj,nkj->nik", vecs, np.maximum(vals, floor), vecs)


def _providers(providers) -> list[str]:
    import onnxruntime as ort

    available = ort.get_available_providers()
    if providers is None:
        return [p for p in ("CUDAExecutionProvider",) if p in available] + ["CPUExecutionProvider"]
    providers = [providers] if isinstance(providers, str) else list(providers)
    unknown = [p for p in providers if p not in available]
    if unknown or not providers:
        raise ValueError(f"providers: {unknown or providers} not available in this onnxruntime; available: {available}")
    return providers


def open_session(path, providers=None, threads: int | None = None, memory_pattern: bool = False):
    """``(onnxruntime.InferenceSession, providers used)`` for ``path``.

    threads: intra-op threads (None: onnxruntime's default, all cores).  memory_pattern:
    onnxruntime's memory-pattern planner (one pre-planned block per input shape); off by
    default: on the 480×640 HVNet graph it raised the peak RSS from 600 to 1001 MB at no
    measurable speed gain (docs/BENCHMARKS.md).  Raises
    ``FileNotFoundError`` for a missing file, ``ValueError`` for a file onnxruntime
    cannot load (corrupt, truncated, not ONNX) — the message names the file."""
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(2, "ONNX model not found", str(path))
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.enable_mem_pattern = bool(memory_pattern)
    if threads is not None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads: expected a positive integer or None, got {threads!r}")
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
    provs = _providers(providers)
    try:
        sess = ort.InferenceSession(str(path), sess_options=opts, providers=provs)
    except Exception as exc:  # onnxruntime raises its own pybind exception types (InvalidProtobuf, Fail, …)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ValueError(f"model: {path} cannot be loaded by onnxruntime ({first})") from None
    return sess, provs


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
        min_confidence: keypoints below this confidence are not used for PnP.
        min_mask_pixels: fewer object pixels (mask > 0.5) → ``"no_object"``.
        pnp: ``"epnp"`` | ``"sqpnp"`` | ``"iterative"`` (:func:`hvnet.geometry.solve_pnp`).
        weighted: weight PnP by the voting covariances (replaces ``refine``).
        refine: LM refinement after the solver (unweighted).
        ransac: RANSAC PnP over the keypoints (threshold ``ransac_threshold_px``).
        voting: overrides of the RANSAC voting parameters (PVNet variant).
    """

    def __init__(self, onnx_path, providers=None, threads: int | None = None, *, memory_pattern: bool = False,
                 min_confidence: float = 0.0,
                 min_mask_pixels: int = 10, pnp: str = "epnp", weighted: bool = True, refine: bool = False,
                 ransac: bool = False, ransac_threshold_px: float = 8.0, voting: dict | None = None):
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
        self._configure(min_confidence=min_confidence, min_mask_pixels=min_mask_pixels, pnp=pnp, weighted=weighted,
                        refine=refine, ransac=ransac, ransac_threshold_px=ransac_threshold_px, voting=voting)

    def _configure(self, *, min_confidence: float = 0.0, min_mask_pixels: int = 10, pnp: str = "epnp",
                   weighted: bool = True, refine: bool = False, ransac: bool = False,
                   ransac_threshold_px: float = 8.0, voting: dict | None = None) -> None:
        """The post-processing settings (statuses, PnP, RANSAC voting), checked; ``self.info`` must be set.
        A subclass with another :meth:`predict` (e.g. a torch model, for benchmarks) calls this."""
        from hvnet.geometry.pnp import PNP_METHODS

        if pnp not in PNP_METHODS or pnp == "ippe":
            raise ValueError(f"pnp: expected 'epnp', 'sqpnp' or 'iterative', got {pnp!r}")
        if not 0.0 <= float(min_confidence) <= 1.0:
            raise ValueError(f"min_confidence: expected a value in [0, 1], got {min_confidence}")
        if int(min_mask_pixels) < 0:
            raise ValueError(f"min_mask_pixels: must be ≥ 0, got {min_mask_pixels}")
        self.min_confidence = float(min_confidence)
        self.min_mask_pixels = int(min_mask_pixels)
        self.pnp = {"method": pnp, "refine": bool(refine), "ransac": bool(ransac),
                    "ransac_threshold_px": float(ransac_threshold_px)}
        self.weighted = bool(weighted)
        self.voting = {**self.info.voting, **dict(voting or {})}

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
            v = ransac_voting_np(mask, outs["vectors"][0], **self.voting)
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
        used = valid & (conf >= self.min_confidence) & np.all(np.isfinite(kp), axis=1)

        def result(status, message="", R=None, t=None, err=math.inf):
            timings["total"] = 1e3 * (time.perf_counter() - t0)
            timings.setdefault("pnp", 0.0)
            return PoseResult(R=R, t=t, keypoints=kp, confidences=conf, status=status, timings=timings,
                              covariances=cov, valid=valid, used=used, reprojection_error=err,
                              mask_pixels=mask_px, message=message)

        if mask_px < self.min_mask_pixels:
            return result("no_object", f"{mask_px} object pixels (< min_mask_pixels = {self.min_mask_pixels})")
        n_used = int(used.sum())
        if n_used < 4:
            return result("too_few_keypoints", f"{n_used} of {len(kp)} keypoints valid with confidence ≥ "
                                               f"{self.min_confidence:g} (PnP needs 4)")
        from hvnet.geometry import solve_pnp

        t = time.perf_counter()
        weights = floor_covariance(cov[used]) if self.weighted else None
        try:
            res = solve_pnp(self.info.keypoints_3d[used], kp[used], K, weights=weights, **self.pnp)
            why = res.status
        except ValueError as exc:  # e.g. the used keypoints' 3D points are collinear
            res, why = None, str(exc)
        timings["pnp"] = 1e3 * (time.perf_counter() - t)
        if res is None or not res.success:
            return result("pnp_failed", why)
        return result("ok", R=res.R, t=res.t, err=float(res.reprojection_error))
