"""One frame through the whole chain: a rendered frame gives the true pose; missing
beacon, missing depth, a missing target give statuses, never exceptions."""

import numpy as np

from hvnet.baselines.lv.pipeline import PipelineParams, estimate_frame
from hvnet.baselines.lv.sim import plug_rotation
from hvnet.data.render import Light


def render(plug_scene, grey_background, theta, phi, t):
    R, t = plug_rotation(theta, phi), np.asarray(t, float)
    return plug_scene.render(R, t, Light(), grey_background), R, t


def test_rendered_frame_gives_the_pose(plug_scene, grey_background, K):
    out, R, t = render(plug_scene, grey_background, 20.0, -10.0, (40.0, -20.0, 600.0))
    est = estimate_frame(out["rgb"], out["depth"], out["mask"], K)
    assert est.line.ok and est.center.ok and est.corners.ok
    for m in ("paper", "exact"):
        assert est.lv[m].status == "ok"
        assert abs(est.lv[m].phi_deg + 10.0) < 0.5
    # The exact solver on measured inputs: within a degree (the paper's form is ~1.5° high here).
    assert abs(est.lv["exact"].theta_deg - 20.0) < 1.0
    assert est.lv["paper"].theta_deg > est.lv["exact"].theta_deg
    np.testing.assert_allclose(est.center.cam, t, atol=2.0)  # surface depth + radius along the ray ≈ axis
    for name, pose in est.corner_poses.items():
        assert pose.ok and abs(pose.phi_deg + 10.0) < 3.0, name


def test_missing_inputs_give_statuses(plug_scene, grey_background, K):
    out, _, _ = render(plug_scene, grey_background, 180.0, 0.0, (0.0, 0.0, 700.0))  # beacon on the far side
    est = estimate_frame(out["rgb"], out["depth"], out["mask"], K)
    assert est.line.status == "no_beacon_pixels" and est.center.ok
    assert all(r.status == "no_line" and not r.ok for r in est.lv.values())
    assert est.corners.status == "no_beacon_pixels"
    assert all(p.status == "no_corners" for p in est.corner_poses.values())

    out, _, _ = render(plug_scene, grey_background, 20.0, 0.0, (0.0, 0.0, 700.0))
    for bad in (np.zeros_like(out["depth"]), np.full_like(out["depth"], np.nan)):  # depth 0 / NaN at the centre
        est = estimate_frame(out["rgb"], bad, out["mask"], K, corners=False)
        assert est.line.ok and est.center.status == "no_depth"
        assert all(r.status == "invalid_center" for r in est.lv.values())

    empty = np.zeros_like(out["mask"])
    est = estimate_frame(out["rgb"], out["depth"], empty, K)
    assert est.box is None and est.line.status == "empty_region" and est.center.status == "empty_mask"
    assert all(not r.ok for r in est.lv.values())


def test_mask_region_ignores_beacon_coloured_background(plug_scene, K):
    bg = np.full((480, 640, 3), 60, np.uint8)
    bg[:, :300] = (200, 170, 20)  # a yellow wall left of the plug, inside its box
    out, _, _ = render(plug_scene, bg, 10.0, 0.0, (-5.0, 0.0, 650.0))
    box_only = estimate_frame(out["rgb"], out["depth"], out["mask"], K, corners=False)
    masked = estimate_frame(out["rgb"], out["depth"], out["mask"], K, PipelineParams(region="mask"), corners=False)
    assert masked.line.ok and abs(masked.lv["exact"].theta_deg - 10.0) < 1.5
    assert box_only.line.beacon_mask.sum() > 2 * masked.line.beacon_mask.sum()
