"""Rendered shore-plug frames for the L–V paper's experiments: a static camera, the plug
posed by ``(θ, φ, ψ, t)``, the L–V paper's weak / normal / strong light, a depth camera.

Poses: ``R_m2c = Rz(φ) · Rx(ψ) · Ry(θ)`` — θ spins the plug about its own axis
(model ``+y``), ψ tilts the axis towards (ψ < 0: the lower end comes closer)
or away from the camera about ``X_C``, φ turns it in the image about ``Z_C``.
With ψ = 0 this is the paper's ``Rz(φ) Ry(θ)`` (eq. 15); ψ is the rotation the
paper ignores (§3.1) and its §6 proposes to recover (:mod:`~hvnet.baselines.lv.tilt`).

Sensor model (the conventions of :mod:`hvnet.data.synth.scenes` and
:mod:`hvnet.data.synth.backgrounds`): the lighting preset's Lambert / Blinn–Phong light
and exposure gain (:data:`hvnet.data.synth.scenes.LIGHTING_PRESETS`), an optics blur
(Gaussian PSF) plus motion blur along the image motion, Gaussian read noise σ of
the preset; depth noise σ(z) = σ₁ₘ (z / 1 m)² and pixel dropout.  The sensor
model is applied inside ``region`` only when one is given (the detector box
plus a margin: nothing outside it is read by the estimators), else to the whole
frame (overlay images).

Backgrounds: procedural (noise, clutter, gradients, dark), by default with no
surface of the beacon's colour behind the plug (:func:`shift_hue_band`; the
paper's yellow beacon is chosen to stand out from its workshop); the
``background.beacon_colours=true`` setting of ``configs/beacon.yaml`` keeps
them (interference study).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from hvnet.baselines.lv._util import yaml_default
from hvnet.baselines.lv.center import mask_box
from hvnet.common.checks import dataclass_from_mapping
from hvnet.data.render import Light, render_scene
from hvnet.data.synth.backgrounds import add_depth_noise, add_sensor_noise, apply_exposure, procedural_background
from hvnet.data.synth.objects import PLUG_BEACON_LENGTH_MM, PLUG_BEACON_RADIUS_MM, shore_plug
from hvnet.data.synth.scenes import LIGHTING_PRESETS
from hvnet.geometry.camera import project
from hvnet.geometry.rotations import rot_x, rot_y, rot_z

__all__ = [
    "plug_rotation",
    "beacon_centre_line",
    "SensorParams",
    "PlugScene",
    "sensor_frame",
    "motion_blur",
    "shift_hue_band",
    "BEACON_BACKGROUNDS",
]

#: Procedural background kinds for a workshop scene (the HVNet paper's gold foil would
#: put a beacon-coloured wall behind the plug).
BEACON_BACKGROUNDS = ("noise", "clutter", "gradient", "dark")


def plug_rotation(theta_deg: float, phi_deg: float, psi_deg: float = 0.0) -> np.ndarray:
    """``R_m2c = Rz(φ) Rx(ψ) Ry(θ)`` (module docstring), (3, 3)."""
    return rot_z(phi_deg) @ rot_x(psi_deg) @ rot_y(theta_deg)


def beacon_centre_line(
    radius_mm: float = PLUG_BEACON_RADIUS_MM, length_mm: float = PLUG_BEACON_LENGTH_MM
) -> np.ndarray:
    """The two ends (2, 3) mm of the beacon face's centre line, model frame (upper end first)."""
    return np.array([[0.0, -length_mm / 2, -radius_mm], [0.0, length_mm / 2, -radius_mm]])


@dataclass(frozen=True)
class SensorParams:
    """noise_scale: × the preset's read noise σ; psf_sigma_px: optics blur;
    depth_sigma_at_1m (mm), depth_dropout: the depth camera (synth conventions);
    exposure_frac: exposure time / frame time (motion blur length factor).
    A field not given is ``configs/beacon.yaml``'s ``sensor`` value."""

    noise_scale: float = yaml_default("sensor", "noise_scale", float)
    psf_sigma_px: float = yaml_default("sensor", "psf_sigma_px", float)
    depth_sigma_at_1m: float = yaml_default("sensor", "depth_sigma_at_1m", float)
    depth_dropout: float = yaml_default("sensor", "depth_dropout", float)
    exposure_frac: float = yaml_default("sensor", "exposure_frac", float)

    @classmethod
    def from_config(cls, cfg) -> SensorParams:
        """From the ``sensor`` node of ``configs/beacon.yaml``; unknown and missing keys raise."""
        return dataclass_from_mapping(cls, cfg, "sensor", source="configs/beacon.yaml", convert=float)


def motion_blur(rgb: np.ndarray, displacement_px) -> np.ndarray:
    """Linear motion blur along ``displacement_px`` (2,) (its length in pixels)."""
    dx, dy = (float(v) for v in displacement_px)
    length = math.hypot(dx, dy)
    if length < 1.0:
        return rgb
    n = int(math.ceil(length)) | 1
    kern = np.zeros((n, n), np.float32)
    c = n // 2
    for s in np.linspace(-0.5, 0.5, 4 * n):
        kern[int(round(c + s * dy)), int(round(c + s * dx))] += 1.0
    return cv2.filter2D(rgb, -1, kern / kern.sum(), borderType=cv2.BORDER_REFLECT)


