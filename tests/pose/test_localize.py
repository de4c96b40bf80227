"""hvnet.pose.localize: the box of a probability map, in the frame."""

import cv2
import numpy as np
import pytest

from hvnet.pose.localize import box_from_probability, localize_frame


def test_best_component_wins_by_summed_probability():
    p = np.zeros((60, 80), np.float32)
    p[10:30, 10:40] = 0.9  # the object: 600 px
    p[45:50, 60:70] = 1.0  # clutter: 50 px
    loc = box_from_probability(p)
    np.testing.assert_array_equal(loc.box, [10, 10, 39, 29])
    assert loc.pixels == 600 and loc.score == pytest.approx(0.9)


def test_a_broken_annulus_stays_one_object():
    """The docking ring's mask is an annulus: pieces a pixel or two apart are one box, far clutter is not."""
    p = np.zeros((64, 80), np.float32)
    cv2.circle(p, (40, 30), 15, 0.9, thickness=2)
    p[28:33, :] = 0.0  # an occluding bar cuts the ring into two arcs 5 px apart
    p[5:8, 70:76] = 0.95  # clutter far away
    loc = box_from_probability(p)
    np.testing.assert_array_equal(loc.box, [24, 14, 56, 46])


def test_nothing_found():
    assert box_from_probability(np.zeros((10, 10))) is None
    p = np.zeros((10, 10))
    p[3, 3] = 0.9
    assert box_from_probability(p, min_pixels=4) is None


def test_localize_frame_maps_back_through_the_resize():
    frame = np.zeros((480, 640), np.float32)
    frame[100:180, 240:400] = 1.0
    small = cv2.resize(frame, (160, 120), interpolation=cv2.INTER_AREA)
    loc = localize_frame(small, (480, 640))
    np.testing.assert_allclose(loc.box, [240, 100, 399, 179])


def test_bad_shape():
    with pytest.raises(ValueError, match="prob"):
        box_from_probability(np.zeros((2, 3, 4)))
