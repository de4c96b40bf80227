"""Beacon line extraction (the L–V paper §2) on rendered shore-plug frames and synthetic images."""

import cv2
import numpy as np
import pytest

from hvnet.baselines.lv.extraction import (
    ExtractionParams,
    extract_beacon_line,
    fit_line,
    segment_beacon,
    select_similar_slope,
)
from hvnet.baselines.lv.pipeline import detector_box
from hvnet.baselines.lv.sim import plug_rotation
from hvnet.data.render import Light
from hvnet.data.synth.objects import BEACON_YELLOW


def line_errors(line, gt):
    """Largest distance (px) of the true ends from L, and the angle (°) between them."""
    d = (line.end - line.start) / np.linalg.norm(line.end - line.start)
    n = np.array([-d[1], d[0]])
    g = gt[1] - gt[0]
    ang = np.degrees(np.arccos(min(1.0, abs(d @ g) / np.linalg.norm(g))))
    return float(np.abs((gt - line.start) @ n).max()), float(ang)


POSES = [(th, ph) for th in (-20.0, 0.0, 15.0) for ph in (-20.0, 0.0, 15.0)]


@pytest.mark.parametrize("fit,max_px,max_deg", [("band", 1.0, 0.5), ("endpoints", 1.5, 1.0)])
def test_finds_the_rendered_beacon_line(plug_scene, grey_background, fit, max_px, max_deg):
    """The band fit is within 1 px and 0.5° of the beacon face's true centre line; the
    paper's endpoint fit within 1.5 px and 1° (Zhang–Suen's skeleton of an even-width
    band sits half a pixel up-left of its centre, and its jaggies tilt L at 1.1 m)."""
    params = ExtractionParams(fit=fit)
    depths = (500.0, 800.0, 1100.0)
    for z in depths:
        for th, ph in POSES:
            R, t = plug_rotation(th, ph), np.array([30.0, -20.0, z])
            out = plug_scene.render(R, t, Light(), grey_background)
            box = detector_box(out["mask"], 0.05, 4, out["mask"].shape)
            line = extract_beacon_line(out["rgb"], box, params)
            assert line.ok, (th, ph, z, line.status)
            off, ang = line_errors(line, plug_scene.beacon_line_px(R, t))
            assert off < max_px and ang < max_deg, (fit, th, ph, z, off, ang)
            assert line.start[1] < line.end[1]  # S is the upper end
            assert line.skeleton.sum() < 0.5 * line.beacon_mask.sum()  # thinned


def test_beacon_segmentation_is_eq1_on_hue():
    img = np.zeros((4, 6, 3), np.uint8)
    img[:, :2] = BEACON_YELLOW
    img[:, 2:4] = (40, 160, 40)  # green
    img[:, 4] = (120, 100, 10)  # dark yellow, still inside the band
    img[:, 5] = (30, 28, 25)  # dark grey: hue meaningless, rejected by S/V
    m = segment_beacon(img, ExtractionParams())
    np.testing.assert_array_equal(m[0], [True, True, False, False, True, False])
    # Hue thresholds with T₁ > T₂ wrap through red (0/179).
    red = np.zeros((1, 2, 3), np.uint8)
    red[0, 0], red[0, 1] = (250, 20, 30), (20, 20, 250)
    m = segment_beacon(red, ExtractionParams(hue=(170, 10)))
    np.testing.assert_array_equal(m[0], [True, False])


def test_no_beacon_and_no_segment_statuses():
    grey = np.full((60, 80, 3), 90, np.uint8)
    assert extract_beacon_line(grey).status == "no_beacon_pixels"
    dots = grey.copy()
    dots[::6, ::6] = BEACON_YELLOW  # many isolated beacon-coloured pixels: no line through them
    res = extract_beacon_line(dots)
    assert res.status == "no_segments" and res.start is None and not res.ok
    assert extract_beacon_line(grey, roi=(100, 100, 120, 120)).status == "empty_region"
    with pytest.raises(ValueError, match="rgb"):
        extract_beacon_line(np.zeros((5, 5)))
    with pytest.raises(ValueError, match="roi"):
        extract_beacon_line(grey, roi=(0, 0, 1))


def test_segment_selection_and_least_squares():
    segs = np.array(
        [
            [10.0, 0.0, 10.0, 100.0],  # the longest: vertical
            [12.0, 10.0, 13.0, 60.0],  # ~1.1° off, 2 px away: kept
            [60.0, 0.0, 60.0, 50.0],  # parallel but 50 px away: kept by slope only
            [0.0, 0.0, 50.0, 50.0],
        ]
    )  # 45°: dropped
    assert len(select_similar_slope(segs, 5.0)) == 3
    assert len(select_similar_slope(segs, 5.0, max_offset_px=10.0)) == 2
    # Orthogonal least squares is exact for a vertical line (a y-on-x regression is not).
    S, E = fit_line(np.array([[5.0, 3.0, 5.0, 40.0], [5.0, 50.0, 5.0, 90.0]]))
    np.testing.assert_allclose(S, [5.0, 3.0], atol=1e-4)
    np.testing.assert_allclose(E, [5.0, 90.0], atol=1e-4)


def test_a_drawn_stripe_is_found_at_its_centre():
    img = np.full((120, 120, 3), 40, np.uint8)
    pts = np.array([[50.0, 10.0], [62.0, 10.0], [72.0, 110.0], [60.0, 110.0]])  # 12 px wide, tilted
    cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], BEACON_YELLOW, shift=4)
    line = extract_beacon_line(img, params=ExtractionParams(fit="band"))
    off, ang = line_errors(line, np.array([[56.0, 10.0], [66.0, 110.0]]))
    assert off < 0.6 and ang < 0.3
