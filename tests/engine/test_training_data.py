"""The data config → sources → training datasets: `_target_` sources, the YAML's defaults, disjoint validation."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import compose_train

from hvnet.apps.data import build_training_data
from hvnet.common.plain import to_plain
from hvnet.data.io.sources import bop_source, hold_out_test, object_info, source_camera, split_image_ids
from hvnet.data.spec import source_from_spec, source_function, unused_source_keys
from hvnet.pose import ObjectInfo


def _data(root, *extra):
    return compose_train(["debug=smoke", f"data.root={root}", *extra]).data


def test_source_named_by_target_or_type_with_the_yaml_defaults(tiny_bop):
    d = _data(tiny_bop)
    assert d._target_ == "hvnet.data.io.sources.bop_source"
    src = source_from_spec(d)
    assert src.min_visib_fract == pytest.approx(0.1)  # configs/data/bop.yaml's, not a Python fallback
    by_type = source_from_spec({"type": "bop", "root": tiny_bop, "split": "train", "obj_id": 1, "batch_size": 2})
    assert len(by_type) == len(bop_source(tiny_bop, "train", 1)) == 8
    assert len(source_from_spec(d, image_ids=[[0, 1], [0, 2]])) == 2
    assert compose_train(["data=linemod"]).data._target_ == "hvnet.data.io.sources.linemod_source"


@pytest.mark.parametrize(
    ("spec", "error", "match"),
    [
        ({"type": "bop", "root": None}, ValueError, "data.root: required"),
        ({"type": "bop", "root": "/nonexistent/x"}, FileNotFoundError, "data.root: dataset folder not found"),
        ({"type": "coco", "root": "."}, ValueError, "data.type: expected one of"),
        ({"root": "."}, ValueError, "data._target_: required"),
        ({"type": "linemod", "_target_": "hvnet.data.io.sources.bop_source", "root": "."}, ValueError, "contradicts"),
    ],
)
def test_bad_data_specs_name_the_key(spec, error, match):
    with pytest.raises(error, match=match):
        source_from_spec(spec)


def test_source_keys_the_source_does_not_take_are_named(tiny_bop):
    linemod = to_plain(compose_train(["data=linemod", f"data.root={tiny_bop}"]).data)
    fn = source_function(linemod)
    assert unused_source_keys(linemod, fn) == []  # configs/data/linemod.yaml turns bop.yaml's BOP-only keys off
    with pytest.raises(ValueError, match=r"data: \['mask_source', 'min_visib_fract'\] set but .*linemod_source"):
        source_from_spec(linemod | {"min_visib_fract": 0.3, "mask_source": "files"}, strict=True)
    with pytest.raises(ValueError, match=r"data: \['scenes'\] set but"):
        build_training_data(linemod | {"scenes": [1]}, seed=0)
    assert unused_source_keys(to_plain(_data(tiny_bop)), bop_source) == []


def test_bop_obj_id_is_required(tiny_bop):
    with pytest.raises(ValueError, match="data: obj_id: required"):
        source_from_spec({"type": "bop", "root": tiny_bop, "split": "train", "obj_id": None})


def test_object_info_is_the_one_object_type(tiny_bop):
    src = bop_source(tiny_bop, "train", 1)
    obj = object_info(src, 1, max_points=50)
    assert isinstance(obj, ObjectInfo) and obj.name == "obj_000001" and obj.num_keypoints == 9
    assert obj.model_points.shape == (50, 3) and obj.diameter_mm > 0
    K = source_camera(src)
    assert K.shape == (3, 3) and K[2, 2] == 1.0


def test_held_out_validation_is_disjoint_by_image_id(tiny_bop):
    data = build_training_data(_data(tiny_bop), seed=0)
    train_ids = {tuple(k) for k in data.split["train_images"]}
    val_ids = {tuple(k) for k in data.split["val_images"]}
    assert len(train_ids) == 6 and len(val_ids) == 2 and not train_ids & val_ids
    assert len(data.train) == 6 and len(data.val) == 2 and data.camera_K.shape == (3, 3)
    assert split_image_ids([(0, i) for i in range(8)], 4) == ([(0, i) for i in (1, 2, 3, 5, 6, 7)], [(0, 0), (0, 4)])
    with pytest.raises(ValueError, match="data.val.val_every: must be ≥ 2"):
        build_training_data(_data(tiny_bop, "data.val.val_every=1"), seed=0)


def test_test_frames_are_held_out_of_training_and_validation(tiny_bop):
    """data.val.test_every: every n-th image id is a test frame (split.json test_images), then validation is
    every val_every-th of the rest, so best.pt is never chosen on the frames a run reports."""
    keys = [(0, i) for i in range(8)]
    assert hold_out_test(keys, 4) == ([(0, i) for i in (1, 2, 3, 5, 6, 7)], [(0, 0), (0, 4)])
    assert hold_out_test(keys, None) == (keys, [])
    data = build_training_data(_data(tiny_bop, "data.val.test_every=4", "data.val.val_every=3"), seed=0)
    test = [tuple(k) for k in data.split["test_images"]]
    val = [tuple(k) for k in data.split["val_images"]]
    train = [tuple(k) for k in data.split["train_images"]]
    assert test == [(0, 0), (0, 4)]
    assert val == [(0, 1), (0, 5)]  # positions 0 and 3 of the remaining (1, 2, 3, 5, 6, 7)
    assert train == [(0, 2), (0, 3), (0, 6), (0, 7)]
    assert len(data.train) == 4 and len(data.val) == 2
    assert build_training_data(_data(tiny_bop), seed=0).split["test_images"] == []  # the default: none
    with pytest.raises(ValueError, match=r"data.val.test_every: must be ≥ 2"):
        build_training_data(_data(tiny_bop, "data.val.test_every=1"), seed=0)
    # a separate validation list that names a test frame is refused: it would pick best.pt on a reported frame
    with pytest.raises(ValueError, match=r"data.val.image_ids: 1 validation images are test frames"):
        build_training_data(_data(tiny_bop, "data.val.test_every=4", "data.val.image_ids=[1,4]"), seed=0)
    sep = build_training_data(_data(tiny_bop, "data.val.test_every=4", "data.val.image_ids=[1,5]"), seed=0)
    assert [tuple(k) for k in sep.split["val_images"]] == [(0, 1), (0, 5)]
    assert [tuple(k) for k in sep.split["train_images"]] == [(0, 2), (0, 3), (0, 6), (0, 7)]
    assert [tuple(k) for k in sep.split["test_images"]] == [(0, 0), (0, 4)]


def test_extra_sources_take_the_primary_keys_they_do_not_give(tiny_bop):
    data = build_training_data(_data(tiny_bop, f"data.extra=[{{type:bop,root:{tiny_bop}}}]"), seed=0)
    assert data.split["extra_train_sources"] == [{"root": str(tiny_bop), "split": "train", "images": 8}]
    assert len(data.train) == 6 + 8
    np.testing.assert_array_equal(data.train.datasets[1].keypoints_3d(1), data.obj.keypoints_3d)
