"""Augmentation: the camera (K, R, t) follows the pixels exactly; photometric ops leave geometry alone.

Independent truth: a tiny painter's-algorithm renderer of a colour box (in
this file) re-renders the scene with the augmented camera, and keypoints are
mapped with a 2D transform rebuilt here from first principles.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from hvnet.data.io.records import Sample
from hvnet.data.samples.augment import (
    AugmentConfig,
    apply_affine,
    augment,
    augment_sample,
    color_jitter,
    gaussian_blur,
    geometric_transform,
    procedural_texture,
    random_occlusion,
    random_size_choices,
    replace_background,
    sensor_noise,
    warp_image,
    warp_mask,
)
from hvnet.geometry import LINEMOD_K, axis_angle_to_matrix, project

H, W = 240, 320
K_SMALL = LINEMOD_K * np.array([[0.5], [0.5], [1.0]])  # fx ≠ fy kept (286.2 vs 286.8)
K_SMALL[2, 2] = 1.0
HALF = np.array([45.0, 35.0, 25.0])
VERTS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
FACES = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
COLOURS = [(220, 40, 40), (40, 200, 60), (50, 60, 230), (230, 210, 40), (200, 50, 210), (40, 210, 220)]
KP3D = np.vstack([VERTS, [[0.0, 0.0, 0.0]], [[20.0, -10.0, 25.0]]])


def render_box(K, R, t, h, w, background=None):
    """Painter's algorithm (far faces first): rgb (h, w, 3) uint8, mask (h, w) bool."""
    rgb = np.zeros((h, w, 3), np.uint8) if background is None else background.copy()
    mask = np.zeros((h, w), np.uint8)
    uv = project(VERTS, K, R, t)
    z = (VERTS @ np.asarray(R).T + t)[:, 2]
    for f in sorted(range(6), key=lambda i: -z[FACES[i]].mean()):
        poly = np.rint(uv[FACES[f]] * 16).astype(np.int32)
        cv2.fillPoly(rgb, [poly], COLOURS[f], lineType=cv2.LINE_8, shift=4)
        cv2.fillPoly(mask, [poly], 1, lineType=cv2.LINE_8, shift=4)
    return rgb, mask.astype(bool)


def scene(seed, K=K_SMALL, z=420.0):
    rng = np.random.default_rng(seed)
    R = axis_angle_to_matrix(rng.normal(size=3))
    t = np.array([rng.uniform(-40, 40), rng.uniform(-30, 30), z])
    bg = np.full((H, W, 3), 90, np.uint8)
    rgb, mask = render_box(K, R, t, H, W, bg)
    return rgb, mask, K, R, t


def iou(a, b):
    return np.sum(a & b) / max(np.sum(a | b), 1)


NO_PHOTO = dict(color_prob=0.0, blur_prob=0.0, noise_prob=0.0, background_prob=0.0, occlusion_prob=0.0)


def _roll_map(K, theta_deg, c_src, c_dst, s):
    """First-principles keypoint map: pixel → normalised coords → 2D roll → pixel, then
    scale about the rolled centre and move it to c_dst."""
    th = math.radians(theta_deg)
    Kinv = np.linalg.inv(K)

    def roll(p):
        q = np.c_[p, np.ones(len(p))] @ Kinv.T
        xy = q[:, :2] @ np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]]).T
        return (np.c_[xy, np.ones(len(p))] @ K.T)[:, :2]

    c_rot = roll(np.asarray(c_src, float)[None])[0]
    return lambda p: s * (roll(p) - c_rot) + np.asarray(c_dst, float)


