"""The L–V paper's corner baselines (§4.2): the beacon's four corners → pose by C–H
(homography), C–IPPE (``SOLVEPNP_IPPE``) or C–EPnP (``SOLVEPNP_EPNP``).

Corners (:func:`detect_beacon_corners`): the external contour of the
segmented beacon (the one at the beacon line, else the largest) → its
minimum-area rectangle as the rough quadrilateral (``cv2.approxPolyDP`` puts
vertices mid-side on the jagged outline of a 7–15 px wide beacon) →
sub-pixel refinement: a line fitted (orthogonal least
squares) to each side's contour points, adjacent lines intersected (median
corner error 0.7 px on rendered frames, 480–1100 mm; ``cv2.cornerSubPix``
after ``approxPolyDP`` gave 1.7 px) →
ordered like the model corners
(:func:`hvnet.data.synth.objects.shore_plug_beacon_corners`: (−x, −y), (+x, −y),
(+x, +y), (−x, +y); model +y is the axis, drawn downwards in the image for
|φ| < 90°, model +x to the right).

Poses (:func:`pose_from_corners`), all giving ``R_m2c``, ``t_m2c`` of the target:

* ``"homography"`` (C–H): the plane-to-image homography of the beacon face
  (:func:`homography_dlt` of the four corners in the face plane),
  then the planar-pose decomposition ``K⁻¹H = λ [r₁ r₂ t]`` (Zhang 2000, §3.1):
  λ from the mean of the first two columns' norms, its sign putting the face in
  front of the camera, ``r₃ = r₁ × r₂``, the nearest rotation by SVD.  One
  solution, no ambiguity to filter.
* ``"ippe"`` (C–IPPE, Collins & Bartoli 2014) and ``"epnp"`` (C–EPnP, Lepetit et
  al. 2009) through :func:`hvnet.geometry.solve_pnp`.  OpenCV's EPnP is not
  reliable on four *coplanar* points: on exact corners of random poses
  (θ ±50°, φ ±30°, 480 … 1100 mm) it returns the mirrored solution (θ → −θ)
  in a few per cent of cases, with a sub-pixel reprojection error (the test
  suite bounds both).  It is kept as OpenCV gives it — the paper's baseline.

Euler angles ``(ψ, θ, φ)`` (about X, Y, Z) in the HVNet paper's order
``R = Rz(φ) Ry(θ) Rx(ψ)`` (docs/ARCHITECTURE.md §1); the L–V paper's θ, φ are the last two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix, check_points
from hvnet.geometry.pnp import reprojection_errors, solve_pnp
from hvnet.geometry.rotations import matrix_to_euler

__all__ = [
    "CORNER_METHODS",
    "CornerPose",
    "BeaconCorners",
    "detect_beacon_corners",
    "order_corners",
    "homography_dlt",
    "homography_pose",
    "pose_from_corners",
]

#: Table name → pose method.
CORNER_METHODS = {"C-H": "homography", "C-IPPE": "ippe", "C-EPnP": "epnp"}


@dataclass(frozen=True)
class BeaconCorners:
    """corners: (4, 2) pixels in model-corner order, or None; status: ``"ok"`` |
    ``"no_beacon_pixels"`` | ``"no_quadrilateral"``."""

    corners: np.ndarray | None
    status: str

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass(frozen=True)
class CornerPose:
    """R: (3, 3) ``R_m2c``; t: (3,) mm; theta_deg, phi_deg, psi_deg: rotations about
    Y, Z, X (module docstring); reprojection_error: mean px over the 4 corners;
    status: ``"ok"`` or why not (then angles NaN, R = I)."""

    R: np.ndarray
    t: np.ndarray
    theta_deg: float
    phi_deg: float
    psi_deg: float
    reprojection_error: float
    status: str
    method: str

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def order_corners(quad) -> np.ndarray:
    """(4, 2) corners in model order: the long sides give the axis direction
    (oriented downwards), the two with the smaller coordinate along it are the
    upper pair (model −y), and in each pair the one further left (along the
    axis's perpendicular pointing right) is model −x."""
    q = np.asarray(quad, dtype=np.float64).reshape(4, 2)
    c = q.mean(axis=0)
    # Principal direction of the corners = the long axis of the rectangle.
    w, v = np.linalg.eigh(np.cov((q - c).T))
    d = v[:, int(np.argmax(w))]
    if d[1] < 0 or (d[1] == 0 and d[0] < 0):
        d = -d
    n = np.array([d[1], -d[0]])  # (cos φ, sin φ): image "right" in the de-rotated frame
    along, across = (q - c) @ d, (q - c) @ n
    top = np.argsort(along)[:2]
    bottom = np.argsort(along)[2:]
    tl, tr = top[np.argsort(across[top])]
    bl, br = bottom[np.argsort(across[bottom])]
    return q[[tl, tr, br, bl]]


def _rough_quad(cnt: np.ndarray, shape, min_fill: float) -> np.ndarray | None:
    """The contour's minimum-area rectangle (4, 2), if the blob's pixels fill at least
    ``min_fill`` of it (else the blob is not a quadrilateral).  Pixels, not the
    contour's polygon area, are counted: the contour runs through boundary pixel
    centres, so a band w px wide would lose 1/w of its area."""
    rect = cv2.minAreaRect(cnt)
    (w, h) = rect[1]
    if w < 1 or h < 1:
        return None
    blob = np.zeros(shape, np.uint8)
    cv2.drawContours(blob, [cnt], -1, 1, thickness=-1)
    if int(blob.sum()) < min_fill * (w + 1.0) * (h + 1.0):
        return None
    return cv2.boxPoints(rect).astype(np.float64)


def _fit_sides(pts: np.ndarray, quad: np.ndarray, edge_offset_px: float) -> np.ndarray | None:
    """Corners as intersections of lines fitted to the contour points of each side
    (the middle 70 % of a side, within 2 px of the rough side), each moved
    ``edge_offset_px`` outwards."""
    centre = quad.mean(axis=0)
    lines = []
    for i in range(4):
        a, b = quad[i], quad[(i + 1) % 4]
        length = float(np.linalg.norm(b - a))
        if length < 1e-9:
            return None
        d = (b - a) / length
        n = np.array([-d[1], d[0]])
        s, dist = (pts - a) @ d, np.abs((pts - a) @ n)
        sel = pts[(s > 0.15 * length) & (s < 0.85 * length) & (dist < 2.0)]
        if len(sel) < 2:
            return None
        vx, vy, x0, y0 = cv2.fitLine(sel.astype(np.float32), cv2.DIST_L2, 0, 1e-6, 1e-6).reshape(4).astype(np.float64)
        p0, u = np.array([x0, y0]), np.array([vx, vy])
        normal = np.array([-u[1], u[0]])
        if (p0 - centre) @ normal < 0:
            normal = -normal
        lines.append((p0 + edge_offset_px * normal, u))
    corners = []
    for i in range(4):
        (p1, d1), (p2, d2) = lines[i - 1], lines[i]
        A = np.stack([d1, -d2], axis=1)
        if abs(np.linalg.det(A)) < 1e-6:
            return None
        corners.append(p1 + np.linalg.solve(A, p2 - p1)[0] * d1)
    return np.asarray(corners)


def detect_beacon_corners(
    beacon_mask, offset=(0, 0), min_pixels: int = 10, near=None, edge_offset_px: float = 0.0, min_fill: float = 0.85
) -> BeaconCorners:
    """The beacon's 4 corners from its segmentation (module docstring).

    beacon_mask: (h, w) bool crop; offset: (x0, y0) of the crop in the full image
    (added to the result); near: optional (2,) full-image pixel (the beacon line's
    midpoint): the contour nearest to it is used, else the largest;
    edge_offset_px: outward shift of the fitted sides (0: none.  A contour runs
    through boundary pixel centres, but blurred edge pixels of a yellow beacon on
    a dark body keep a yellow hue and a high saturation, and the beacon's side
    faces show at θ ≠ 0, so the segmented band is not narrower than the face:
    on rendered frames the corners come out 0.2 px outside on average with 0);
    min_fill: the blob's pixels must fill this fraction of its minimum-area rectangle
    (a disc fills π/4).
    """
    m = np.asarray(beacon_mask, dtype=bool)
    if m.ndim != 2:
        raise ValueError(f"beacon_mask: expected a 2-D bool image, got shape {m.shape}")
    if int(m.sum()) < max(int(min_pixels), 1):
        return BeaconCorners(None, "no_beacon_pixels")
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return BeaconCorners(None, "no_beacon_pixels")
    off = np.asarray(offset, dtype=np.float64)
    if near is not None:
        p = tuple(float(v) for v in np.asarray(near, dtype=np.float64) - off)
        cnt = max(contours, key=lambda c: (cv2.pointPolygonTest(c, p, True), cv2.contourArea(c)))
    else:
        cnt = max(contours, key=cv2.contourArea)
    quad = _rough_quad(cnt, m.shape, min_fill)
    if quad is None:
        return BeaconCorners(None, "no_quadrilateral")
    corners = _fit_sides(cnt.reshape(-1, 2).astype(np.float64), quad, edge_offset_px)
    if corners is None:
        return BeaconCorners(None, "no_quadrilateral")
    return BeaconCorners(order_corners(corners) + off, "ok")


def _euler(R: np.ndarray) -> tuple[float, float, float]:
    psi, theta, phi = (float(v) for v in matrix_to_euler(R))
    return theta, phi, psi


def _normalizer(p: np.ndarray) -> np.ndarray:
    c = p.mean(axis=0)
    scale = math.sqrt(2.0) / max(float(np.mean(np.linalg.norm(p - c, axis=1))), 1e-12)
    return np.array([[scale, 0.0, -scale * c[0]], [0.0, scale, -scale * c[1]], [0.0, 0.0, 1.0]])


def homography_dlt(src, dst) -> np.ndarray | None:
    """Normalised DLT homography (Hartley & Zisserman, Alg. 4.2) in float64:
    ``dst ~ H src`` for (N >= 4, 2) point sets; None when degenerate (rank < 8).
    (OpenCV's ``getPerspectiveTransform`` / ``findHomography`` work partly in float32
    and leave ~1e-3° of rotation error on exact corners.)"""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    Ts, Td = _normalizer(src), _normalizer(dst)
    a = src @ Ts[:2, :2].T + Ts[:2, 2]
    b = dst @ Td[:2, :2].T + Td[:2, 2]
    n = len(a)
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2], A[0::2, 2] = a, 1.0
    A[0::2, 6:8], A[0::2, 8] = -b[:, :1] * a, -b[:, 0]
    A[1::2, 3:5], A[1::2, 5] = a, 1.0
    A[1::2, 6:8], A[1::2, 8] = -b[:, 1:2] * a, -b[:, 1]
    _, sv, Vt = np.linalg.svd(A)
    if sv[7] < 1e-12 * sv[0]:
        return None
    H = np.linalg.solve(Td, Vt[-1].reshape(3, 3) @ Ts)
    return H / H[2, 2] if abs(H[2, 2]) > 1e-15 else H


