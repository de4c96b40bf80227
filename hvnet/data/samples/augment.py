"""Geometry-consistent augmentation (numpy + OpenCV): the pose and camera follow the pixels.

Conventions: README "Conventions" (docs/ARCHITECTURE.md §1).  Every random choice draws
from a ``numpy.random.Generator`` passed in, so a seed fixes the result.

The exact scheme (why K, R and t stay a valid pinhole camera)
--------------------------------------------------------------
Every geometric augmentation is one 2D affine map of the image, ``A`` (2, 3),
old pixel → new pixel (both with pixel centres at integers, the convention
``cv2.warpAffine`` uses, so no half-pixel terms appear).  It is built as

1. an **in-plane camera roll** by θ about the optical axis:
   ``R' = Rz(θ) R_m2c``, ``t' = Rz(θ) t_m2c`` (``X_cam' = Rz(θ) X_cam``; z, and so
   every depth value, is unchanged).  Its image is the affine homography
   ``H_θ = K Rz(θ) K⁻¹``: a rotation about the principal point when fx = fy,
   a slightly non-similar affine otherwise — warping with ``H_θ`` itself, not
   a pure 2D rotation, is what keeps it exact for fx ≠ fy (LINEMOD's fx and
   fy differ by 0.2 %, which a pure rotation folded into K would turn into
   skew);
2. an isotropic **scale s and translation b** ``S = [[s, 0, bx], [0, s, by]]``,
   which is exactly a new intrinsic matrix ``K' = S K`` (fx, fy, cx, cy scale
   and shift, skew stays 0).

So ``A = S H_θ``, ``K' = S K``, ``R' = Rz(θ) R``, ``t' = Rz(θ) t`` and
``project(X, K', R', t') = A · project(X, K, R, t)`` holds exactly (to float
rounding) for every model point X.  "Rotation about the object's projected
centre" is this roll followed by the translation that puts the (rolled)
object centre back where it was, or — with a fixed output size — at the
centre of the crop: ``b = c_dst − s H_θ c_src``.  The object centre
``c_src`` is the centre of the visible mask's bounding box (the projection of
the model origin when the mask is empty).

Cropping to a fixed output size (H_out, W_out) is the same map: the output
window is the new image, so a crop is a translation, i.e. a shift of cx, cy.
In training (``AugmentConfig.enabled``) θ ~ U(±rotation_deg), s ~
U(scale_range) and the object centre lands at the output centre plus a jitter
of up to ``translate_frac`` of the output size; a draw is accepted when at
least ``min_visible_fraction`` of the object's visible-mask pixels land in the
output (``max_tries`` draws, then the centred, unrotated, unscaled crop).  In
evaluation (or ``enabled=False``) the crop is centred on the object with an
integer offset (a pure pixel copy).  In both, when the object cannot keep
``min_visible_fraction`` at scale 1 (it is larger than the output) and
``shrink_to_fit`` is set, it is scaled down until it fits.  Centring on the
object uses its ground-truth mask: right for training and validation, a
test-time pipeline needs a detector (or the full image) instead.

Zoom-in (:class:`ZoomConfig`, ``data.zoom``): the output is an S×S crop of the object's box
(the ground-truth visible mask's in training and validation, a localiser's at test time), side
= max(w, h) × (1 + padding): the scale is no longer drawn from ``scale_range`` but is the one that
makes every object the same apparent size, ``s = S / side``, and the box is jittered the
way CDPN / GDR-Net's dynamic zoom-in does (:func:`hvnet.geometry.zoom.jitter_box`: centre
± ``shift_jitter`` × the box size, side × 1 ± ``scale_jitter``) instead of ``translate_frac``;
the roll θ and every photometric operation stay.  This is exactly
:func:`hvnet.geometry.zoom.zoom_affine` of the jittered box with θ (the map the runtime crops with).
Roll normalisation (``roll_axis`` set; :mod:`hvnet.geometry.zoom`): a share ``roll_prob`` of the
training crops takes θ = the ground-truth pose's :func:`~hvnet.geometry.zoom.derotation_deg`
+ U(± ``roll_jitter_deg``) instead of U(± ``rotation_deg``), so the network learns the object at
the canonical roll the test-time second pass turns it to, and at every roll for the first pass.

No flips: a mirror image is not the image of any pose of the same object.

Photometric operations (training only, after the geometry) never touch K, R,
t or the mask, except random occluding patches: pixels they cover leave the
visible mask (and ``depth`` is set to 0 = "no measurement" there), while
``mask_full`` and the keypoints are unchanged — occluded keypoints remain
targets (the vector field votes for them, PVNet-style), keypoint visibility
(``hvnet.data.samples.targets.visibility``) is "inside the image".  Background
replacement keeps the pixels of ``mask_full`` when given (so occluders that
cover the object stay), else of the visible mask; ``depth`` becomes 0 on the
replaced pixels.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from hvnet.common.checks import check_camera_matrix, check_rotation, check_translation, is_real_number
from hvnet.geometry import rot_z
from hvnet.geometry.zoom import (
    DZI_SCALE,
    DZI_SHIFT,
    ZOOM_MAX_SIZE,
    ZOOM_MIN_SIZE,
    ZOOM_PADDING,
    Zoom,
    box_centre_scale,
    box_from_mask,
    check_box,
    check_roll_axis,
    derotation_deg,
    jitter_box,
    roll_homography,
)

__all__ = [
    "AugmentConfig",
    "ZoomConfig",
    "Augmented",
    "GeometryParams",
    "object_center",
    "rotation_homography",
    "geometric_transform",
    "apply_affine",
    "warp_image",
    "warp_mask",
    "visible_fraction",
    "sample_geometry",
    "color_jitter",
    "gaussian_blur",
    "sensor_noise",
    "procedural_texture",
    "replace_background",
    "random_occlusion",
    "augment",
    "augment_sample",
    "random_size_choices",
]


@dataclass
class AugmentConfig:
    """Every knob of :func:`augment`.  ``enabled=False``: identity except the
    (centred, integer-offset) crop to the output size (:meth:`identity`).

    Configs give every field (``data.augment`` of configs/data/bop.yaml, read by
    :func:`hvnet.data.spec.augment_config`, which uses no default below); the field
    defaults are for library and benchmark use without a config and equal that YAML
    (tests/data/test_augment.py keeps them equal).

    Geometry: ``rotation_deg`` (θ ~ U(−r, r), camera roll), ``scale_range``,
    ``translate_frac`` (object-centre jitter, fraction of output W / H),
    ``min_visible_fraction`` of the visible mask that must stay in the output,
    ``max_tries`` draws before the centred fallback, ``shrink_to_fit``,
    ``border_value`` (0–255 fill outside the source image).
    Photometric (each with a probability): colour jitter (``brightness``,
    ``contrast``, ``saturation`` as ±fractions, ``hue`` as ± a fraction of the
    hue circle), Gaussian blur (σ px range), sensor noise (std range in 0–255
    units), background replacement (procedural texture, or a random one of
    ``background_images`` file paths), occluding patches (up to
    ``occlusion_max_patches``, side a ``occlusion_size`` fraction of the
    object's bounding box, never hiding more than ``occlusion_max_fraction``
    of the visible mask in total).
    """

    enabled: bool = True
    rotation_deg: float = 30.0
    scale_range: tuple[float, float] = (0.8, 1.2)
    translate_frac: float = 0.1
    min_visible_fraction: float = 0.8
    max_tries: int = 20
    shrink_to_fit: bool = True
    border_value: int = 0
    color_prob: float = 0.8
    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.03
    blur_prob: float = 0.2
    blur_sigma: tuple[float, float] = (0.3, 1.5)
    noise_prob: float = 0.3
    noise_std: tuple[float, float] = (1.0, 6.0)
    background_prob: float = 0.2
    background_images: tuple[str, ...] = ()
    occlusion_prob: float = 0.2
    occlusion_max_patches: int = 2
    occlusion_size: tuple[float, float] = (0.15, 0.45)
    occlusion_max_fraction: float = 0.35

    def __post_init__(self) -> None:
        lo, hi = (float(v) for v in self.scale_range)
        if not (0 < lo <= hi):
            raise ValueError(f"scale_range: expected 0 < low <= high, got {self.scale_range}")
        if not 0.0 <= self.min_visible_fraction <= 1.0:
            raise ValueError(f"min_visible_fraction: expected a value in [0, 1], got {self.min_visible_fraction}")
        for name in ("color_prob", "blur_prob", "noise_prob", "background_prob", "occlusion_prob"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name}: expected a probability in [0, 1], got {p}")
        if self.max_tries < 1:
            raise ValueError(f"max_tries: expected >= 1, got {self.max_tries}")
        self.scale_range = (lo, hi)
        self.blur_sigma = tuple(float(v) for v in self.blur_sigma)
        self.noise_std = tuple(float(v) for v in self.noise_std)
        self.occlusion_size = tuple(float(v) for v in self.occlusion_size)
        self.background_images = tuple(str(p) for p in self.background_images)

    @classmethod
    def identity(cls) -> AugmentConfig:
        """No augmentation: only the centred, integer-offset crop to the output size (validation)."""
        return cls(enabled=False)


@dataclass(frozen=True)
class ZoomConfig:
    """``data.zoom``: scale-normalised S×S crops of the object's box (module docstring).

    enabled; size S px; padding (side = max(w, h) × (1 + padding)); scale_jitter, shift_jitter:
    dynamic zoom-in (GDR-Net's 0.25 / 0.25), training only.  roll_axis: None, or the model-frame
    direction of roll normalisation (module docstring); roll_prob: the share of training crops turned
    to the canonical roll; roll_jitter_deg: their residual roll, ± degrees.  Defaults equal
    configs/data/bop.yaml.
    """

    enabled: bool = True
    size: int = 128
    padding: float = ZOOM_PADDING
    scale_jitter: float = DZI_SCALE
    shift_jitter: float = DZI_SHIFT
    roll_axis: tuple | None = None
    roll_prob: float = 0.5
    roll_jitter_deg: float = 30.0

    def __post_init__(self) -> None:
        if isinstance(self.size, bool) or not isinstance(self.size, (int, np.integer)):
            raise ValueError(f"zoom.size: expected an integer crop side in px, got {self.size!r}")
        if not ZOOM_MIN_SIZE <= self.size <= ZOOM_MAX_SIZE:
            raise ValueError(
                f"zoom.size: expected a crop side of {ZOOM_MIN_SIZE} to {ZOOM_MAX_SIZE} px "
                f"(hvnet.geometry.zoom.ZOOM_MAX_SIZE says why), got {self.size}"
            )
        if not (math.isfinite(float(self.padding)) and float(self.padding) >= 0.0):
            raise ValueError(f"zoom.padding: expected a number >= 0, got {self.padding!r}")
        if not 0.0 <= float(self.scale_jitter) < 1.0:
            raise ValueError(f"zoom.scale_jitter: expected 0 <= value < 1, got {self.scale_jitter!r}")
        if not 0.0 <= float(self.shift_jitter) <= 1.0:
            raise ValueError(f"zoom.shift_jitter: expected 0 <= value <= 1, got {self.shift_jitter!r}")
        axis = check_roll_axis(self.roll_axis, "zoom.roll_axis")
        object.__setattr__(self, "roll_axis", None if axis is None else tuple(float(v) for v in axis))
        if not (is_real_number(self.roll_prob) and 0.0 <= float(self.roll_prob) <= 1.0):
            raise ValueError(f"zoom.roll_prob: expected a number in [0, 1], got {self.roll_prob!r}")
        if not (is_real_number(self.roll_jitter_deg) and 0.0 <= float(self.roll_jitter_deg) <= 180.0):
            raise ValueError(f"zoom.roll_jitter_deg: expected degrees in [0, 180], got {self.roll_jitter_deg!r}")

    @property
    def output_size(self) -> tuple[int, int]:
        return (int(self.size), int(self.size))

    @property
    def zoom(self) -> Zoom | None:
        """THE zoom type of these crops (:class:`hvnet.geometry.zoom.Zoom`: size, padding, roll axis; the
        localiser's size and the tracking points join it in the checkpoint's model and the export); None
        when disabled."""
        return Zoom(int(self.size), float(self.padding), self.roll_axis) if self.enabled else None

    def checkpoint_entry(self) -> dict | None:
        """The checkpoint's ``zoom`` entry (:meth:`hvnet.geometry.zoom.Zoom.entry`; None when disabled)."""
        return None if self.zoom is None else self.zoom.entry()


@dataclass
class GeometryParams:
    """One geometric draw: roll θ (degrees), scale s, object centre before
    (``center_src``, px) and after (``center_dst``, px) the map."""

    theta_deg: float
    scale: float
    center_src: np.ndarray
    center_dst: np.ndarray


@dataclass
class Augmented:
    """The result of :func:`augment`: the same fields as the input, updated.

    rgb (H', W', 3) uint8; mask (H', W') bool visible; K (3, 3); R_m2c (3, 3);
    t_m2c (3,) mm; depth (H', W') float32 mm or None; mask_full or None;
    affine (2, 3): old pixel → new pixel; info: the draws made (for logs).
    """

    rgb: np.ndarray
    mask: np.ndarray
    K: np.ndarray
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    depth: np.ndarray | None
    mask_full: np.ndarray | None
    affine: np.ndarray
    info: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- geometry


def object_center(mask, K, R_m2c, t_m2c) -> np.ndarray:
    """The object's image centre (2,) px: centre of the visible mask's bounding
    box, or the projection of the model origin when the mask is empty."""
    m = np.asarray(mask, dtype=bool)
    rows = np.flatnonzero(m.any(axis=1))
    if rows.size:
        cols = np.flatnonzero(m.any(axis=0))
        return np.array([(cols[0] + cols[-1]) / 2.0, (rows[0] + rows[-1]) / 2.0])
    K = check_camera_matrix(K)
    t = check_translation(t_m2c, "t_m2c")
    if t[2] <= 0:
        raise ValueError(f"t_m2c: object origin at or behind the camera (z = {t[2]} mm) and the mask is empty")
    u = K @ (t / t[2])
    return u[:2].copy()


#: The image map of a camera roll about the optical axis (:func:`hvnet.geometry.zoom.roll_homography`).
rotation_homography = roll_homography


def geometric_transform(K, R_m2c, t_m2c, theta_deg: float, scale: float, center_src, center_dst):
    """Compose the exact scheme of the module docstring.

    Returns ``(A (2, 3), K' (3, 3), R' (3, 3), t' (3,))`` with ``A = S H_θ``,
    ``S = [[s, 0, b], [0, s, b]]``, ``b = center_dst − s H_θ center_src``,
    ``K' = S K``, ``R' = Rz(θ) R``, ``t' = Rz(θ) t``.
    """
    K = check_camera_matrix(K)
    R = check_rotation(R_m2c, "R_m2c")
    t = check_translation(t_m2c, "t_m2c")
    s = float(scale)
    if not (s > 0 and math.isfinite(s)):
        raise ValueError(f"scale: must be a positive number, got {scale}")
    c_src = np.asarray(center_src, dtype=np.float64).reshape(2)
    c_dst = np.asarray(center_dst, dtype=np.float64).reshape(2)
    H = rotation_homography(K, theta_deg)
    c_rot = H[:, :2] @ c_src + H[:, 2]
    b = c_dst - s * c_rot
    S = np.array([[s, 0.0, b[0]], [0.0, s, b[1]], [0.0, 0.0, 1.0]])
    A = (S @ np.vstack([H, [0.0, 0.0, 1.0]]))[:2]
    Rz = rot_z(theta_deg)
    K_new = S @ K
    K_new[1, 0] = K_new[2, 0] = K_new[2, 1] = 0.0
    K_new[2, 2] = 1.0
    return A, K_new, Rz @ R, Rz @ t


def apply_affine(A, points) -> np.ndarray:
    """Map points (N, 2) px with a (2, 3) affine → (N, 2) px."""
    A = np.asarray(A, dtype=np.float64)
    if A.shape != (2, 3):
        raise ValueError(f"A: expected shape (2, 3), got {A.shape}")
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 2:
        raise ValueError(f"points: expected shape (N, 2), got {P.shape}")
    return P @ A[:, :2].T + A[:, 2]


def _dsize(output_size) -> tuple[int, int]:
    h, w = (int(v) for v in output_size)
    if h <= 0 or w <= 0:
        raise ValueError(f"output_size: expected positive (H, W), got {output_size}")
    return w, h


def warp_image(image, A, output_size, interpolation=cv2.INTER_LINEAR, border_value=0) -> np.ndarray:
    """``cv2.warpAffine`` an image (H, W[, C]) with the old → new map ``A`` to
    ``output_size`` (H', W'); outside the source: ``border_value``."""
    return cv2.warpAffine(
        np.ascontiguousarray(image),
        np.asarray(A, dtype=np.float64),
        _dsize(output_size),
        flags=interpolation,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border_value,
    )


def warp_mask(mask, A, output_size) -> np.ndarray:
    """Warp a bool mask (bilinear on 0/255, threshold at half) → (H', W') bool."""
    m = np.asarray(mask, dtype=bool).astype(np.uint8) * 255
    return warp_image(m, A, output_size, cv2.INTER_LINEAR, 0) >= 128


def visible_fraction(mask, A, output_size, max_points: int = 4096) -> float:
    """Fraction of the mask's pixels that ``A`` maps inside the output
    (nearest pixel in ``[0, W') × [0, H')``); 1.0 for an empty mask.  At most
    ``max_points`` (an even stride) are mapped."""
    rows, cols = np.nonzero(np.asarray(mask, dtype=bool))
    if rows.size == 0:
        return 1.0
    step = max(1, rows.size // max_points)
    p = apply_affine(A, np.stack([cols[::step], rows[::step]], axis=-1))
    w, h = _dsize(output_size)
    inside = (p[:, 0] >= -0.5) & (p[:, 0] < w - 0.5) & (p[:, 1] >= -0.5) & (p[:, 1] < h - 0.5)
    return float(np.mean(inside))


def _fit_scale(mask, output_size) -> float:
    rows = np.flatnonzero(np.asarray(mask, dtype=bool).any(axis=1))
    if rows.size == 0:
        return 1.0
    cols = np.flatnonzero(np.asarray(mask, dtype=bool).any(axis=0))
    w, h = _dsize(output_size)
    return min(1.0, w / (cols[-1] - cols[0] + 2.0), h / (rows[-1] - rows[0] + 2.0))


def _box_scale(box, zoom: ZoomConfig) -> tuple[np.ndarray, float]:
    """The (jittered) box's centre and scale, by inference's box → crop rule (geometry.zoom.box_centre_scale)."""
    return box_centre_scale(box, zoom.size, zoom.padding)


def _zoom_geometry(rng, cfg: AugmentConfig, zoom: ZoomConfig, mask, K, R_m2c, t_m2c, box, train) -> GeometryParams:
    """The zoom-in draw: the (jittered) box's centre to the crop centre at scale S / side."""
    if box is None:
        box = box_from_mask(mask)
        if box is None:
            raise ValueError("zoom: the visible mask is empty and no box was given")
    box = check_box(box)
    S = int(zoom.size)
    c_out = np.array([(S - 1) / 2.0, (S - 1) / 2.0])
    if train and cfg.enabled:
        for _ in range(cfg.max_tries):
            jb = jitter_box(box, rng, zoom.scale_jitter, zoom.shift_jitter)
            c_src, s = _box_scale(jb, zoom)
            theta = float(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg))
            if zoom.roll_axis is not None and rng.random() < zoom.roll_prob:
                d = derotation_deg(R_m2c, zoom.roll_axis)
                if d is not None:
                    theta = d + float(rng.uniform(-zoom.roll_jitter_deg, zoom.roll_jitter_deg))
            A = geometric_transform(K, R_m2c, t_m2c, theta, s, c_src, c_out)[0]
            if visible_fraction(mask, A, (S, S)) >= cfg.min_visible_fraction:
                return GeometryParams(theta, s, c_src, c_out)
    c_src, s = _box_scale(box, zoom)
    return GeometryParams(0.0, s, c_src, c_out)


def sample_geometry(
    rng,
    cfg: AugmentConfig,
    mask,
    K,
    R_m2c,
    t_m2c,
    input_size,
    output_size=None,
    train=True,
    zoom: ZoomConfig | None = None,
    box=None,
) -> GeometryParams:
    """Draw (or, for ``train=False`` / ``cfg.enabled=False``, fix) the roll,
    scale and object placement; see the module docstring for the rules.

    input_size, output_size: (H, W); output_size None = keep the input size and
    the object where it is (jitter still applies in training).  zoom: an enabled
    :class:`ZoomConfig` makes the output its S×S crop of ``box`` (None: the visible
    mask's box); output_size is then ignored.
    """
    if zoom is not None and zoom.enabled:
        return _zoom_geometry(rng, cfg, zoom, mask, K, R_m2c, t_m2c, box, train)
    c_src = object_center(mask, K, R_m2c, t_m2c)
    crop = output_size is not None
    out = tuple(input_size) if output_size is None else tuple(output_size)
    w, h = _dsize(out)
    c_out = np.array([(w - 1) / 2.0, (h - 1) / 2.0]) if crop else c_src
    need = cfg.min_visible_fraction

    def frac(theta, s, c_dst):
        A = geometric_transform(K, R_m2c, t_m2c, theta, s, c_src, c_dst)[0]
        return visible_fraction(mask, A, out)

    if train and cfg.enabled:
        for _ in range(cfg.max_tries):
            theta = float(rng.uniform(-cfg.rotation_deg, cfg.rotation_deg))
            s = float(rng.uniform(*cfg.scale_range))
            c_dst = c_out + rng.uniform(-1.0, 1.0, size=2) * cfg.translate_frac * np.array([w, h])
            if frac(theta, s, c_dst) >= need:
                return GeometryParams(theta, s, c_src, c_dst)
    # Deterministic: unrotated, unscaled, centred with an integer offset (a pixel copy).
    c_dst = c_src + np.rint(c_out - c_src)
    s = 1.0
    if cfg.shrink_to_fit and frac(0.0, 1.0, c_dst) < need:
        s = _fit_scale(mask, out)
        c_dst = c_out
    return GeometryParams(0.0, s, c_src, c_dst)


# ----------------------------------------------------------------------------- photometric


def color_jitter(rgb, rng, brightness=0.2, contrast=0.2, saturation=0.2, hue=0.03) -> np.ndarray:
    """Random brightness (×U(1±b)), contrast (blend with the mean grey),
    saturation (blend with the grey image) and hue shift (±hue of the circle,
    in OpenCV's 2° steps), in this order.  rgb (H, W, 3) uint8 → same.
    Brightness and contrast are one look-up table, so the whole op is a few
    uint8 OpenCV passes (speed: docs/BENCHMARKS.md)."""
    img = np.ascontiguousarray(rgb, dtype=np.uint8)
    b = rng.uniform(1 - brightness, 1 + brightness)
    c = rng.uniform(1 - contrast, 1 + contrast)
    s = rng.uniform(1 - saturation, 1 + saturation)
    dh = rng.uniform(-hue, hue)
    if b != 1.0 or c != 1.0:
        mean = float(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).mean())
        lut = np.clip(np.rint(np.arange(256.0) * (b * c) + b * mean * (1.0 - c)), 0, 255).astype(np.uint8)
        img = cv2.LUT(img, lut)
    if s != 1.0:
        grey = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2RGB)
        img = cv2.addWeighted(img, s, grey, 1.0 - s, 0.0)
    shift = int(round(dh * 180.0)) % 180
    if shift:
        hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
        hsv[..., 0] = ((hsv[..., 0].astype(np.int16) + shift) % 180).astype(np.uint8)
        img = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    return img if img is not rgb else img.copy()


