#!/usr/bin/env python3
"""A reference consumer of an ``hvnet export`` file: onnxruntime, numpy and OpenCV only.

Written from docs/ONNX.md alone (it imports nothing from hvnet), so a port to C++, ROS or a flight
computer can follow the same steps::

    python examples/onnx_consumer.py --model model.onnx --image frame.png --camera K.json

prints one JSON line: ``status`` (``ok`` | ``no_object`` | ``too_few_keypoints`` | ``pnp_failed``),
``R_m2c`` (3×3) and ``t_m2c`` (3, mm) or null, ``message``, the frame's ``keypoints`` (K×2 px) and,
for a zoom-in file, ``box`` (the object's frame box).  The camera JSON holds ``K`` (3×3 or 9
numbers), ``cam_K`` (9 numbers, a BOP ``scene_camera.json`` entry) or ``fx, fy, cx, cy`` (BOP
``camera.json``); without ``--camera`` the file's own camera is used, for images of its size only.

What it runs (docs/ONNX.md §5–§11): zoom-in files pass 1 (localiser → box) → the S×S crop → pass 2
(keypoints) → back to the frame → PnP, and roll normalisation's turned passes where the file has a
``roll_axis``; whole-frame files shrink a frame whose camera resolves more than the training camera
did, run the network and PnP.  The PnP is the one the file's metadata ``pnp`` names, as the runtime's
default: ``weighted`` (also for files that name none): EPnP (the best of EPnP and IPPE for coplanar
keypoints), then Levenberg–Marquardt on the Mahalanobis reprojection error under the keypoints'
covariances; ``ransac``: OpenCV's RANSAC PnP over the keypoints, then LM on its inliers;
``ransac_weighted``: the same RANSAC at 6 px, then LM on the inliers weighted by the file's per-keypoint
calibration (metadata ``keypoint_sigma_px``: σ_k² I in the network's pixels, mapped to the frame's);
``weighted_mask`` / ``ransac_weighted_mask`` (zoom-in files with the mesh's ``track_points_3d``): the ``weighted`` /
``ransac_weighted`` pose, then fitted by Levenberg–Marquardt to its keypoints and the crop's ``mask`` (projected
mesh points must stay inside it; for the second also its outline must be covered by them).  Vector-field
files (``variant: vector_field``: mask + vectors) get §9's RANSAC voting here, with its seeded draws, so
their keypoints are the runtime's too.  Exit code 0 with a result line (whatever its status), 2 with one
line on stderr for bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

SUPPORTED_FORMAT_VERSIONS = (1, 2)
ROLL_PASSES = 4  # turned passes after the plain crop's (a runtime setting, the runtime's default)
ROLL_SETTLED_DEG = 2.0
ROLL_TARGET_DEG = -90.0
SHRINK_ABOVE = 1.25
MIN_MASK_PIXELS = 10
COVARIANCE_FLOOR_PX2 = 1.0 / 12.0
DEGENERATE_VARIANCE_PX2 = 1e-6
INVALID_VARIANCE_PX2 = 1e8
MERGE_FRACTION = 0.04
DUMMY_SIDE = 2
PNP_RANSAC = {"reprojectionError": 8.0, "iterationsCount": 100, "confidence": 0.99}  # §10, the ransac variant
PNP_RANSAC_WEIGHTED = {**PNP_RANSAC, "reprojectionError": 6.0}  # §10, the ransac_weighted variant
PNP_VARIANTS = ("weighted", "ransac", "ransac_weighted", "weighted_mask", "ransac_weighted_mask")  # implemented here
MASK_VARIANTS = ("weighted_mask", "ransac_weighted_mask")  # the pose then fitted to the crop's mask (§10)
MASK_LAMBDA = 45.0  # λ: projected mesh points leaving the mask
MASK_MU = 10.0  # μ: the mask's outline left uncovered (ransac_weighted_mask only)
MASK_ROBUST = 3.0  # c of both robust losses
MASK_OUTLINE = 256  # at most this many outline pixels
MASK_FIT_ITERS = 50
MASK_FIT_TOL = 1e-5


class InputError(ValueError):
    """Bad input: one line naming the argument and the fix, exit code 2."""


# ---------------------------------------------------------------------------- the file


class Model:
    """An hvnet export file: its metadata (§2), its inputs (§3), its outputs (§4) and its two passes."""

    def __init__(self, path: str | Path, threads: int = 1):
        path = Path(path)
        if not path.is_file():
            raise InputError(f"--model: {path} is not a file")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")  # the PnP runs between two calls
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's own exception types
            raise InputError(f"--model: {path} is not an ONNX file onnxruntime can open ({exc})") from None
        props = self.session.get_modelmeta().custom_metadata_map
        if props.get("hvnet_format") != "hvnet-onnx":
            raise InputError(f"--model: {path} has no hvnet_format 'hvnet-onnx' metadata (not an hvnet export)")
        version = int(props["hvnet_format_version"])
        if version not in SUPPORTED_FORMAT_VERSIONS:
            raise InputError(f"--model: {path} has hvnet_format_version {version}; this consumer reads 1 and 2")
        self.name = path.name
        self.variant = {"hvnet": "keypoints", "pvnet": "vector_field"}.get(props["variant"], props["variant"])
        if self.variant not in ("keypoints", "vector_field"):
            raise InputError(
                f"--model: {path} has variant {self.variant!r}; this consumer reads 'keypoints' and 'vector_field'"
            )
        self.pnp = props.get("pnp", "weighted")
        if self.pnp not in PNP_VARIANTS:
            raise InputError(
                f"--model: {path} names the PnP variant {self.pnp!r}; this consumer implements {list(PNP_VARIANTS)}"
            )
        self.uint8 = props["input_format"] == "uint8"
        self.keypoints_3d = np.asarray(json.loads(props["keypoints_3d"]), np.float64).reshape(-1, 3)
        sigma = json.loads(props.get("keypoint_sigma_px", "null"))
        self.calibrated = None if sigma is None else np.asarray(sigma, np.float64)[:, None, None] ** 2 * np.eye(2)
        if self.pnp.startswith("ransac_weighted") and (self.calibrated is None or len(sigma) != len(self.keypoints_3d)):
            raise InputError(f"--model: {path} names pnp {self.pnp!r} but lacks a keypoint_sigma_px per keypoint")
        track = json.loads(props.get("track_points_3d", "null"))
        self.surface_points = None  # the mask fit's model points: a zoom-in file's tracking points from its mesh
        if track is not None and props.get("track_points_source") == "mesh" and json.loads(props.get("zoom", "null")):
            self.surface_points = np.asarray(track, np.float64).reshape(-1, 3)
        if self.pnp in MASK_VARIANTS and self.surface_points is None:
            raise InputError(
                f"--model: {path} names pnp {self.pnp!r}, which needs a zoom-in file with its mesh's track_points_3d"
            )
        if self.pnp == "weighted_mask" and not _coplanar(self.keypoints_3d):
            raise InputError(f"--model: {path} names pnp 'weighted_mask', whose one-sided fit needs coplanar keypoints")
        self.min_size = int(props.get("min_size", 16))
        cam = json.loads(props.get("camera_K", "null"))
        self.camera_K = None if cam is None else np.asarray(cam, np.float64).reshape(3, 3)
        size = json.loads(props.get("camera_size", "null"))
        self.camera_size = None if size is None else (int(size[0]), int(size[1]))
        self.voting = {**RANSAC_DEFAULTS, **(json.loads(props.get("voting", "{}")) or {})}
        self.mask_threshold = float(self.voting["mask_threshold"])
        self.zoom = json.loads(props.get("zoom", "null"))
        self.localizer = json.loads(props["localizer"]) if self.zoom is not None else None
        inputs = {i.name: i for i in self.session.get_inputs()}
        self.crop_input = "image"
        self.dummies: dict = {}
        if self.zoom is not None:
            self.frame_input = self.localizer.get("input", "frame")
            self.loc_output = self.localizer.get("output", "loc_logits")
            self.roll_axis = self.zoom.get("roll_axis")
            self._probe_dummies(inputs)
        self.static_hw = tuple(d if isinstance(d, int) else None for d in inputs[self.crop_input].shape[2:4])

    def _dummy(self, shape, batch: int) -> np.ndarray:
        dims = [d if isinstance(d, int) else s for d, s in zip(shape, (batch, 3, DUMMY_SIDE, DUMMY_SIDE), strict=True)]
        return np.zeros(dims, np.uint8 if self.uint8 else np.float32)

    def _probe_dummies(self, inputs) -> None:
        """The input a pass does not use gets an empty batch, or one black image where the graph refuses it."""
        for batch in (0, 1):
            self.dummies = {name: self._dummy(inputs[name].shape, batch) for name in inputs}
            try:
                self.session.run(None, self.dummies)
                return
            except Exception:
                if batch == 1:
                    raise

    def _tensor(self, image: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(image.transpose(2, 0, 1)[None])  # (1, 3, h, w)
        return x if self.uint8 else x.astype(np.float32) / np.float32(255.0)

    def keypoints(self, image: np.ndarray) -> dict:
        """Pass 2 (or the whole-frame network) on one (h, w, 3) uint8 RGB image, in its pixels."""
        feed = {**self.dummies, self.crop_input: self._tensor(image)}
        if self.variant == "vector_field":
            mask, vectors = self.session.run(["mask", "vectors"], feed)
            out = ransac_voting(mask[0, 0], vectors[0], self.voting)
            out["mask_pixels"] = int(np.count_nonzero(mask[0, 0] > self.mask_threshold))
            return out
        names = ["keypoints", "confidence", "covariance", "valid", "mask"]
        out = dict(zip(names, self.session.run(names, feed), strict=True))
        return {
            "keypoints": out["keypoints"][0].astype(np.float64),
            "confidence": out["confidence"][0].astype(np.float64),
            "covariance": out["covariance"][0].astype(np.float64),
            "valid": out["valid"][0].astype(bool),
            "mask_pixels": int(np.count_nonzero(out["mask"][0, 0] > self.mask_threshold)),
            "mask": out["mask"][0, 0],
        }

    def localizer_probability(self, frame: np.ndarray) -> np.ndarray:
        """Pass 1: the frame resized to the localiser's input (INTER_AREA) → sigmoid of ``loc_logits``."""
        h, w = (int(v) for v in self.localizer["input_size"])
        small = frame if frame.shape[:2] == (h, w) else cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)
        feed = {**self.dummies, self.frame_input: self._tensor(small)}
        (logits,) = self.session.run([self.loc_output], feed)
        return (0.5 * (1.0 + np.tanh(0.5 * logits[0, 0].astype(np.float32)))).astype(np.float32)