def homography_pose(corners_3d, corners_2d, K) -> tuple[np.ndarray, np.ndarray] | None:
    """C–H: planar-pose decomposition of the face homography (module docstring).

    corners_3d: (4, 3) mm, coplanar model points with a common z (the beacon face);
    corners_2d: (4, 2) pixels.  Returns (R_m2c, t_m2c) or None when degenerate.
    """
    X = check_points(corners_3d, 3, "corners_3d")
    x = check_points(corners_2d, 2, "corners_2d")
    if X.shape[0] != 4 or x.shape[0] != 4:
        raise ValueError(f"corners_3d / corners_2d: expected 4 points each, got {X.shape[0]} and {x.shape[0]}")
    z0 = float(X[0, 2])
    if not np.allclose(X[:, 2], z0):
        raise ValueError("corners_3d: the homography needs the face corners on one model plane z = const")
    K = check_camera_matrix(K)
    H = homography_dlt(X[:, :2], x)
    if H is None:
        return None
    M = np.linalg.solve(K, H)
    norms = np.linalg.norm(M[:, :2], axis=0)
    if not np.all(np.isfinite(norms)) or norms.min() <= 0:
        return None
    lam = 2.0 / float(norms.sum())
    if M[2, 2] * lam < 0:  # the face's origin must be in front of the camera
        lam = -lam
    r1, r2, t_face = lam * M[:, 0], lam * M[:, 1], lam * M[:, 2]
    U, _, Vt = np.linalg.svd(np.stack([r1, r2, np.cross(r1, r2)], axis=1))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    # X_cam = R (x, y, 0) + t_face = R X_model + t_m2c with X_model = (x, y, z0).
    return R, t_face - z0 * R[:, 2]