def gaussian_blur(rgb, sigma_px: float) -> np.ndarray:
    """Gaussian blur with standard deviation ``sigma_px`` (kernel 2⌈3σ⌉+1)."""
    k = 2 * int(math.ceil(3 * sigma_px)) + 1
    return cv2.GaussianBlur(np.ascontiguousarray(rgb), (k, k), sigmaX=sigma_px, sigmaY=sigma_px)


@functools.lru_cache(maxsize=1)
def _normal_quantiles() -> np.ndarray:
    from scipy.special import ndtri

    return ndtri((np.arange(65536, dtype=np.float64) + 0.5) / 65536.0).astype(np.float32)


def sensor_noise(rgb, rng, std: float) -> np.ndarray:
    """Additive i.i.d. Gaussian noise (std in 0–255 units), rounded and clipped to uint8.

    The normal deviates are drawn by inverse-CDF look-up of uniform uint16
    draws (65536 quantiles, |z| ≤ 4.3): statistically a Gaussian at image
    precision and cheaper than ``Generator.standard_normal`` (DataLoader timings: docs/BENCHMARKS.md,
    "Data: renderer, `hvnet synth`, DataLoader")."""
    noise = np.take(_normal_quantiles(), rng.integers(0, 65536, size=np.shape(rgb), dtype=np.uint16))
    noise *= np.float32(std)
    noise += np.asarray(rgb, dtype=np.float32)
    noise += np.float32(0.5)
    return np.clip(noise, 0, 255, out=noise).astype(np.uint8)


