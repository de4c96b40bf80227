"""``hvnet synth`` through a lens (``dist_coeffs``): the distorted render undistorted with OpenCV is the
pinhole render, masks included; scene_camera.json records the coefficients and the reader passes them on."""

from __future__ import annotations

import json

import cv2
import numpy as np

from hvnet.data.io.bop_reader import BopReader
from hvnet.data.synth.smoke import make_smoke_dataset

DIST = [-0.25, 0.08, 0.001, -0.001, 0.0]


def _frames(root):
    reader = BopReader(root, "test")
    return [reader.get_sample(i) for i in range(len(reader))]


def test_a_distorted_render_undistorted_is_the_pinhole_render(tmp_path):
    flat = make_smoke_dataset(tmp_path / "pinhole", num_images=2, width=128, height=96, seed=3)
    lens = make_smoke_dataset(
        tmp_path / "lens", num_images=2, width=128, height=96, seed=3, overrides=[f"dist_coeffs={DIST}"]
    )
    cams = json.loads(next((lens / "test").glob("*/scene_camera.json")).read_text())
    assert all(c["dist_coeffs"] == DIST for c in cams.values())
    assert "dist_coeffs" not in next(
        iter(json.loads(next((flat / "test").glob("*/scene_camera.json")).read_text()).values())
    )
    inner = (slice(16, 80), slice(20, 108))
    for a, b in zip(_frames(flat), _frames(lens), strict=True):
        assert "dist_coeffs" not in a.meta
        np.testing.assert_array_equal(b.meta["dist_coeffs"], DIST)
        np.testing.assert_array_equal(a.K, b.K)
        assert np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean() > 1.0  # the lens changed the image
        back = cv2.undistort(b.rgb, b.K, np.asarray(DIST))
        diff = np.abs(back[inner].astype(int) - a.rgb[inner].astype(int))
        assert np.median(diff) <= 2 and diff.mean() < 6
        mask = cv2.undistort(b.mask.astype(np.uint8), b.K, np.asarray(DIST)) > 0
        iou = (mask & a.mask).sum() / max((mask | a.mask).sum(), 1)
        assert iou > 0.9