def pose_from_corners(corners_2d, corners_3d, K, method: str) -> CornerPose:
    """Pose of the target from its beacon corners by ``method`` = ``"homography"`` (C–H),
    ``"ippe"`` (C–IPPE) or ``"epnp"`` (C–EPnP); corners (4, 2) pixels in the order of
    corners_3d (4, 3) mm.  A corner set None, or a failing solver → a status."""
    if method not in CORNER_METHODS.values():
        raise ValueError(f"method: expected one of {sorted(CORNER_METHODS.values())}, got {method!r}")

    def failed(status: str) -> CornerPose:
        return CornerPose(np.eye(3), np.zeros(3), math.nan, math.nan, math.nan, math.inf, status, method)

    if corners_2d is None:
        return failed("no_corners")
    K = check_camera_matrix(K)
    X = check_points(corners_3d, 3, "corners_3d")
    x = check_points(corners_2d, 2, "corners_2d")
    if method == "homography":
        pose = homography_pose(X, x, K)
        if pose is None:
            return failed("degenerate_homography")
        R, t = pose
    else:
        try:
            # OpenCV's EPnP as it is (the paper's C–EPnP), without solve_pnp's planar guard.
            res = solve_pnp(X, x, K, method=method, planar_guard=False)
        except ValueError as exc:  # e.g. collinear corners from a degenerate quadrilateral
            return failed(f"pnp_rejected: {exc}")
        if not res.success:
            return failed(res.status)
        R, t = res.R, res.t
    err = float(np.mean(reprojection_errors(X, x, K, R, t)))
    theta, phi, psi = _euler(R)
    return CornerPose(R, t, theta, phi, psi, err, "ok", method)