def procedural_texture(height: int, width: int, rng) -> np.ndarray:
    """A random smooth colour texture (H, W, 3) uint8: three octaves of
    bicubically upsampled uniform noise per channel around a random base colour
    (summed at 1/4 resolution, then one bilinear upsampling)."""
    h4, w4 = max(1, int(math.ceil(height / 4))), max(1, int(math.ceil(width / 4)))
    img = np.zeros((h4, w4, 3), dtype=np.float32)
    amp = 1.0
    for cells in (3, 9, 27):
        small = rng.uniform(-1.0, 1.0, size=(cells, cells, 3)).astype(np.float32)
        img += amp * cv2.resize(small, (w4, h4), interpolation=cv2.INTER_CUBIC)
        amp *= 0.5
    base = rng.uniform(40.0, 215.0, size=3).astype(np.float32)
    img = np.clip(base + img * np.float32(rng.uniform(20.0, 80.0)), 0, 255).astype(np.uint8)
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR)


@functools.lru_cache(maxsize=32)
def _load_rgb(path: str) -> np.ndarray:
    import os

    if not os.path.isfile(path):
        raise FileNotFoundError(f"background image not found: {path}")
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"background image: cannot decode {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _background(height, width, rng, images) -> np.ndarray:
    if not images:
        return procedural_texture(height, width, rng)
    from hvnet.data.synth.backgrounds import random_crop_fill

    return random_crop_fill(_load_rgb(images[int(rng.integers(len(images)))]), height, width, rng)


