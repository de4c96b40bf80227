"""Zoom-in training samples: scale-normalised crops whose K, R, t stay exact, plus the localiser's frames."""

import cv2
import numpy as np
import pytest

from hvnet.data.io.records import Sample
from hvnet.data.samples.augment import AugmentConfig, ZoomConfig, augment
from hvnet.data.samples.dataset import KeypointDataset
from hvnet.geometry import project
from hvnet.geometry.zoom import box_from_mask, crop_camera, zoom_affine

K = np.array([[300.0, 0.0, 159.5], [0.0, 300.0, 119.5], [0.0, 0.0, 1.0]])
CUBE = np.array([[x, y, z] for x in (-30, 30) for y in (-30, 30) for z in (-30, 30)], dtype=np.float64)


def _scene(t, R=None, size=(240, 320)):
    """A frame with the cube's projected hull as the (visible) mask and a texture on it."""
    h, w = size
    uv = project(CUBE, K, np.eye(3) if R is None else R, t)
    mask = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.round(uv).astype(np.int32)), 1)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, size=(h, w, 3), dtype=np.uint8)
    return rgb, mask.astype(bool)


@pytest.mark.parametrize("z", [400.0, 900.0])
def test_unjittered_zoom_is_the_runtime_crop(z):
    t = np.array([40.0, -25.0, z])
    rgb, mask = _scene(t)
    zoom = ZoomConfig(size=64, padding=0.5)
    a = augment(rgb, mask, K, np.eye(3), t, np.random.default_rng(0), AugmentConfig.identity(), None, False, zoom=zoom)
    A = zoom_affine(box_from_mask(mask), 64, 0.5)
    np.testing.assert_allclose(a.affine, A, atol=1e-12)
    np.testing.assert_allclose(a.K, crop_camera(K, A), atol=1e-9)
    expected = cv2.warpAffine(rgb, A, (64, 64), flags=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(a.rgb, expected)
    # every distance gives the same apparent size: the mask's box spans 64 / 1.5 px
    b = box_from_mask(a.mask)
    side = max(b[2] - b[0] + 1, b[3] - b[1] + 1)
    assert abs(side - 64 / 1.5) <= 2.0


def test_jittered_zoom_keeps_projection_exact():
    t = np.array([10.0, 5.0, 600.0])
    rgb, mask = _scene(t)
    cfg = AugmentConfig(rotation_deg=20.0)
    zoom = ZoomConfig(size=96)
    sizes = []
    for i in range(20):
        a = augment(rgb, mask, K, np.eye(3), t, np.random.default_rng(i), cfg, None, True, zoom=zoom)
        assert a.rgb.shape == (96, 96, 3)
        uv = project(CUBE, K, np.eye(3), t)
        uv2 = project(CUBE, a.K, a.R_m2c, a.t_m2c)
        np.testing.assert_allclose(uv2, uv @ a.affine[:, :2].T + a.affine[:, 2], atol=1e-6)
        sizes.append(a.info["scale"])
    assert max(sizes) / min(sizes) > 1.2  # dynamic zoom-in: the scale is jittered


def test_zoom_config_is_checked():
    with pytest.raises(ValueError, match="zoom.size"):
        ZoomConfig(size=4)
    with pytest.raises(ValueError, match="zoom.scale_jitter"):
        ZoomConfig(scale_jitter=1.5)
    assert ZoomConfig(enabled=False).checkpoint_entry() is None
    for kw, name in (
        ({"roll_axis": [0.0, 0.0, 0.0]}, "zoom.roll_axis"),
        ({"roll_axis": [1.0, 0.0]}, "zoom.roll_axis"),
        ({"roll_prob": 1.5}, "zoom.roll_prob"),
        ({"roll_prob": True}, "zoom.roll_prob"),
        ({"roll_jitter_deg": -1.0}, "zoom.roll_jitter_deg"),
    ):
        with pytest.raises(ValueError, match=name):
            ZoomConfig(**kw)
    z = ZoomConfig(size=64, roll_axis=[2.0, 0.0, 0.0])
    assert z.roll_axis == (1.0, 0.0, 0.0)
    assert z.checkpoint_entry() == {"size": 64, "padding": 0.5, "roll_axis": [1.0, 0.0, 0.0]}
    assert "roll_axis" not in ZoomConfig(size=64).checkpoint_entry()


def test_roll_normalised_crops_turn_the_axis_up_and_stay_exact():
    """roll_prob=1, no jitter: every training crop has the model's +x pointing up (the canonical roll of the
    second pass); roll_prob=0.5: about half of them; the crop's K, R, t stay exact either way."""
    from hvnet.geometry import euler_to_matrix
    from hvnet.geometry.zoom import ROLL_TARGET_DEG, roll_angle_deg

    t = np.array([10.0, 5.0, 600.0])
    R = euler_to_matrix([20.0, -15.0, 110.0])
    rgb, mask = _scene(t, R)
    cfg = AugmentConfig(rotation_deg=180.0)
    canon = ZoomConfig(size=64, roll_axis=(1.0, 0.0, 0.0), roll_prob=1.0, roll_jitter_deg=0.0)
    half = ZoomConfig(size=64, roll_axis=(1.0, 0.0, 0.0), roll_prob=0.5, roll_jitter_deg=5.0)
    uv = project(CUBE, K, R, t)
    angles = {"canon": [], "half": []}
    for i in range(40):
        for name, zoom in (("canon", canon), ("half", half)):
            a = augment(rgb, mask, K, R, t, np.random.default_rng(i), cfg, None, True, zoom=zoom)
            np.testing.assert_allclose(project(CUBE, a.K, a.R_m2c, a.t_m2c), uv @ a.affine[:, :2].T + a.affine[:, 2],
                                       atol=1e-6)  # fmt: skip
            angles[name].append(roll_angle_deg(a.R_m2c, (1.0, 0.0, 0.0)))
    np.testing.assert_allclose(angles["canon"], ROLL_TARGET_DEG, atol=1e-6)
    near = np.abs((np.array(angles["half"]) - ROLL_TARGET_DEG + 180.0) % 360.0 - 180.0) <= 5.0 + 1e-9
    assert 10 <= near.sum() <= 30  # ≈ half canonical (± 5°), the rest anywhere in ± 180°


class _Source:
    def __init__(self, n=4):
        self.items = []
        for i in range(n):
            t = np.array([20.0 * i - 30, 10.0, 500.0 + 100 * i])
            rgb, mask = _scene(t)
            self.items.append(Sample(rgb=rgb, mask=mask, K=K, R_m2c=np.eye(3), t_m2c=t, obj_id=1))

    def __len__(self):
        return len(self.items)

    def get_sample(self, i):
        return self.items[i]

    def keypoints_3d(self, obj_id):
        return CUBE


def test_dataset_items_carry_the_localiser_frame():
    src = _Source()
    ds = KeypointDataset(src, zoom=ZoomConfig(size=64), localizer_size=(60, 80), train=False)
    for i in range(len(ds)):
        item = ds[i]
        assert item["image"].shape == (3, 64, 64)
        assert item["loc_image"].shape == (3, 60, 80) and item["loc_mask"].shape == (60, 80)
        # the localiser mask is the frame's mask resized: its box maps back onto the frame's box
        b_small = box_from_mask(item["loc_mask"].numpy() > 0.5)
        b_frame = box_from_mask(src.items[i].mask)
        np.testing.assert_allclose(b_small, (b_frame + 0.5) / 4.0 - 0.5, atol=1.0)
        # and the crop's keypoints are the projection with the crop camera
        kp = project(CUBE, item["K"].double().numpy(), item["R_m2c"].double().numpy(), item["t_m2c"].double().numpy())
        np.testing.assert_allclose(item["keypoints_2d"].numpy(), kp, atol=1e-3)
    with pytest.raises(ValueError, match="localizer_size"):
        KeypointDataset(src, localizer_size=(4, 4))