# ---------------------------------------------------------------------------- vector-field voting (§9)

RANSAC_DEFAULTS = {
    "num_hypotheses": 128,
    "inlier_threshold": 0.99,
    "seed": 0,
    "max_rounds": 20,
    "min_rounds": 1,
    "confidence": 0.99,
    "max_pixels": 2048,
    "min_pixels": 5,
    "min_inliers": 3,
    "refine_iters": 1,
    "mask_threshold": 0.5,
    "weight_margin": 0.1,
    "uncertainty_hypotheses": 4096,
    "uncertainty_pixels": 512,
}
VOTE_MIN_NORM = 1e-6
PARALLEL_SINE = 1e-3
SINGULAR_DET = 1e-6


def _inlier_counts(h, x, y, vx, vy, t, dtype=np.float64, chunk: int = 1024) -> np.ndarray:
    """(n, 2) hypotheses → (n,) counts of pixels (x, y, unit v) whose direction points at h (§9 step 4)."""
    qv, qxv = x * vx + y * vy, x * vy - y * vx
    vx, vy, qv, qxv = (a.astype(dtype) for a in (vx, vy, qv, qxv))
    t = dtype(t)
    counts = np.empty(len(h), np.int64)
    for s in range(0, len(h), chunk):
        hx, hy = h[s : s + chunk, :1].astype(dtype), h[s : s + chunk, 1:].astype(dtype)
        dv = hx * vx + hy * vy - qv
        dxv = hx * vy - hy * vx - qxv
        counts[s : s + chunk] = np.count_nonzero(np.abs(dxv) < t * dv, axis=1)
    return counts