def replace_background(rgb, keep, background) -> np.ndarray:
    """Pixels outside ``keep`` (H, W) bool come from ``background`` (H, W, 3) uint8."""
    keep = np.asarray(keep, dtype=bool)
    return np.where(keep[..., None], rgb, background).astype(np.uint8)


def random_occlusion(rgb, mask, rng, max_patches=2, size_range=(0.15, 0.45), max_fraction=0.35):
    """Paint 1..max_patches rectangles / ellipses (flat colour or texture) over
    the object's bounding box.  A patch that would push the hidden share of the
    visible mask above ``max_fraction`` is dropped.

    Returns ``(rgb, mask, occluded)``: the new image, the new visible mask
    (covered pixels removed) and the painted pixels (H, W) bool.
    """
    m = np.asarray(mask, dtype=bool)
    rgb = np.array(rgb, dtype=np.uint8, copy=True)
    h, w = m.shape
    occluded = np.zeros((h, w), dtype=bool)
    total = int(m.sum())
    if total == 0:
        return rgb, m.copy(), occluded
    rows = np.flatnonzero(m.any(axis=1))
    cols = np.flatnonzero(m.any(axis=0))
    bw, bh = cols[-1] - cols[0] + 1, rows[-1] - rows[0] + 1
    for _ in range(int(rng.integers(1, max_patches + 1))):
        cx = rng.uniform(cols[0], cols[-1] + 1)
        cy = rng.uniform(rows[0], rows[-1] + 1)
        aw = 0.5 * rng.uniform(*size_range) * bw
        ah = 0.5 * rng.uniform(*size_range) * bh
        patch = np.zeros((h, w), dtype=np.uint8)
        if rng.uniform() < 0.5:
            cv2.rectangle(patch, (int(cx - aw), int(cy - ah)), (int(cx + aw), int(cy + ah)), 1, thickness=-1)
        else:
            cv2.ellipse(
                patch,
                (int(cx), int(cy)),
                (max(int(aw), 1), max(int(ah), 1)),
                float(rng.uniform(0, 180)),
                0,
                360,
                1,
                thickness=-1,
            )
        cand = occluded | patch.astype(bool)
        if np.sum(m & cand) > max_fraction * total:
            continue
        sel = patch.astype(bool)
        pr, pc = np.nonzero(sel)
        if pr.size == 0:
            continue
        if rng.uniform() < 0.5:
            r0, c0 = pr.min(), pc.min()
            tex = procedural_texture(int(pr.max() - r0 + 1), int(pc.max() - c0 + 1), rng)
            rgb[pr, pc] = tex[pr - r0, pc - c0]
        else:
            rgb[pr, pc] = rng.integers(0, 256, size=3).astype(np.uint8)
        occluded = cand
    return rgb, m & ~occluded, occluded


