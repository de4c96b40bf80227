"""Backgrounds and image-level effects for synthetic scenes (numpy + OpenCV).

Procedural textures (smooth noise, stripes/shapes clutter, gradients, and a
crumpled multi-layer-insulation foil look for the HVNet paper's (Information 2022) spacecraft
surroundings), images from a user folder, lighting post-effects (exposure,
glare/bloom of the HVNet paper's halogen lamp) and sensor noise / blur / depth noise.
Every function takes a ``numpy.random.Generator``: results are deterministic
under a seed.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "PROCEDURAL_KINDS",
    "procedural_background",
    "FolderBackgrounds",
    "random_crop_fill",
    "apply_exposure",
    "add_glare",
    "add_sensor_noise",
    "add_blur",
    "add_depth_noise",
]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def _smooth_noise(h: int, w: int, rng: np.random.Generator, octaves: int = 5) -> np.ndarray:
    """Fractal value noise in [0, 1], (h, w) float32: sum of upsampled random grids."""
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 2)
        grid = rng.random((cells + 1, cells + 1), dtype=np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
    out /= total
    return np.clip((out - out.min()) / max(float(out.max() - out.min()), 1e-6), 0, 1)


def _colorize(gray: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    c0, c1 = rng.integers(0, 256, 3), rng.integers(0, 256, 3)
    return (c0[None, None] * (1 - gray[..., None]) + c1[None, None] * gray[..., None]).astype(np.float32)


def _clutter(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    img = _colorize(_smooth_noise(h, w, rng, 3), rng)
    for _ in range(int(rng.integers(10, 40))):
        color = tuple(int(c) for c in rng.integers(0, 256, 3))
        kind = rng.integers(0, 3)
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        if kind == 0:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(5, w // 3)), y + int(rng.integers(5, h // 3))), color, -1)
        elif kind == 1:
            cv2.circle(img, (x, y), int(rng.integers(3, min(h, w) // 6)), color, -1)
        else:
            cv2.line(img, (x, y), (int(rng.integers(0, w)), int(rng.integers(0, h))), color, int(rng.integers(1, 8)))
    return img


def _foil(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """Crumpled MLI foil: Voronoi-like facets with random brightness and a gold or silver tint."""
    n = int(rng.integers(60, 200))
    seeds = rng.random((n, 2)) * [w, h]
    bright = rng.uniform(0.12, 0.75, n).astype(np.float32)
    # Facet index per pixel on a coarse grid (cheap nearest seed), then upsampled.
    gh, gw = max(h // 4, 8), max(w // 4, 8)
    yy, xx = np.mgrid[0:gh, 0:gw].astype(np.float32)
    pts = np.stack([xx.ravel() * w / gw, yy.ravel() * h / gh], 1)
    idx = np.empty(len(pts), np.int64)
    for s in range(0, len(pts), 4096):
        d = ((pts[s : s + 4096, None, :] - seeds[None]) ** 2).sum(-1)
        idx[s : s + 4096] = d.argmin(1)
    facet = cv2.resize(bright[idx].reshape(gh, gw), (w, h), interpolation=cv2.INTER_NEAREST)
    facet = facet * (0.8 + 0.4 * _smooth_noise(h, w, rng, 4))
    tint = np.array([255, 200, 90] if rng.random() < 0.6 else [220, 225, 235], np.float32)
    return np.clip(facet[..., None] * tint[None, None], 0, 255)


def _gradient(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    ang = rng.uniform(0, 2 * np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    g = xx * np.cos(ang) + yy * np.sin(ang)
    g = (g - g.min()) / max(float(g.max() - g.min()), 1e-6)
    return _colorize(g, rng)


PROCEDURAL_KINDS = {
    "noise": lambda h, w, rng: _colorize(_smooth_noise(h, w, rng), rng),
    "clutter": _clutter,
    "foil": _foil,
    "gradient": _gradient,
    "dark": lambda h, w, rng: (
        np.full((h, w, 3), rng.uniform(0, 25), np.float32) + 8 * _smooth_noise(h, w, rng)[..., None]
    ),
}


def procedural_background(height: int, width: int, rng: np.random.Generator, kinds=None) -> np.ndarray:
    """A random procedural background (H, W, 3) uint8; ``kinds`` restricts the choice
    to names of :data:`PROCEDURAL_KINDS`."""
    if height <= 0 or width <= 0:
        raise ValueError(f"height, width: must be positive, got {height}, {width}")
    names = list(kinds) if kinds else list(PROCEDURAL_KINDS)
    unknown = [k for k in names if k not in PROCEDURAL_KINDS]
    if unknown:
        raise ValueError(f"kinds: unknown background kind(s) {unknown}; choose from {sorted(PROCEDURAL_KINDS)}")
    img = PROCEDURAL_KINDS[names[int(rng.integers(len(names)))]](height, width, rng)
    return np.clip(img, 0, 255).astype(np.uint8)


class FolderBackgrounds:
    """Random crops of the images in a folder (recursively), resized to fill (H, W)."""

    def __init__(self, folder):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise FileNotFoundError(2, "background folder not found", str(self.folder))
        self.paths = sorted(p for p in self.folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise ValueError(f"background folder {self.folder}: no images ({', '.join(IMAGE_SUFFIXES)})")

    def __len__(self) -> int:
        return len(self.paths)

    def sample(self, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
        path = self.paths[int(rng.integers(len(self.paths)))]
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"background image {path}: unreadable")
        return random_crop_fill(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), height, width, rng)


def random_crop_fill(img: np.ndarray, height: int, width: int, rng: np.random.Generator) -> np.ndarray:
    """A random (height, width) crop of ``img`` after scaling it to cover that size
    (by 1–1.5× the covering scale), (H, W, 3) uint8."""
    h, w = img.shape[:2]
    s = max(height / h, width / w) * rng.uniform(1.0, 1.5)
    img = cv2.resize(img, (max(width, math.ceil(w * s)), max(height, math.ceil(h * s))), interpolation=cv2.INTER_AREA)
    y = int(rng.integers(0, img.shape[0] - height + 1))
    x = int(rng.integers(0, img.shape[1] - width + 1))
    return np.ascontiguousarray(img[y : y + height, x : x + width])


def apply_exposure(rgb: np.ndarray, gain: float = 1.0, gamma: float = 1.0, offset: float = 0.0) -> np.ndarray:
    """``255 · (gain · (rgb/255))^(1/gamma) + offset``, clipped to uint8 (weak/strong light)."""
    x = np.clip(gain * rgb.astype(np.float32) / 255.0, 0, None) ** (1.0 / gamma)
    return np.clip(255.0 * x + offset, 0, 255).astype(np.uint8)


def add_glare(
    rgb: np.ndarray,
    rng: np.random.Generator,
    threshold: int = 200,
    strength: float = 1.2,
    radius_frac: float = 0.04,
    streaks: bool = True,
) -> np.ndarray:
    """Bloom around saturated pixels plus optional lens streaks (the HVNet paper's halogen glare)."""
    img = rgb.astype(np.float32)
    bright = np.clip(img.max(axis=2) - threshold, 0, None)
    if not np.any(bright > 0):
        return rgb.copy()
    h, w = bright.shape
    k = max(3, int(radius_frac * max(h, w)) | 1)
    bloom = cv2.GaussianBlur(bright, (0, 0), k / 2)
    bloom = bloom / max(float(bloom.max()), 1e-6) * 255.0 * strength
    if streaks:
        ang = rng.uniform(0, 180)
        kern = np.zeros((4 * k + 1, 4 * k + 1), np.float32)
        kern[2 * k, :] = 1.0
        M = cv2.getRotationMatrix2D((2 * k, 2 * k), ang, 1.0)
        kern = cv2.warpAffine(kern, M, kern.shape[::-1])
        kern /= max(float(kern.sum()), 1e-6)
        bloom += 0.6 * cv2.filter2D(bright, -1, kern) / max(float(bright.max()), 1e-6) * 255.0 * strength
    return np.clip(img + bloom[..., None], 0, 255).astype(np.uint8)


def add_sensor_noise(rgb: np.ndarray, rng: np.random.Generator, sigma: float = 2.0, shot: float = 0.0) -> np.ndarray:
    """Gaussian read noise σ (grey levels) + optional shot noise ∝ sqrt(intensity)."""
    img = rgb.astype(np.float32)
    noise = rng.normal(0.0, sigma, img.shape).astype(np.float32)
    if shot > 0:
        noise += rng.normal(0.0, 1.0, img.shape).astype(np.float32) * np.sqrt(img) * shot
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def add_blur(rgb: np.ndarray, rng: np.random.Generator, sigma: float = 1.0, motion_px: float = 0.0) -> np.ndarray:
    """Gaussian defocus blur (σ px) and/or a linear motion blur of ``motion_px`` in a random direction."""
    out = rgb
    if sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), sigma)
    if motion_px >= 1:
        L = int(round(motion_px)) | 1
        kern = np.zeros((L, L), np.float32)
        kern[L // 2, :] = 1.0 / L
        M = cv2.getRotationMatrix2D((L // 2, L // 2), rng.uniform(0, 180), 1.0)
        kern = cv2.warpAffine(kern, M, (L, L))
        kern /= max(float(kern.sum()), 1e-6)
        out = cv2.filter2D(out, -1, kern)
    return out


def add_depth_noise(
    depth_mm: np.ndarray, rng: np.random.Generator, sigma_at_1m: float = 1.0, dropout: float = 0.0
) -> np.ndarray:
    """Axial depth noise growing with z² (structured-light / stereo sensors: σ(z) = σ₁ₘ·(z/1 m)²)
    and random pixel dropout (set to 0 = no measurement).  Empty pixels stay 0."""
    d = depth_mm.astype(np.float32)
    valid = d > 0
    sig = sigma_at_1m * (d / 1000.0) ** 2
    out = np.where(valid, d + rng.normal(0.0, 1.0, d.shape).astype(np.float32) * sig, 0.0)
    if dropout > 0:
        out[rng.random(d.shape) < dropout] = 0.0
    return np.clip(out, 0, None).astype(np.float32)
