"""Symmetry-aware training targets: one image, one label, whichever equivalent pose its ground truth names."""

from __future__ import annotations

import numpy as np
import pytest

from hvnet.benchmarks.dataloader import SyntheticBoxSource
from hvnet.data.samples.augment import AugmentConfig
from hvnet.data.samples.dataset import KeypointDataset
from hvnet.data.spec import DataSettings
from hvnet.geometry import rot_z
from hvnet.pose import Symmetries

#: The test box (centred on its model origin) is the same solid after half a turn about z.
HALF_TURN_Z = np.eye(4)
HALF_TURN_Z[:3, :3] = rot_z(180.0)
BOX_SYMMETRY = Symmetries.from_models_info({"symmetries_discrete": [HALF_TURN_Z.ravel().tolist()]})


def BoxSource():
    return SyntheticBoxSource(num_samples=6, height=96, width=128)


class TurnedBoxSource(SyntheticBoxSource):
    """BoxSource's images with the ground truth named by the equivalent pose P·S (the same silhouette)."""

    def get_sample(self, i):
        s = SyntheticBoxSource(num_samples=6, height=96, width=128).get_sample(i)
        s.R_m2c, s.t_m2c = s.R_m2c @ HALF_TURN_Z[:3, :3], s.R_m2c @ HALF_TURN_Z[:3, 3] + s.t_m2c
        return s


def _items(source, symmetries, augment=None, train=False):
    ds = KeypointDataset(source, input_size=(64, 80), symmetries=symmetries, augment=augment, train=train)
    return [ds[i] for i in range(len(ds))]


@pytest.mark.parametrize("augmented", [False, True])
def test_equivalent_ground_truths_give_identical_targets(augmented):
    aug = AugmentConfig() if augmented else None
    a = _items(BoxSource(), BOX_SYMMETRY, aug, train=augmented)
    b = _items(TurnedBoxSource(num_samples=6, height=96, width=128), BOX_SYMMETRY, aug, train=augmented)
    plain_a = _items(BoxSource(), None, aug, train=augmented)
    plain_b = _items(TurnedBoxSource(num_samples=6, height=96, width=128), None, aug, train=augmented)
    differ = 0
    for x, y, px, py in zip(a, b, plain_a, plain_b, strict=True):
        np.testing.assert_array_equal(x["mask"].numpy(), y["mask"].numpy())  # the same view
        for key in ("keypoints_2d", "vectors", "heatmaps", "R_m2c", "t_m2c"):
            np.testing.assert_allclose(x[key].numpy(), y[key].numpy(), atol=1e-4, err_msg=key)
        differ += not np.allclose(px["keypoints_2d"].numpy(), py["keypoints_2d"].numpy(), atol=1e-2)
    assert differ == len(a)  # without symmetries the two labels of each view disagree


def test_objects_without_symmetries_keep_their_targets_bit_for_bit():
    aug = AugmentConfig()
    for sym in (Symmetries.none(), {1: Symmetries.none()}, {7: BOX_SYMMETRY}):
        for x, y in zip(_items(BoxSource(), None, aug, True), _items(BoxSource(), sym, aug, True), strict=True):
            assert x.keys() == y.keys()
            for key in x:
                assert np.array_equal(x[key].numpy(), y[key].numpy()), key


def test_bad_symmetries_argument_is_named():
    with pytest.raises(ValueError, match="symmetries"):
        KeypointDataset(BoxSource(), symmetries=[1, 2])


def test_data_symmetry_targets_is_checked_by_name():
    from hvnet.common.config import load_config
    from hvnet.common.plain import to_plain

    d = to_plain(load_config("train").data)
    assert DataSettings.from_mapping(d).symmetry_targets == "canonical"
    assert DataSettings.from_mapping({**d, "symmetry_targets": "none"}).symmetry_targets == "none"
    with pytest.raises(ValueError, match=r"data\.symmetry_targets"):
        DataSettings.from_mapping({**d, "symmetry_targets": "nearest"})