# ----------------------------------------------------------------------------- pipeline


def augment(
    rgb,
    mask,
    K,
    R_m2c,
    t_m2c,
    rng,
    cfg: AugmentConfig | None = None,
    output_size=None,
    train: bool = True,
    depth=None,
    mask_full=None,
    zoom: ZoomConfig | None = None,
    box=None,
) -> Augmented:
    """Geometry (exact, see module docstring), then in training: background,
    occlusion, colour jitter, blur, noise (each with its probability).

    rgb (H, W, 3) uint8; mask (H, W) bool visible; K (3, 3); R_m2c (3, 3);
    t_m2c (3,) mm; rng: numpy Generator; output_size (H', W') or None (keep);
    depth (H, W) mm or None; mask_full (H, W) bool or None; zoom: an enabled
    :class:`ZoomConfig` → the S×S zoom-in crop of ``box`` (None: the visible mask's box),
    ``output_size`` ignored.
    """
    cfg = AugmentConfig.identity() if cfg is None else cfg
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb: expected (H, W, 3) uint8, got shape {rgb.shape} dtype {rgb.dtype}")
    h, w = rgb.shape[:2]
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (h, w):
        raise ValueError(f"mask: expected shape ({h}, {w}), got {mask.shape}")
    zoomed = zoom is not None and zoom.enabled
    if zoomed:
        output_size = zoom.output_size
    out = (h, w) if output_size is None else (int(output_size[0]), int(output_size[1]))
    _dsize(out)

    g = sample_geometry(rng, cfg, mask, K, R_m2c, t_m2c, (h, w), output_size, train, zoom, box)
    A, K2, R2, t2 = geometric_transform(K, R_m2c, t_m2c, g.theta_deg, g.scale, g.center_src, g.center_dst)
    identity = out == (h, w) and np.array_equal(A, np.array([[1.0, 0, 0], [0, 1.0, 0]]))
    if identity:
        rgb2, mask2 = rgb.copy(), mask.copy()
        depth2 = None if depth is None else np.array(depth, dtype=np.float32, copy=True)
        full2 = None if mask_full is None else np.asarray(mask_full, dtype=bool).copy()
    else:
        rgb2 = warp_image(rgb, A, out, cv2.INTER_LINEAR, (cfg.border_value,) * 3)
        mask2 = warp_mask(mask, A, out)
        depth2 = (
            None if depth is None else warp_image(np.asarray(depth, dtype=np.float32), A, out, cv2.INTER_NEAREST, 0)
        )
        full2 = None if mask_full is None else warp_mask(mask_full, A, out)
    info = {
        "theta_deg": g.theta_deg,
        "scale": g.scale,
        "center_src": g.center_src.tolist(),
        "center_dst": g.center_dst.tolist(),
        "visible_fraction": visible_fraction(mask, A, out),
    }

    if train and cfg.enabled:
        hh, ww = out
        if rng.uniform() < cfg.background_prob:
            keep = full2 | mask2 if full2 is not None else mask2
            rgb2 = replace_background(rgb2, keep, _background(hh, ww, rng, cfg.background_images))
            if depth2 is not None:
                depth2 = np.where(keep, depth2, 0.0).astype(np.float32)
            info["background"] = True
        if rng.uniform() < cfg.occlusion_prob:
            rgb2, mask2, occ = random_occlusion(
                rgb2, mask2, rng, cfg.occlusion_max_patches, cfg.occlusion_size, cfg.occlusion_max_fraction
            )
            if depth2 is not None:
                depth2 = np.where(occ, 0.0, depth2).astype(np.float32)
            info["occluded_px"] = int(occ.sum())
        if rng.uniform() < cfg.color_prob:
            rgb2 = color_jitter(rgb2, rng, cfg.brightness, cfg.contrast, cfg.saturation, cfg.hue)
        if rng.uniform() < cfg.blur_prob:
            rgb2 = gaussian_blur(rgb2, float(rng.uniform(*cfg.blur_sigma)))
        if rng.uniform() < cfg.noise_prob:
            rgb2 = sensor_noise(rgb2, rng, float(rng.uniform(*cfg.noise_std)))
    return Augmented(rgb2, mask2, K2, R2, t2, depth2, full2, A, info)