def _draw_hypotheses(g, x, y, vx, vy, votes, num: int):
    """§9 step 5: ``num`` random pixel pairs → their lines' intersections (num, 2) and the degenerate flags."""
    i, j = g.integers(0, len(x), size=(2, num))
    d = vx[i] * vy[j] - vy[i] * vx[j]
    degenerate = ~(votes[i] & votes[j]) | (np.abs(d) < PARALLEL_SINE)
    d = np.where(degenerate, 1.0, d)
    s = ((x[j] - x[i]) * vy[j] - (y[j] - y[i]) * vx[j]) / d
    h = np.stack([x[i] + s * vx[i], y[i] + s * vy[i]], axis=1)
    h[degenerate] = 0.0
    return h, degenerate


def _weights(counts, m: int, p: dict) -> np.ndarray:
    """§9 step 8: a hypothesis weighs its count, 0 under ``min_inliers`` or ``weight_margin`` below the best ratio."""
    ratio = counts / m
    keep = (counts >= p["min_inliers"]) & (ratio >= ratio.max() - p["weight_margin"])
    return np.where(keep, counts, 0).astype(np.float64)


def ransac_voting(mask: np.ndarray, vectors: np.ndarray, params: dict) -> dict:
    """§9 on one image: mask (H, W) probability, vectors (2K, H, W) → keypoints (K, 2) px, confidence (K,),
    covariance (K, 2, 2) px², valid (K,)."""
    p = {**RANSAC_DEFAULTS, **params}
    p["max_rounds"] = max(p["max_rounds"], p["min_rounds"])
    K, W = vectors.shape[0] // 2, vectors.shape[2]
    out = {
        "keypoints": np.zeros((K, 2)),
        "confidence": np.zeros(K),
        "covariance": np.tile(INVALID_VARIANCE_PX2 * np.eye(2), (K, 1, 1)),
        "valid": np.zeros(K, bool),
    }
    pix = np.flatnonzero(mask > p["mask_threshold"])  # step 1: raster order
    N = pix.size
    if N == 0:
        return out
    cols, rows = (pix % W).astype(np.float64), (pix // W).astype(np.float64)
    cx, cy = float(np.mean(pix % W)), float(np.mean(pix // W))
    x, y = cols - cx, rows - cy
    rng = np.random.default_rng(p["seed"])  # step 2
    rng_u = np.random.default_rng([p["seed"], 1])
    sub = np.sort(rng.choice(N, p["max_pixels"], replace=False)) if N > p["max_pixels"] else np.arange(N)
    nu = p["uncertainty_pixels"]
    usub = np.sort(rng_u.choice(N, nu, replace=False)) if N > nu else np.arange(N)
    c = p["inlier_threshold"]
    t = math.sqrt(1.0 - c * c) / c
    flat = vectors.reshape(2 * K, -1)
    for k in range(K):  # step 3
        raw_x, raw_y = flat[2 * k, pix].astype(np.float64), flat[2 * k + 1, pix].astype(np.float64)
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.hypot(raw_x, raw_y)
            votes = np.isfinite(norm) & (norm > VOTE_MIN_NORM)
            safe = np.where(votes, norm, 1.0)
            vx, vy = np.where(votes, raw_x / safe, 0.0), np.where(votes, raw_y / safe, 0.0)
        n_votes = int(votes.sum())
        if n_votes < max(p["min_pixels"], 2):
            continue
        n_sub = max(int(votes[sub].sum()), 1)
        best, best_h, pool_h, pool_c = -1, np.zeros(2), [], []
        for r in range(1, p["max_rounds"] + 1):  # step 6
            h, degenerate = _draw_hypotheses(rng, x, y, vx, vy, votes, p["num_hypotheses"])
            cnt = _inlier_counts(h, x[sub], y[sub], vx[sub], vy[sub], t, chunk=len(h))
            cnt[degenerate] = -1
            pool_h.append(h)
            pool_c.append(cnt)
            a = int(np.argmax(cnt))
            if cnt[a] > best:
                best, best_h = int(cnt[a]), h[a].copy()
            w = max(best, 0) / n_sub
            if 1.0 - (1.0 - w * w) ** (r * p["num_hypotheses"]) >= p["confidence"] and r >= p["min_rounds"]:
                break
        if best < p["min_inliers"]:
            continue
        kp = best_h
        for _ in range(p["refine_iters"]):  # step 7
            inl = _inlier_mask(kp, x, y, vx, vy, t)
            kp = _least_squares(kp, x, y, vx, vy, inl.astype(np.float64))
        ratio = float(_inlier_mask(kp, x, y, vx, vy, t).sum()) / n_votes
        hyps, wgt = np.concatenate(pool_h), _weights(np.concatenate(pool_c), n_sub, p)  # step 8
        if wgt.sum() <= 0:
            continue
        if p["uncertainty_hypotheses"]:  # step 9
            uh, degenerate = _draw_hypotheses(rng_u, x, y, vx, vy, votes, p["uncertainty_hypotheses"])
            uc = _inlier_counts(uh, x[usub], y[usub], vx[usub], vy[usub], t, dtype=np.float32)
            uc[degenerate] = -1
            uw = _weights(uc, max(int(votes[usub].sum()), 1), p)
            if uw.sum() > 0:
                hyps, wgt = uh, uw
        wn = wgt / wgt.sum()
        d = hyps - kp
        out["keypoints"][k] = kp + (cx, cy)  # step 10
        out["covariance"][k] = (wn[:, None] * d).T @ d
        out["confidence"][k] = ratio
        out["valid"][k] = True
    return out


def _inlier_mask(h, x, y, vx, vy, t) -> np.ndarray:
    """§9 step 4 for one hypothesis h (2,) over the given pixels, float64."""
    dv = h[0] * vx + h[1] * vy - (x * vx + y * vy)
    dxv = h[0] * vy - h[1] * vx - (x * vy - y * vx)
    return np.abs(dxv) < t * dv


def _least_squares(p, x, y, vx, vy, w) -> np.ndarray:
    """§9 step 7: the weighted least-squares intersection of the lines, or p itself when singular."""
    a, b, c = float(np.sum(w * vy * vy)), -float(np.sum(w * vx * vy)), float(np.sum(w * vx * vx))
    r0 = float(np.sum(w * (vy * vy * x - vx * vy * y)))
    r1 = float(np.sum(w * (vx * vx * y - vx * vy * x)))
    det, half = a * c - b * b, 0.5 * (a + c)
    if not (half > 0 and det > SINGULAR_DET * half * half):
        return p
    return np.array([(c * r0 - b * r1) / det, (a * r1 - b * r0) / det])


# ---------------------------------------------------------------------------- pass 1: the box (§7)


def localize(prob: np.ndarray, frame_size, threshold: float, min_pixels: int) -> np.ndarray | None:
    """The object's (x0, y0, x1, y1) frame box from the localiser's probability map, or None."""
    fg = prob >= threshold
    if not fg.any():
        return None
    r = max(1, int(round(MERGE_FRACTION * max(prob.shape))))
    grown = cv2.dilate(fg.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    n, labels = cv2.connectedComponents(grown, connectivity=8)
    labels = np.where(fg, labels, 0)
    sums = np.bincount(labels.ravel(), weights=np.where(fg, prob, 0.0).ravel(), minlength=n)[1:]
    rows, cols = np.nonzero(labels == int(np.argmax(sums)) + 1)
    if rows.size < min_pixels:
        return None
    H, W = frame_size
    h, w = prob.shape
    sx, sy = W / w, H / h  # frame px per map px; each map pixel's extent goes back whole (cv2.resize's map inverted)
    box = np.array([cols.min() * sx, rows.min() * sy, (cols.max() + 1) * sx - 1.0, (rows.max() + 1) * sy - 1.0])
    return np.clip(box, 0.0, [W - 1.0, H - 1.0, W - 1.0, H - 1.0])


# ---------------------------------------------------------------------------- the crop and its inverse (§8)


def rot_z(theta_deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(theta_deg)), math.sin(math.radians(theta_deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def zoom_affine(box, size: int, padding: float, K, theta_deg: float = 0.0) -> np.ndarray:
    """The (2, 3) frame → crop map of a box, the camera rolled by ``theta_deg`` about its optical axis."""
    x0, y0, x1, y1 = (float(v) for v in box)
    c = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
    s = size / (max(x1 - x0 + 1.0, y1 - y0 + 1.0) * (1.0 + padding))
    if theta_deg == 0.0:
        t = (size - 1) / 2.0 - s * c
        return np.array([[s, 0.0, t[0]], [0.0, s, t[1]]])
    Hm = K @ rot_z(theta_deg) @ np.linalg.inv(K)
    Hm = Hm[:2] / Hm[2, 2]
    A = s * Hm
    A[:, 2] += (size - 1) / 2.0 - s * (Hm[:, :2] @ c + Hm[:, 2])
    return A


def crop_to_frame(keypoints, covariance, A) -> tuple[np.ndarray, np.ndarray]:
    """Crop keypoints (K, 2) and covariances (K, 2, 2) → the frame's: ``A⁻¹`` and ``L Σ Lᵀ``."""
    L = np.linalg.inv(A[:, :2])
    return (keypoints - A[:, 2]) @ L.T, L @ covariance @ L.T


def derotation_deg(R_m2c, axis) -> float | None:
    """The camera roll that turns the model's ``axis`` straight up (−y) in the image, or None (no roll to read)."""
    a = np.asarray(axis, np.float64)
    v = R_m2c @ (a / np.linalg.norm(a))
    if math.hypot(v[0], v[1]) < 0.05 * float(np.linalg.norm(v)):
        return None
    d = (ROLL_TARGET_DEG - math.degrees(math.atan2(v[1], v[0]))) % 360.0
    return d - 360.0 if d > 180.0 else d


# ---------------------------------------------------------------------------- keypoints → pose (§10)


def _project(X, K, R, t):
    h = (X @ R.T + t) @ K.T
    return h[:, :2] / h[:, 2:3], h[:, 2]


def _spread(points) -> float:
    return float(np.median(np.linalg.norm(points - np.median(points, axis=0), axis=1)))


def _initial_pose(X, x, K):
    """EPnP; for coplanar points the best of EPnP's and IPPE's poses; for 4–5 other points the best of
    EPnP's, SQPnP's (and AP3P's at 4)."""
    centred = X - X.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[0] < 1e-9 or sv[1] / sv[0] < 1e-6:
        return None, "points_3d are collinear"
    planar = sv[2] / sv[0] < 1e-6
    if not planar and len(X) > 5:
        ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=cv2.SOLVEPNP_EPNP)
        if not ok:
            return None, "solver_failed"
        return (np.asarray(rvec, np.float64).reshape(3), np.asarray(tvec, np.float64).reshape(3)), "solver_failed"
    candidates = []
    flags = [cv2.SOLVEPNP_EPNP] if planar else [cv2.SOLVEPNP_EPNP, cv2.SOLVEPNP_SQPNP]
    for f in flags:
        ok, rvec, tvec = cv2.solvePnP(X, x, K, None, flags=f)
        if ok:
            candidates.append((rvec, tvec))
    extra = cv2.SOLVEPNP_IPPE if planar else (cv2.SOLVEPNP_AP3P if len(X) == 4 else None)
    if extra is not None:
        n_sol, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, x, K, None, flags=extra)
        candidates += list(zip(rvecs[:n_sol], tvecs[:n_sol], strict=True))
    best, best_err = None, math.inf
    for rvec, tvec in candidates:
        rvec, tvec = np.asarray(rvec, np.float64).reshape(3), np.asarray(tvec, np.float64).reshape(3)
        if not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
            continue
        uv, z = _project(X, K, cv2.Rodrigues(rvec)[0], tvec)
        err = float(np.mean(np.sum((uv - x) ** 2, axis=1)))
        if np.all(z > 0) and err < best_err:
            best, best_err = (rvec, tvec), err
    return best, "solver_failed"


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _refine_weighted(X, x, K, W, R, t, max_iters: int = 50):
    """Levenberg–Marquardt on Σ rᵀ W r (W: the 2×2 information matrices), R ← exp(δω) R, t ← t + δt."""
    Lt = np.swapaxes(np.linalg.cholesky(W), 1, 2)  # W = L Lᵀ; whitened residual Lᵀ r

    def cost_of(R, t):
        uv, z = _project(X, K, R, t)
        e = np.einsum("nij,nj->ni", Lt, uv - x)
        return (float(np.sum(e * e)) if np.all(z > 0) else math.inf), e

    cost, e = cost_of(R, t)
    lam = 1e-3
    fx, fy, s = K[0, 0], K[1, 1], K[0, 1]
    for _ in range(max_iters):
        Xc = X @ R.T + t
        z = Xc[:, 2]
        Jp = np.zeros((len(X), 2, 3))
        Jp[:, 0, 0], Jp[:, 0, 1], Jp[:, 0, 2] = fx / z, s / z, -(fx * Xc[:, 0] + s * Xc[:, 1]) / z**2
        Jp[:, 1, 1], Jp[:, 1, 2] = fy / z, -fy * Xc[:, 1] / z**2
        RX = Xc - t
        J = Lt @ np.concatenate([Jp @ -np.stack([_skew(p) for p in RX]), Jp], axis=2)
        J2, e2 = J.reshape(-1, 6), e.reshape(-1)
        H, g = J2.T @ J2, J2.T @ e2
        improved = False
        while lam < 1e10:
            delta = -np.linalg.solve(H + lam * np.diag(np.maximum(np.diag(H), 1e-12)), g)
            R_new = cv2.Rodrigues(delta[:3])[0] @ R
            t_new = t + delta[3:]
            cost_new, e_new = cost_of(R_new, t_new)
            if cost_new < cost:
                small = np.linalg.norm(delta) < 1e-12 * (1 + np.linalg.norm(t))
                rel = (cost - cost_new) / max(cost, 1e-300)
                R, t, cost, e = R_new, t_new, cost_new, e_new
                lam, improved = max(lam / 10, 1e-12), True
                if small or rel < 1e-12:
                    return R, t
                break
            lam *= 10
        if not improved:
            break
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt, t


def pnp_covariances(cov) -> np.ndarray:
    """Floor each covariance's eigenvalues at 1/12 px²; one without spread (or not finite) gets no weight."""
    finite = np.all(np.isfinite(cov), axis=(1, 2))
    c = np.where(finite[:, None, None], cov, 0.0)
    c = 0.5 * (c + np.swapaxes(c, 1, 2))
    vals, vecs = np.linalg.eigh(c)
    floored = np.einsum("nij,nj,nkj->nik", vecs, np.maximum(vals, COVARIANCE_FLOOR_PX2), vecs)
    none = ~finite | (vals[:, -1] < DEGENERATE_VARIANCE_PX2)
    return np.where(none[:, None, None], INVALID_VARIANCE_PX2 * np.eye(2), floored)


def _ransac_pose(X, x, K, W=None):
    """The ransac variant's pose: OpenCV's RANSAC EPnP (coplanar points: the best of EPnP and IPPE on its
    inliers), then LM on the inliers: ``((R, t), inliers, "")`` or ``(None, None, why)``.  ``W`` (N, 2, 2)
    information matrices: the ransac_weighted variant (RANSAC at its threshold, then the weighted LM)."""
    sv = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    if sv[0] < 1e-9 or sv[1] / sv[0] < 1e-6:
        return None, None, "points_3d are collinear"
    try:
        params = PNP_RANSAC if W is None else PNP_RANSAC_WEIGHTED
        ok, rvec, tvec, idx = cv2.solvePnPRansac(X, x, K, None, flags=cv2.SOLVEPNP_EPNP, **params)
    except cv2.error:
        return None, None, "solver_error"
    if not ok or idx is None or len(idx) < 4:
        return None, None, "ransac_no_consensus"
    inl = np.zeros(len(X), dtype=bool)
    inl[np.asarray(idx).ravel()] = True
    if sv[2] / sv[0] < 1e-6:  # coplanar keypoints: OpenCV's final EPnP replaced as in the weighted variant
        initial, why = _initial_pose(X[inl], x[inl], K)
        if initial is None:
            return None, None, why
        rvec, tvec = initial
    rvec, tvec = np.asarray(rvec, np.float64), np.asarray(tvec, np.float64)
    if W is not None:
        R, t = _refine_weighted(X[inl], x[inl], K, W[inl], cv2.Rodrigues(rvec)[0], tvec.reshape(3))
        return (R, t), inl, ""
    rvec, tvec = cv2.solvePnPRefineLM(X[inl], x[inl], K, None, rvec, tvec)
    return (cv2.Rodrigues(rvec)[0], np.asarray(tvec, np.float64).reshape(3)), inl, ""


def keypoints_to_pose(
    p: dict, keypoints, covariance, keypoints_3d, K, pnp: str = "weighted", mask: dict | None = None
) -> dict:
    """The statuses and the PnP of §10 (``pnp``: one of :data:`PNP_VARIANTS`; the ``ransac_weighted`` ones'
    ``covariance`` is the calibrated one; the ``*_mask`` ones fit the pose to ``mask``, :func:`mask_evidence`):
    ``{"status", "message", "R", "t"}``."""
    used = p["valid"] & (p["confidence"] >= 0.0) & np.all(np.isfinite(keypoints), axis=1)

    def failed(status, message):
        return {"status": status, "message": message, "R": None, "t": None}

    if p["mask_pixels"] < MIN_MASK_PIXELS:
        return failed("no_object", f"{p['mask_pixels']} object pixels (< {MIN_MASK_PIXELS})")
    if used.sum() < 4:
        return failed("too_few_keypoints", f"{int(used.sum())} of {len(used)} keypoints valid (PnP needs 4)")
    X, x = keypoints_3d[used], keypoints[used]
    W = None if pnp == "ransac" else np.linalg.inv(pnp_covariances(covariance[used]))
    if pnp.startswith("ransac"):
        pose, inl, why = _ransac_pose(X, x, K, W)
        if pose is None:
            return failed("pnp_failed", why)
        (R, t), X, x, W = pose, X[inl], x[inl], None if W is None else W[inl]
    else:
        initial, why = _initial_pose(X, x, K)
        if initial is None:
            return failed("pnp_failed", why)
        R, t = cv2.Rodrigues(initial[0])[0], initial[1]
        R, t = _refine_weighted(X, x, K, W, R, t)
    uv, z = _project(X, K, R, t)
    if z.min() <= 0:
        return failed("pnp_failed", "behind_camera")
    if _spread(uv) < 0.05 * _spread(x):
        return failed("pnp_failed", "degenerate_far")
    if pnp in MASK_VARIANTS:
        if mask is None:
            return failed("pnp_failed", "mask fit: the crop's mask has no object pixels")
        if pnp == "weighted_mask" and not _coplanar(X):
            return failed("pnp_failed", "mask fit: the one-sided fit needs coplanar keypoints")
        fitted = fit_to_mask(X, x, K, W, R, t, mask, coverage=pnp == "ransac_weighted_mask")
        if fitted is None:
            return failed("pnp_failed", "mask fit: every start puts a point behind the camera")
        R, t = fitted
    return {"status": "ok", "message": "", "R": R, "t": t}


# ---------------------------------------------------------------------------- the mask fit (§10's *_mask variants)


def _coplanar(X) -> bool:
    sv = np.linalg.svd(X - X.mean(axis=0), compute_uv=False)
    return bool(sv[0] > 0 and sv[2] / sv[0] < 1e-6)


def mask_evidence(mask, A, size: int, threshold: float, points) -> dict | None:
    """The crop's mask as the fit reads it: ``D`` (each mask pixel's distance to the nearest object pixel),
    ``to_mask`` (frame pixels → mask pixels: the crop map ``A``, then the mask's scale with pixel centres kept),
    the model points and the outline (computed when the coverage term asks); None without object pixels."""
    inside = np.asarray(mask, np.float64) > threshold
    if not inside.any():
        return None
    D = cv2.distanceTransform((~inside).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE).astype(np.float64)
    h, w = D.shape
    sx, sy = w / size, h / size
    to_mask = np.array([[sx, 0.0, 0.0], [0.0, sy, 0.0]]) @ np.vstack([A, [0.0, 0.0, 1.0]])
    to_mask[:, 2] += [0.5 * sx - 0.5, 0.5 * sy - 0.5]
    return {"D": D, "to_mask": to_mask, "points": np.asarray(points, np.float64)}


def _outline(D) -> np.ndarray:
    contours, _ = cv2.findContours((D == 0).astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    q = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    if len(q) > MASK_OUTLINE:
        q = q[np.round(np.linspace(0, len(q) - 1, MASK_OUTLINE)).astype(int)]
    return q


def _bilinear(D, uv):
    """D at (N, 2) points (x, y), each clamped to the field (beyond it: the border's value, gradient 0)."""
    h, w = D.shape
    x, y = np.clip(uv[:, 0], 0.0, w - 1.0), np.clip(uv[:, 1], 0.0, h - 1.0)
    i, j = np.minimum(np.floor(y).astype(int), h - 2), np.minimum(np.floor(x).astype(int), w - 2)
    a, b = x - j, y - i
    top = D[i, j] + a * (D[i, j + 1] - D[i, j])
    bottom = D[i + 1, j] + a * (D[i + 1, j + 1] - D[i + 1, j])
    dx = (1 - b) * (D[i, j + 1] - D[i, j]) + b * (D[i + 1, j + 1] - D[i + 1, j])
    dy = bottom - top
    inside_x, inside_y = x == uv[:, 0], y == uv[:, 1]
    return top + b * (bottom - top), np.stack([np.where(inside_x, dx, 0.0), np.where(inside_y, dy, 0.0)], axis=1)


def _projection_jacobian(Xc, RX, K) -> np.ndarray:
    """(N, 2, 6): d pixel / d(δω, δt) for R ← exp([δω]×) R, t ← t + δt, at camera points Xc = R X + t."""
    z = Xc[:, 2]
    Jp = np.zeros((len(Xc), 2, 3))
    Jp[:, 0, 0], Jp[:, 0, 1] = K[0, 0] / z, K[0, 1] / z
    Jp[:, 0, 2] = -(K[0, 0] * Xc[:, 0] + K[0, 1] * Xc[:, 1]) / z**2
    Jp[:, 1, 1], Jp[:, 1, 2] = K[1, 1] / z, -K[1, 1] * Xc[:, 1] / z**2
    return np.concatenate([np.cross(RX[:, None, :], Jp), Jp], axis=2)  # row r · (−[RX]×) = RX × r


class _MaskFit:
    """§10's cost Σ ρ₁(e²) + Σ ρ₂(m²) [+ Σ ρ₂(‖b‖²)] of keypoints X ↔ x (information matrices W) and the mask."""

    def __init__(self, X, x, K, W, ev: dict, coverage: bool):
        self.X, self.x, self.K = X, x, K
        self.Lt = np.swapaxes(np.linalg.cholesky(W), 1, 2)
        self.D, self.A, self.P = ev["D"], ev["to_mask"], ev["points"]
        self.q = _outline(self.D) if coverage else np.zeros((0, 2))
        self.wm = MASK_LAMBDA / math.sqrt(len(self.P))
        self.wb = MASK_MU / math.sqrt(max(len(self.q), 1))

    def evaluate(self, R, t):
        """(cost, residuals r, IRLS weights, Jacobian rows) at (R, t), or None when a point is behind the camera."""
        pts = np.vstack([self.X, self.P])
        RX = pts @ R.T
        Xc = RX + t
        if Xc[:, 2].min() <= 0:
            return None
        uv = (Xc @ self.K.T)[:, :2] / Xc[:, 2:3]
        J = _projection_jacobian(Xc, RX, self.K)
        n = len(self.X)
        c2 = MASK_ROBUST**2
        e = np.einsum("nij,nj->ni", self.Lt, uv[:n] - self.x).reshape(-1)
        Je = (self.Lt @ J[:n]).reshape(-1, 6)
        um = uv[n:] @ self.A[:, :2].T + self.A[:, 2]  # the model points in mask pixels
        Jum = self.A[:, :2] @ J[n:]
        d, grad = _bilinear(self.D, um)
        m = self.wm * d
        Jm = self.wm * np.einsum("ni,nij->nj", grad, Jum)
        soft = np.sqrt(1.0 + e * e / c2)
        cost = float(np.sum(2.0 * c2 * (soft - 1.0))) + float(np.sum(c2 * m * m / (c2 + m * m)))
        res, wts, rows = [e, m], [1.0 / soft, (c2 / (c2 + m * m)) ** 2], [Je, Jm]
        if len(self.q):
            nearest = np.argmin(((self.q[:, None, :] - um[None, :, :]) ** 2).sum(axis=2), axis=1)
            b = self.wb * (um[nearest] - self.q)
            sb = (b * b).sum(axis=1)
            cost += float(np.sum(c2 * sb / (c2 + sb)))
            res.append(b.reshape(-1))
            wts.append(np.repeat((c2 / (c2 + sb)) ** 2, 2))
            rows.append(self.wb * Jum[nearest].reshape(-1, 6))
        return cost, np.concatenate(res), np.concatenate(wts), np.vstack(rows)

    def solve(self, R, t):
        """Levenberg–Marquardt on the reweighted problem from (R, t): (cost, R, t) or None."""
        cur = self.evaluate(R, t)
        if cur is None:
            return None
        lam = 1e-3
        for _ in range(MASK_FIT_ITERS):
            cost, r, w, J = cur
            H, g = J.T @ (w[:, None] * J), J.T @ (w * r)
            rel = None
            while lam < 1e10:
                delta = -np.linalg.solve(H + lam * np.diag(np.maximum(np.diag(H), 1e-12)), g)
                R_new, t_new = cv2.Rodrigues(delta[:3])[0] @ R, t + delta[3:]
                new = self.evaluate(R_new, t_new)
                if new is not None and new[0] < cost:
                    rel = (cost - new[0]) / max(cost, 1e-300)
                    R, t, cur, lam = R_new, t_new, new, max(lam / 10.0, 1e-12)
                    break
                lam *= 10.0
            if rel is None or rel < MASK_FIT_TOL:
                break
        U, _, Vt = np.linalg.svd(R)
        return cur[0], U @ Vt, t


def _planar_mirror(R, t, X, K):
    """IPPE's other pose from the exact projections of coplanar X under (R, t): the one farther in rotation."""
    if np.any((X @ R.T + t)[:, 2] <= 0):
        return None
    uv, _ = _project(X, K, R, t)
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(X, uv, K, None, flags=cv2.SOLVEPNP_IPPE)
    if n < 2:
        return None
    pairs = zip(rvecs[:n], tvecs[:n], strict=True)
    poses = [(cv2.Rodrigues(rv)[0], np.asarray(tv, np.float64).reshape(3)) for rv, tv in pairs]
    return min(poses, key=lambda p: float(np.trace(R.T @ p[0])))


def fit_to_mask(X, x, K, W, R, t, ev: dict, coverage: bool):
    """The pose fitted to keypoints and mask from the PnP pose (and, for coplanar X, its planar mirror): the
    lowest final cost, or None when every start puts a point behind the camera."""
    problem = _MaskFit(X, x, K, W, ev, coverage)
    starts = [(R, t)]
    if _coplanar(X):
        mirror = _planar_mirror(R, t, X, K)
        starts += [] if mirror is None else [mirror]
    fits = [f for f in (problem.solve(R0, t0) for R0, t0 in starts) if f is not None]
    if not fits:
        return None
    _, R, t = min(fits, key=lambda f: f[0])
    return R, t


# ---------------------------------------------------------------------------- the pipeline (§5, §6, §8, §11)


def check_camera(K, image_size, where: str) -> np.ndarray:
    K = np.asarray(K, np.float64).reshape(3, 3)
    h, w = image_size
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise InputError(f"{where}: K must be finite with positive focal lengths and last row [0, 0, 1]")
    if not (0.0 <= K[0, 2] <= w - 1 and 0.0 <= K[1, 2] <= h - 1):
        raise InputError(f"{where}: the principal point lies outside this {h}x{w} image (a camera of another size)")
    return K


def frame_camera(model: Model, K, image_size) -> np.ndarray:
    if K is not None:
        return check_camera(K, image_size, "--camera")
    if model.camera_K is None or (model.camera_size is not None and tuple(image_size) != model.camera_size):
        raise InputError(f"--camera: {model.name} has no camera for {image_size[0]}x{image_size[1]} images; pass K")
    return model.camera_K


def _pnp_covariance(model: Model, p: dict) -> np.ndarray:
    """The covariances (network px²) the file's PnP weighs by: ransac_weighted's calibrated ones, else the voting's."""
    return model.calibrated if model.pnp.startswith("ransac_weighted") else p["covariance"]


def _pass2(model: Model, frame, K, box, theta_deg: float) -> dict:
    S, pad = int(model.zoom["size"]), float(model.zoom["padding"])
    A = zoom_affine(box, S, pad, K, theta_deg)
    crop = cv2.warpAffine(frame, A, (S, S), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    p = model.keypoints(crop)
    kp, cov = crop_to_frame(p["keypoints"], _pnp_covariance(model, p), A)
    ev = None
    if model.pnp in MASK_VARIANTS:
        ev = mask_evidence(p["mask"], A, S, model.mask_threshold, model.surface_points)
    return {"kp": kp, **keypoints_to_pose(p, kp, cov, model.keypoints_3d, K, model.pnp, ev)}


def estimate(model: Model, frame: np.ndarray, K=None) -> dict:
    """One (H, W, 3) uint8 RGB frame → ``{"status", "message", "R_m2c", "t_m2c", "keypoints"[, "box", "roll_deg"]}``."""
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise InputError(f"--image: expected an (H, W, 3) uint8 RGB image, got {frame.shape} {frame.dtype}")
    H, W = frame.shape[:2]
    if min(H, W) < model.min_size:
        raise InputError(f"--image: {H}x{W} is smaller than the model's minimum side ({model.min_size} px)")
    K = frame_camera(model, K, (H, W))
    extra: dict = {}
    if model.zoom is not None:
        loc = model.localizer
        box = localize(model.localizer_probability(frame), (H, W), float(loc["threshold"]), int(loc["min_pixels"]))
        if box is None:
            why = "the localiser found no object in the frame"
            return _out("no_object", why, None, None, np.zeros((0, 2)), box=None)
        res, theta = _pass2(model, frame, K, box, 0.0), 0.0
        if model.roll_axis is not None:
            for _ in range(ROLL_PASSES):
                turn = None if res["status"] != "ok" else derotation_deg(res["R"], model.roll_axis)
                if turn is None or abs((turn - theta + 180.0) % 360.0 - 180.0) <= ROLL_SETTLED_DEG:
                    break
                new = _pass2(model, frame, K, box, turn)
                if new["status"] != "ok":
                    break
                res, theta = new, turn
            extra["roll_deg"] = theta
        return _out(res["status"], res["message"], res["R"], res["t"], res["kp"], box=box, **extra)
    net = (H, W)
    if model.camera_K is not None:
        s = math.sqrt(K[0, 0] * K[1, 1] / (model.camera_K[0, 0] * model.camera_K[1, 1]))
        if s > SHRINK_ABOVE:
            net = (min(H, max(model.min_size, round(H / s))), min(W, max(model.min_size, round(W / s))))
    if None not in model.static_hw and net != model.static_hw:
        sh, sw = model.static_hw
        if not (H >= sh and W >= sw and abs(H * sw / W - sh) <= 1.0):
            raise InputError(f"--image: {H}x{W}, but {model.name} takes {sh}x{sw} frames (or larger of that aspect)")
        net = model.static_hw
    sx, sy = W / net[1], H / net[0]
    x = frame if net == (H, W) else cv2.resize(frame, (net[1], net[0]), interpolation=cv2.INTER_AREA)
    p = model.keypoints(x)
    K_net = np.array([[1 / sx, 0.0, 0.5 / sx - 0.5], [0.0, 1 / sy, 0.5 / sy - 0.5], [0.0, 0.0, 1.0]]) @ K
    res = keypoints_to_pose(p, p["keypoints"], _pnp_covariance(model, p), model.keypoints_3d, K_net, model.pnp)
    kp = (p["keypoints"] + 0.5) * np.array([sx, sy]) - 0.5
    return _out(res["status"], res["message"], res["R"], res["t"], kp)


def _out(status, message, R, t, keypoints, **extra) -> dict:
    """The result line: ``box`` (null: none found) for zoom-in files only, ``roll_deg`` with a roll axis."""

    def arr(a):
        return None if a is None else np.asarray(a, np.float64).tolist()

    head = {"status": status, "message": message, "R_m2c": arr(R), "t_m2c": arr(t), "keypoints": arr(keypoints)}
    return head | {k: arr(v) if k == "box" else v for k, v in extra.items()}


# ---------------------------------------------------------------------------- command line


def read_camera(path: str | Path) -> np.ndarray:
    """K (3, 3) from a camera JSON file: ``K`` (3×3 or 9 numbers), ``cam_K`` (9) or ``fx, fy, cx, cy``."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"--camera: {path} not found") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"--camera: {path} is not a readable JSON file ({exc})") from None
    raw = raw if isinstance(raw, dict) else {}
    if all(k in raw for k in ("fx", "fy", "cx", "cy")):
        return np.array([[raw["fx"], 0.0, raw["cx"]], [0.0, raw["fy"], raw["cy"]], [0.0, 0.0, 1.0]], np.float64)
    if "K" in raw or "cam_K" in raw:
        K = np.asarray(raw.get("K", raw.get("cam_K")), np.float64)
        if K.size != 9:
            raise InputError(f"--camera: {path}: K must have 9 numbers, got {K.size}")
        return K.reshape(3, 3)
    raise InputError(f"--camera: {path} needs a JSON object with fx, fy, cx, cy or K (3x3) or cam_K (9 numbers)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="an `hvnet export` .onnx file")
    ap.add_argument("--image", required=True, help="an RGB image file")
    ap.add_argument("--camera", help="a camera JSON file (K, cam_K or fx, fy, cx, cy); default: the file's camera")
    args = ap.parse_args(argv)
    try:
        K = None if args.camera is None else read_camera(args.camera)
        bgr = cv2.imread(args.image, cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"--image: {args.image} is missing or not an image OpenCV can read")
        result = estimate(Model(args.model), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), K)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