def sensor_frame(
    clean_rgb, clean_depth, rng, preset: dict, gain: float, params: SensorParams, motion_px=(0.0, 0.0), region=None
) -> tuple[np.ndarray, np.ndarray]:
    """Exposure, blur and noise on a clean render (module docstring) → (rgb uint8, depth float32 mm)."""
    rgb, depth = clean_rgb.copy(), clean_depth.copy()
    h, w = depth.shape
    x0, y0, x1, y1 = (
        (0, 0, w, h)
        if region is None
        else (max(int(region[0]), 0), max(int(region[1]), 0), min(int(region[2]), w), min(int(region[3]), h))
    )
    crop = apply_exposure(clean_rgb[y0:y1, x0:x1], gain=gain, gamma=preset["gamma"])
    if params.psf_sigma_px > 0:
        crop = cv2.GaussianBlur(crop, (0, 0), params.psf_sigma_px)
    crop = motion_blur(crop, motion_px)
    rgb[y0:y1, x0:x1] = add_sensor_noise(crop, rng, sigma=preset["noise"] * params.noise_scale)
    depth[y0:y1, x0:x1] = add_depth_noise(
        clean_depth[y0:y1, x0:x1], rng, sigma_at_1m=params.depth_sigma_at_1m, dropout=params.depth_dropout
    )
    return rgb, depth


def shift_hue_band(rgb: np.ndarray, hue_band, margin: int = 6, min_saturation: int = 40) -> np.ndarray:
    """``rgb`` with the hue of saturated pixels inside ``hue_band`` ± ``margin``
    (OpenCV hue 0 … 179, wrapping) turned by 90; everything else unchanged."""
    hsv = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV)
    h = hsv[..., 0].astype(np.int16)
    lo, hi = int(hue_band[0]) - margin, int(hue_band[1]) + margin
    inside = ((h - lo) % 180) <= (hi - lo) % 180
    sel = inside & (hsv[..., 1] >= min_saturation)
    if not sel.any():
        return rgb.copy()
    hsv[..., 0] = np.where(sel, (h + 90) % 180, h).astype(np.uint8)
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


class PlugScene:
    """The shore plug in front of a static camera (module docstring).

    K: (3, 3); width, height: pixels; backend: renderer backend.
    """

    def __init__(self, K, width: int, height: int, backend: str = "auto"):
        self.obj = shore_plug()
        self.K = np.asarray(K, dtype=np.float64)
        self.width, self.height, self.backend = int(width), int(height), backend

    def light(self, preset_name: str, rng) -> tuple[Light, dict, float]:
        """A light of the preset from the camera's side (within ~25° of the axis), the
        preset and an exposure gain drawn from its range."""
        if preset_name not in LIGHTING_PRESETS:
            raise ValueError(f"light: unknown preset {preset_name!r}; choose from {sorted(LIGHTING_PRESETS)}")
        p = LIGHTING_PRESETS[preset_name]
        d = (float(rng.uniform(-0.45, 0.45)), float(rng.uniform(-0.45, 0.45)), 1.0)
        light = Light(
            direction=d, ambient=p["ambient"], diffuse=p["diffuse"], specular=p["specular"], shininess=p["shininess"]
        )
        return light, p, float(rng.uniform(*p["gain"]))

    def background(self, rng, kinds=BEACON_BACKGROUNDS, avoid_hue=None) -> np.ndarray:
        """A procedural background (H, W, 3) uint8.  avoid_hue: (T₁, T₂) OpenCV hues;
        saturated background pixels (S ≥ 40) with a hue within 6 of that band get
        their hue turned by 90 (half the circle), so nothing behind the plug has the
        beacon's colour (None: leave the colours as drawn)."""
        bg = procedural_background(self.height, self.width, rng, kinds)
        if avoid_hue is None:
            return bg
        return shift_hue_band(bg, avoid_hue)

    def render(self, R_m2c, t_m2c, light: Light, background) -> dict:
        """Clean render over ``background`` (H, W, 3) uint8: rgb (H, W, 3) uint8,
        depth (H, W) mm (0 off the plug), mask (H, W) bool."""
        out = render_scene(
            [(self.obj.mesh, R_m2c, t_m2c)], self.K, self.width, self.height, light=light, backend=self.backend
        )
        mask = out["mask"]
        rgb = np.array(background, dtype=np.uint8, copy=True)
        box = mask_box(mask)
        if box is not None:  # composite inside the plug's box only (cheaper than a full-frame mask copy)
            x0, y0, x1, y1 = box
            m = mask[y0:y1, x0:x1, None]
            rgb[y0:y1, x0:x1] = np.where(m, out["rgb"][y0:y1, x0:x1], rgb[y0:y1, x0:x1])
        return {"rgb": rgb, "depth": out["depth"], "mask": mask}

    def beacon_line_px(self, R_m2c, t_m2c) -> np.ndarray:
        """The true beacon centre line's ends (2, 2) pixels."""
        return project(beacon_centre_line(), self.K, R_m2c, t_m2c)