def augment_sample(
    sample, rng, cfg: AugmentConfig | None = None, output_size=None, train: bool = True, zoom=None, box=None
):
    """:func:`augment` on a :class:`hvnet.data.io.records.Sample` (zoom, box: as :func:`augment`).

    Returns ``(Sample, Augmented)``: a new Sample (same ``obj_id``, ``source``,
    ``meta``) and the full result (``.affine``, ``.info``).
    """
    from hvnet.data.io.records import Sample

    a = augment(
        sample.rgb,
        sample.mask,
        sample.K,
        sample.R_m2c,
        sample.t_m2c,
        rng,
        cfg,
        output_size,
        train,
        sample.depth,
        sample.mask_full,
        zoom,
        box,
    )
    new = Sample(
        rgb=a.rgb,
        mask=a.mask,
        K=a.K,
        R_m2c=a.R_m2c,
        t_m2c=a.t_m2c,
        obj_id=sample.obj_id,
        depth=a.depth,
        mask_full=a.mask_full,
        source=sample.source,
        meta=dict(sample.meta),
    )
    return new, a


def random_size_choices(max_size, min_size=None, step: int = 8) -> list[tuple[int, int]]:
    """Input sizes (H, W) for per-batch random sizes: heights from ``min_size``
    to ``max_size`` in steps of ``step``, each width a multiple of ``step``
    closest to ``max_size``'s aspect ratio (capped at max W).  Default
    ``min_size`` = 3/4 of ``max_size``.  Sorted, largest last."""
    H, W = (int(v) for v in max_size)
    if H < step or W < step or H % step or W % step:
        raise ValueError(f"max_size: expected (H, W) multiples of {step}, got {max_size}")
    h_min = int(math.ceil(0.75 * H / step) * step) if min_size is None else int(min_size[0])
    if h_min < step or h_min > H:
        raise ValueError(f"min_size: expected {step} <= H_min <= {H}, got {min_size}")
    h_min = int(math.ceil(h_min / step) * step)
    sizes = []
    for h in range(h_min, H + 1, step):
        w = min(W, max(step, int(round(h * W / H / step)) * step))
        sizes.append((h, w))
    return sorted(set(sizes))
