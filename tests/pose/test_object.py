"""hvnet.pose.ObjectInfo: validation and the round trips through plain data (checkpoint, JSON)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hvnet.keypoints import DOCKING_RING_ANGLES, circle_keypoints
from hvnet.pose import ObjectInfo


def _ring(**kw):
    kp = circle_keypoints(234.5, DOCKING_RING_ANGLES)
    return ObjectInfo(obj_id=1, name="docking_ring", diameter_mm=469.0, symmetric=False, keypoints_3d=kp, **kw)


def test_round_trip_through_json():
    o = _ring(bbox_3d=[[-234.5, -234.5, -10.0], [234.5, 234.5, 10.0]])
    back = ObjectInfo.from_dict(json.loads(json.dumps(o.to_dict())))
    assert (back.obj_id, back.name, back.diameter_mm, back.symmetric) == (1, "docking_ring", 469.0, False)
    np.testing.assert_array_equal(back.keypoints_3d, o.keypoints_3d)
    np.testing.assert_array_equal(back.bbox_3d, o.bbox_3d)
    assert back.num_keypoints == 9 and back.model_points is None


def test_checkpoint_layout_keeps_keypoints_beside_the_object():
    o = _ring()
    d = {k: v for k, v in o.to_dict().items() if k in ("obj_id", "name", "diameter_mm", "symmetric")}
    back = ObjectInfo.from_dict(d, keypoints_3d=o.keypoints_3d, model_points=np.zeros((4, 3)))
    assert back.model_points.shape == (4, 3)
    with pytest.raises(ValueError, match="keypoints_3d"):
        ObjectInfo.from_dict(d)


def test_copies_and_defaults():
    o = _ring()
    assert (
        ObjectInfo(obj_id=8, name="", diameter_mm=1.0, symmetric=0, keypoints_3d=np.zeros((4, 3))).name == "obj_000008"
    )
    pts = np.random.default_rng(0).normal(size=(50, 3))
    o2 = o.with_model_points(pts).with_keypoints(pts[:5])
    assert o2.num_keypoints == 5 and o2.model_points.shape == (50, 3) and o.model_points is None


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("diameter_mm", 0.0, "diameter_mm"),
        ("diameter_mm", float("nan"), "diameter_mm"),
        ("keypoints_3d", np.zeros((4, 2)), "keypoints_3d"),
        ("model_points", np.full((3, 3), np.inf), "model_points"),
        ("bbox_3d", np.zeros((3, 3)), "bbox_3d"),
        ("obj_id", 1.5, "obj_id"),
    ],
)
def test_bad_values_are_named(field, value, match):
    args = dict(obj_id=1, name="x", diameter_mm=10.0, symmetric=False, keypoints_3d=np.zeros((4, 3)))
    args[field] = value
    with pytest.raises(ValueError, match=match):
        ObjectInfo(**args)