@pytest.mark.parametrize("theta", [-30.0, -12.5, 7.0, 30.0])
def test_roll_about_the_object_centre_is_exact(theta):
    rgb, mask, K, R, t = scene(1)
    kp = project(KP3D, K, R, t)
    c = np.array([160.3, 118.7])
    A, K2, R2, t2 = geometric_transform(K, R, t, theta, 1.0, c, c)
    kp_new = project(KP3D, K2, R2, t2)
    np.testing.assert_allclose(kp_new, _roll_map(K, theta, c, c, 1.0)(kp), atol=1e-6)
    np.testing.assert_allclose(apply_affine(A, kp), kp_new, atol=1e-6)
    assert K2[0, 1] == 0 and K2[0, 0] == pytest.approx(K[0, 0]) and K2[1, 1] == pytest.approx(K[1, 1])
    # the image moves with the camera: warped image/mask vs a re-render with the new camera
    rgb_w, mask_w = warp_image(rgb, A, (H, W), border_value=(90, 90, 90)), warp_mask(mask, A, (H, W))
    rgb_r, mask_r = render_box(K2, R2, t2, H, W, np.full((H, W, 3), 90, np.uint8))
    assert iou(mask_w, mask_r) > 0.95
    inner = cv2.erode(mask_r.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert np.mean(np.abs(rgb_w[inner].astype(int) - rgb_r[inner])) < 2.0


def test_roll_with_square_pixels_rotates_the_image_by_theta_about_the_centre():
    K = np.array([[300.0, 0, 150.0], [0, 300.0, 110.0], [0, 0, 1]])
    rgb, mask, _, R, t = scene(2, K)
    kp = project(KP3D, K, R, t)
    c = np.array([170.0, 100.0])
    A, K2, R2, t2 = geometric_transform(K, R, t, 25.0, 1.0, c, c)
    kp2 = project(KP3D, K2, R2, t2)
    d0, d1 = kp - c, kp2 - c
    ang = np.degrees(np.arctan2(d1[:, 1], d1[:, 0]) - np.arctan2(d0[:, 1], d0[:, 0]))
    np.testing.assert_allclose((ang + 180) % 360 - 180, 25.0, atol=1e-6)  # +θ: clockwise on screen (y down)
    np.testing.assert_allclose(np.linalg.norm(d1, axis=1), np.linalg.norm(d0, axis=1), rtol=1e-9)
    np.testing.assert_allclose(apply_affine(A, c[None])[0], c, atol=1e-9)


@pytest.mark.parametrize("s", [0.8, 1.0, 1.2])
def test_scale_and_translation_are_exactly_a_new_K(s):
    rgb, mask, K, R, t = scene(3)
    kp = project(KP3D, K, R, t)
    c_src, c_dst = np.array([150.2, 121.9]), np.array([60.5, 40.25])
    A, K2, R2, t2 = geometric_transform(K, R, t, 0.0, s, c_src, c_dst)
    np.testing.assert_array_equal(R2, R)
    np.testing.assert_allclose(t2, t)
    np.testing.assert_allclose(K2[[0, 1], [0, 1]], s * K[[0, 1], [0, 1]])
    np.testing.assert_allclose(K2[:2, 2], s * (K[:2, 2] - c_src) + c_dst)
    np.testing.assert_allclose(project(KP3D, K2, R2, t2), s * (kp - c_src) + c_dst, atol=1e-9)
    out = (96, 128)
    mask_r = render_box(K2, R2, t2, *out)[1]
    assert iou(warp_mask(mask, A, out), mask_r) > 0.93


def test_disabled_crop_is_a_pixel_copy_and_no_crop_is_identity():
    rgb, mask, K, R, t = scene(4)
    depth = np.where(mask, 420.0, 0.0).astype(np.float32)
    a = augment(rgb, mask, K, R, t, np.random.default_rng(0), AugmentConfig(enabled=False), (96, 128), depth=depth)
    dx, dy = -a.affine[:, 2]
    assert dx == int(dx) and dy == int(dy) and np.array_equal(a.affine[:, :2], np.eye(2))
    x0, y0 = int(dx), int(dy)
    np.testing.assert_array_equal(a.rgb, rgb[y0 : y0 + 96, x0 : x0 + 128])
    np.testing.assert_array_equal(a.mask, mask[y0 : y0 + 96, x0 : x0 + 128])
    np.testing.assert_array_equal(a.depth, depth[y0 : y0 + 96, x0 : x0 + 128])
    np.testing.assert_allclose(a.K[:2, 2], K[:2, 2] - [x0, y0])
    # centred on the mask's bounding box
    rows, cols = np.nonzero(a.mask)
    assert abs((cols.min() + cols.max()) / 2 - 63.5) <= 1 and abs((rows.min() + rows.max()) / 2 - 47.5) <= 1
    b = augment(rgb, mask, K, R, t, np.random.default_rng(0), AugmentConfig(enabled=False))
    np.testing.assert_array_equal(b.rgb, rgb)
    np.testing.assert_array_equal(b.K, K)
    # evaluation mode ignores the random knobs
    c = augment(rgb, mask, K, R, t, np.random.default_rng(5), AugmentConfig(), (96, 128), train=False)
    np.testing.assert_array_equal(c.rgb, a.rgb)
    np.testing.assert_array_equal(c.K, a.K)


@pytest.mark.parametrize("seed", range(24))
def test_random_combination_keeps_camera_pixels_and_mask_consistent(seed):
    rgb, mask, K, R, t = scene(100 + seed)
    out = (96, 96)
    depth = np.where(mask, 500.0 + np.arange(W)[None, :], 0.0).astype(np.float32)  # depth encodes the column
    cfg = AugmentConfig(**{**NO_PHOTO, "translate_frac": 0.25})
    a = augment(rgb, mask, K, R, t, np.random.default_rng(seed), cfg, out, depth=depth)
    kp, kp2 = project(KP3D, K, R, t), project(KP3D, a.K, a.R_m2c, a.t_m2c)
    # keypoints: the image's 2D map, rebuilt from first principles, vs the new camera
    info = a.info
    expected = _roll_map(K, info["theta_deg"], _center(mask), info["center_dst"], info["scale"])(kp)
    assert np.max(np.abs(expected - kp2)) < 0.5
    assert np.max(np.abs(apply_affine(a.affine, kp) - kp2)) < 1e-6
    # the mask moves with the image: original mask warped by the affine fitted to the keypoints
    A_fit = np.linalg.lstsq(np.c_[kp, np.ones(len(kp))], kp2, rcond=None)[0].T  # (2, 3) least squares
    assert iou(warp_mask(mask, A_fit, out), a.mask) > 0.97
    # ... and matches a re-render with the augmented camera
    assert iou(render_box(a.K, a.R_m2c, a.t_m2c, *out)[1], a.mask) > 0.9
    # ≥ 0.8 of the object stays in the output: re-render on a padded canvas
    pad = 200
    Kp = a.K.copy()
    Kp[:2, 2] += pad
    full = render_box(Kp, a.R_m2c, a.t_m2c, out[0] + 2 * pad, out[1] + 2 * pad)[1]
    inside = full[pad : pad + out[0], pad : pad + out[1]].sum() / full.sum()
    assert inside >= 0.8 - 0.02
    # depth travelled with nearest-neighbour sampling: the value at p is the source column of A⁻¹ p
    rr, cc = np.nonzero(a.depth > 0)
    src = apply_affine(cv2.invertAffineTransform(a.affine), np.c_[cc, rr])
    assert np.max(np.abs(a.depth[rr, cc] - 500.0 - src[:, 0])) <= 1.0 + 1e-3
    np.testing.assert_allclose(a.t_m2c[2], t[2])  # a roll keeps z


def _center(mask):
    rows, cols = np.nonzero(mask)
    return np.array([(cols.min() + cols.max()) / 2, (rows.min() + rows.max()) / 2])


def test_object_larger_than_the_output_is_shrunk_to_fit():
    rgb, mask, K, R, t = scene(7, z=300.0)
    for train in (False, True):
        a = augment(rgb, mask, K, R, t, np.random.default_rng(0), AugmentConfig(**NO_PHOTO), (48, 48), train=train)
        full = render_box(a.K, a.R_m2c, a.t_m2c, 48, 48)[1]
        pad = 100
        Kp = a.K.copy()
        Kp[:2, 2] += pad
        big = render_box(Kp, a.R_m2c, a.t_m2c, 248, 248)[1]
        assert full.sum() / big.sum() >= 0.78
        assert a.info["scale"] < 1.0 or train
        np.testing.assert_allclose(
            apply_affine(a.affine, project(KP3D, K, R, t)), project(KP3D, a.K, a.R_m2c, a.t_m2c), atol=1e-6
        )


def test_photometric_ops_leave_geometry_untouched():
    rgb, mask, K, R, t = scene(8)
    full = mask.copy()
    base = augment(rgb, mask, K, R, t, np.random.default_rng(9), AugmentConfig(**NO_PHOTO), (96, 96), mask_full=full)
    photo = dict(color_prob=1.0, blur_prob=1.0, noise_prob=1.0, background_prob=1.0, occlusion_prob=0.0)
    p = augment(rgb, mask, K, R, t, np.random.default_rng(9), AugmentConfig(**photo), (96, 96), mask_full=full)
    for f in ("K", "R_m2c", "t_m2c", "affine", "mask", "mask_full"):
        np.testing.assert_array_equal(getattr(p, f), getattr(base, f))
    assert np.mean(p.rgb != base.rgb) > 0.5
    # occlusion: only the visible mask shrinks
    o = augment(
        rgb,
        mask,
        K,
        R,
        t,
        np.random.default_rng(9),
        AugmentConfig(**{**NO_PHOTO, "occlusion_prob": 1.0}),
        (96, 96),
        mask_full=full,
    )
    for f in ("K", "R_m2c", "t_m2c", "affine", "mask_full"):
        np.testing.assert_array_equal(getattr(o, f), getattr(base, f))
    assert np.all(o.mask <= base.mask) and o.mask.sum() < base.mask.sum()
    assert o.mask.sum() >= (1 - 0.35) * base.mask.sum() - 1


def test_background_replacement_keeps_object_pixels():
    rgb, mask, K, R, t = scene(10)
    base = augment(rgb, mask, K, R, t, np.random.default_rng(3), AugmentConfig(**NO_PHOTO), (96, 96))
    b = augment(
        rgb, mask, K, R, t, np.random.default_rng(3), AugmentConfig(**{**NO_PHOTO, "background_prob": 1.0}), (96, 96)
    )
    np.testing.assert_array_equal(b.rgb[b.mask], base.rgb[base.mask])
    assert np.mean(np.any(b.rgb[~b.mask] != base.rgb[~base.mask], axis=-1)) > 0.9
    bg = procedural_texture(20, 30, np.random.default_rng(0))
    keep = np.zeros((20, 30), bool)
    keep[5:10, 5:10] = True
    img = np.zeros((20, 30, 3), np.uint8)
    out = replace_background(img, keep, bg)
    assert np.all(out[keep] == 0) and np.array_equal(out[~keep], bg[~keep])


def test_background_from_image_files(tmp_path):
    rgb, mask, K, R, t = scene(11)
    path = tmp_path / "bg.png"
    cv2.imwrite(str(path), np.full((50, 70, 3), (10, 200, 30), np.uint8))  # BGR on disk
    cfg = AugmentConfig(**{**NO_PHOTO, "background_prob": 1.0, "background_images": (str(path),)})
    a = augment(rgb, mask, K, R, t, np.random.default_rng(0), cfg, (96, 96))
    assert np.all(a.rgb[~a.mask] == (30, 200, 10))
    cfg = AugmentConfig(**{**NO_PHOTO, "background_prob": 1.0, "background_images": (str(tmp_path / "missing.png"),)})
    with pytest.raises(FileNotFoundError, match="missing.png"):
        augment(rgb, mask, K, R, t, np.random.default_rng(0), cfg, (96, 96))


def test_random_occlusion_updates_mask_and_depth():
    rgb, mask, K, R, t = scene(12)
    depth = np.where(mask, 420.0, 0.0).astype(np.float32)
    rng = np.random.default_rng(4)
    img2, mask2, occ = random_occlusion(rgb, mask, rng, max_patches=3, max_fraction=0.5)
    assert occ.any()
    np.testing.assert_array_equal(mask2, mask & ~occ)
    assert np.sum(mask & occ) <= 0.5 * mask.sum()
    np.testing.assert_array_equal(img2[~occ], rgb[~occ])
    cfg = AugmentConfig(**{**NO_PHOTO, "occlusion_prob": 1.0})
    a = augment(rgb, mask, K, R, t, np.random.default_rng(1), cfg, depth=depth)
    base = augment(rgb, mask, K, R, t, np.random.default_rng(1), AugmentConfig(**NO_PHOTO), depth=depth)
    hidden = base.mask & ~a.mask
    assert hidden.any() and np.all(a.mask <= base.mask) and np.all(a.depth[hidden] == 0)
    np.testing.assert_array_equal(a.depth[a.mask], base.depth[a.mask])


def test_determinism_under_a_seed():
    rgb, mask, K, R, t = scene(13)
    cfg = AugmentConfig(color_prob=1.0, blur_prob=1.0, noise_prob=1.0, background_prob=1.0, occlusion_prob=1.0)
    a = augment(rgb, mask, K, R, t, np.random.default_rng(42), cfg, (96, 96))
    b = augment(rgb, mask, K, R, t, np.random.default_rng(42), cfg, (96, 96))
    c = augment(rgb, mask, K, R, t, np.random.default_rng(43), cfg, (96, 96))
    for f in ("rgb", "mask", "K", "R_m2c", "t_m2c", "affine"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.rgb, c.rgb) and not np.array_equal(a.K, c.K)


def test_augment_sample_returns_a_sample():
    rgb, mask, K, R, t = scene(14)
    s = Sample(rgb=rgb, mask=mask, K=K, R_m2c=R, t_m2c=t, obj_id=5, source="box:14")
    s2, a = augment_sample(s, np.random.default_rng(0), AugmentConfig(), (64, 80))
    assert isinstance(s2, Sample) and s2.rgb.shape == (64, 80, 3) and s2.obj_id == 5 and s2.source == "box:14"
    np.testing.assert_array_equal(s2.K, a.K)


def test_photometric_primitives():
    rng = np.random.default_rng(0)
    img = procedural_texture(40, 50, rng)
    assert img.shape == (40, 50, 3) and img.dtype == np.uint8 and img.std() > 3
    np.testing.assert_array_equal(color_jitter(img, rng, 0.0, 0.0, 0.0, 0.0), img)
    grey = np.full((10, 10, 3), 100, np.uint8)
    np.testing.assert_array_equal(color_jitter(grey, rng, 0.0, 0.0, 0.0, 0.5), grey)  # hue can't change grey
    brighter = color_jitter(grey, np.random.default_rng(1), 0.5, 0.0, 0.0, 0.0)
    assert len(np.unique(brighter)) == 1 and 50 <= brighter[0, 0, 0] <= 150
    delta = np.zeros((21, 21, 3), np.uint8)
    delta[10, 10] = 255
    blurred = gaussian_blur(delta, 1.5).astype(float)
    assert blurred[10, 10, 0] < 255 and blurred[10, 10, 0] == blurred.max()
    assert blurred[10, 8, 0] == pytest.approx(blurred[10, 12, 0]) and blurred[8, 10, 0] == pytest.approx(
        blurred[12, 10, 0]
    )
    noisy = sensor_noise(np.full((100, 100, 3), 128, np.uint8), rng, 5.0).astype(float)
    assert abs(noisy.mean() - 128) < 0.5 and 4.5 < noisy.std() < 5.5


def test_random_size_choices():
    sizes = random_size_choices((240, 320))
    assert sizes[-1] == (240, 320) and sizes[0][0] == 184
    for h, w in sizes:
        assert h % 8 == 0 and w % 8 == 0 and 180 <= h <= 240 and w <= 320
        assert abs(w / h - 320 / 240) < 8 / h
    assert random_size_choices((256, 256), (128, 128))[0] == (128, 128)
    with pytest.raises(ValueError, match="max_size"):
        random_size_choices((250, 320))


def test_bad_inputs_raise_named_errors():
    rgb, mask, K, R, t = scene(15)
    with pytest.raises(ValueError, match="rgb"):
        augment(rgb.astype(np.float32), mask, K, R, t, np.random.default_rng(0))
    with pytest.raises(ValueError, match="mask"):
        augment(rgb, mask[:-1], K, R, t, np.random.default_rng(0))
    with pytest.raises(ValueError, match="R_m2c"):
        augment(rgb, mask, K, 2 * R, t, np.random.default_rng(0), AugmentConfig(), (64, 64))
    with pytest.raises(ValueError, match="scale_range"):
        AugmentConfig(scale_range=(1.2, 0.8))


def test_the_config_gives_every_field_and_the_defaults_equal_it():
    from dataclasses import fields

    from hvnet.common.config import load_config
    from hvnet.data.spec import augment_config

    yaml_aug = load_config("train").data.augment
    assert set(yaml_aug) == {f.name for f in fields(AugmentConfig)}  # configs/data/bop.yaml lists every field
    assert augment_config(yaml_aug) == AugmentConfig()  # the library defaults are that YAML
    assert AugmentConfig.identity() == AugmentConfig(enabled=False)
    partial = {k: v for k, v in yaml_aug.items() if k != "hue"}
    with pytest.raises(ValueError, match=r"data.augment: missing keys \['hue'\]"):
        augment_config(partial)
