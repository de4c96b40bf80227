"""Ours, the L–V paper §6: the rotation ψ about X_C from the beacon's length and from depth."""

import numpy as np
import pytest

from hvnet.baselines.lv.extraction import extract_beacon_line
from hvnet.baselines.lv.pipeline import detector_box
from hvnet.baselines.lv.sim import plug_rotation
from hvnet.baselines.lv.tilt import beacon_length_px, tilt_from_depth, tilt_from_length, tilt_sign_from_depth
from hvnet.data.render import Light
from hvnet.data.synth.objects import PLUG_BEACON_LENGTH_MM, PLUG_BEACON_RADIUS_MM
from hvnet.geometry import project


@pytest.mark.parametrize("psi", [-30.0, -12.0, 8.0, 25.0])
def test_length_inverts_the_exact_projection(K, psi):
    theta, phi, t = 15.0, -10.0, np.array([20.0, -10.0, 650.0])
    R = plug_rotation(theta, phi, psi)
    ends = np.array(
        [
            [0.0, -PLUG_BEACON_LENGTH_MM / 2, -PLUG_BEACON_RADIUS_MM],
            [0.0, PLUG_BEACON_LENGTH_MM / 2, -PLUG_BEACON_RADIUS_MM],
        ]
    )
    uv = project(ends, K, R, t)
    length = float(np.linalg.norm(uv[1] - uv[0]))
    res = tilt_from_length(
        length, theta, phi, t, K, PLUG_BEACON_RADIUS_MM, PLUG_BEACON_LENGTH_MM, sign=int(np.sign(psi))
    )
    assert res.status == "ok" and res.psi_deg == pytest.approx(psi, abs=0.01)
    longer = tilt_from_length(length + 50, theta, phi, t, K, PLUG_BEACON_RADIUS_MM, PLUG_BEACON_LENGTH_MM)
    assert longer.status == "at_zero" and longer.psi_deg == 0.0
    assert tilt_from_length(np.nan, theta, phi, t, K, 44.5, 120.0).status == "no_data"


def test_rendered_tilt_from_depth_and_length(plug_scene, grey_background, K):
    for psi in (-20.0, 20.0):
        R, t = plug_rotation(10.0, 5.0, psi), np.array([15.0, 10.0, 600.0])
        out = plug_scene.render(R, t, Light(), grey_background)
        box = detector_box(out["mask"], 0.05, 4, out["mask"].shape)
        line = extract_beacon_line(out["rgb"], box)
        assert tilt_sign_from_depth(out["depth"], out["mask"], line.start, line.end) == int(np.sign(psi))
        depth_est = tilt_from_depth(out["depth"], out["mask"], K, line.start, line.end)
        assert depth_est.ok and depth_est.psi_deg == pytest.approx(psi, abs=2.0)
        length = beacon_length_px(line.beacon_mask, line.roi[:2], line.start, line.end)
        true_uv = project(
            np.array([[0.0, -60.0, -PLUG_BEACON_RADIUS_MM], [0.0, 60.0, -PLUG_BEACON_RADIUS_MM]]), K, R, t
        )
        assert length == pytest.approx(np.linalg.norm(true_uv[1] - true_uv[0]), abs=2.0)
        est = tilt_from_length(
            length, 10.0, 5.0, t, K, PLUG_BEACON_RADIUS_MM, PLUG_BEACON_LENGTH_MM, sign=int(np.sign(psi))
        )
        assert est.ok and est.psi_deg == pytest.approx(psi, abs=4.0)
    assert tilt_from_depth(np.zeros((10, 10)), np.ones((10, 10), bool), K).status == "no_data"
