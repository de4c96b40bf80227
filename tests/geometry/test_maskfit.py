"""hvnet.geometry.maskfit: the pose fitted to keypoints and the object's mask.

Truth: a brute-force distance transform, a linear field (the bilinear interpolant is exact there), central
differences of the residuals, and the docking ring's silhouette rasterised here with OpenCV from its mesh at
a known pose, against keypoints that image the ring's planar mirror pose; for the coverage term, a box's
silhouette (rasterised the same way) against keypoints that a PnP reads as a pose too far away.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hvnet.data.synth.objects import box_mesh, docking_ring
from hvnet.eval.metrics import add
from hvnet.geometry import axis_angle_to_matrix, matrix_to_axis_angle, project
from hvnet.geometry.maskfit import (
    OUTLINE_POINTS,
    MaskEvidence,
    _Problem,
    fit_pose_to_mask,
    mask_distance,
    mask_evidence,
    mask_fit_cost,
    sample_distance,
)
from hvnet.geometry.pnp import planar_mirror_pose
from hvnet.geometry.rotations import euler_to_matrix
from hvnet.keypoints import farthest_point_sampling
from hvnet.pose import MASK_COVERAGE_WEIGHT, MASK_FIT_WEIGHT, keypoints_to_pose
from hvnet.pose.object import track_points_3d

K = np.array([[572.0, 0.0, 320.0], [0.0, 572.0, 240.0], [0.0, 0.0, 1.0]])
IDENTITY = np.hstack([np.eye(2), np.zeros((2, 1))])


def rot_err_deg(Ra, Rb):
    return float(np.degrees(np.linalg.norm(matrix_to_axis_angle(Ra @ Rb.T))))


def test_mask_distance_is_the_exact_euclidean_distance_to_the_nearest_object_pixel():
    rng = np.random.default_rng(0)
    prob = rng.uniform(size=(23, 31)) ** 6  # a few pixels above 0.5
    D = mask_distance(prob, 0.5)
    obj = np.argwhere(prob > 0.5)
    ii, jj = np.mgrid[0:23, 0:31]
    brute = np.sqrt(((ii[..., None] - obj[:, 0]) ** 2 + (jj[..., None] - obj[:, 1]) ** 2).min(-1))
    np.testing.assert_allclose(D, brute, atol=1e-3)
    np.testing.assert_array_equal(mask_distance(prob > 0.5), D)  # a bool mask is its own object pixels
    assert mask_distance(np.zeros((5, 5))) is None
    assert mask_evidence(np.zeros((5, 5)), IDENTITY, np.ones((1, 3))) is None
    with pytest.raises(ValueError, match="mask: expected an \\(h, w\\) array"):
        mask_distance(np.zeros((5,)))


def test_sample_distance_is_bilinear_inside_and_the_border_value_beyond_it():
    h, w = 12, 17
    ii, jj = np.mgrid[0:h, 0:w]
    D = 5.0 + 0.3 * jj + 0.2 * ii  # linear: its bilinear interpolant is itself
    uv = np.array([[3.25, 4.5], [0.0, 0.0], [16.0, 11.0], [7.999, 2.001]])
    val, grad = sample_distance(D, uv)
    np.testing.assert_allclose(val, 5.0 + 0.3 * uv[:, 0] + 0.2 * uv[:, 1], atol=1e-12)
    np.testing.assert_allclose(grad, np.tile([0.3, 0.2], (4, 1)), atol=1e-12)
    out = np.array([[-3.0, 4.0], [20.0, 5.0], [19.0, 15.0]])  # left of, right of, beyond a corner
    val, grad = sample_distance(D, out)
    border = np.array([[0.0, 4.0], [16.0, 5.0], [16.0, 11.0]])
    np.testing.assert_allclose(val, 5.0 + border @ [0.3, 0.2], atol=1e-12)
    np.testing.assert_allclose(grad, [[0.0, 0.2], [0.0, 0.2], [0.0, 0.0]], atol=1e-12)  # along the border only


def test_the_analytic_jacobian_matches_central_differences():
    rng = np.random.default_rng(1)
    ii, jj = np.mgrid[0:480, 0:640]
    D = 1.0 + 0.02 * jj + 0.013 * ii  # linear, so the interpolant's gradient is exact everywhere
    X = rng.uniform(-60, 60, (9, 3))
    P = rng.uniform(-80, 80, (40, 3))
    R, t = euler_to_matrix((10.0, -20.0, 30.0)), np.array([10.0, -5.0, 800.0])
    x = project(X, K, R, t) + rng.normal(0, 2.0, (9, 2))
    W = np.linalg.inv(np.tile([[2.0, 0.3], [0.3, 1.0]], (9, 1, 1)))
    A = np.array([[0.5, 0.05, 3.0], [-0.02, 0.5, -7.0]])  # a crop's map, turned a little
    prob = _Problem(X, x, K, W, MaskEvidence(D, A, P), 30.0, 3.0)
    e, m, Je, Jm = prob.residuals(R, t, jacobian=True)
    num_e, num_m = np.zeros_like(Je), np.zeros_like(Jm)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-6
        hi = prob.residuals(axis_angle_to_matrix(d[:3]) @ R, t + d[3:])
        lo = prob.residuals(axis_angle_to_matrix(-d[:3]) @ R, t - d[3:])
        num_e[:, k], num_m[:, k] = (hi[0] - lo[0]) / 2e-6, (hi[1] - lo[1]) / 2e-6
    np.testing.assert_allclose(Je, num_e, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(Jm, num_m, rtol=1e-5, atol=1e-7)


def test_the_coverage_term_jacobian_matches_central_differences():
    """The outline pixels' coverage vectors: each pixel's nearest projected point is fixed under a small step, so
    the residual is smooth there and its Jacobian is the projection's."""
    rng = np.random.default_rng(2)
    mask = np.zeros((96, 96), bool)
    mask[20:70, 30:80] = True
    X = rng.uniform(-60, 60, (9, 3))
    P = rng.uniform(-80, 80, (300, 3))
    R, t = euler_to_matrix((10.0, -20.0, 30.0)), np.array([10.0, -5.0, 800.0])
    x = project(X, K, R, t) + rng.normal(0, 2.0, (9, 2))
    W = np.linalg.inv(np.tile([[2.0, 0.3], [0.3, 1.0]], (9, 1, 1)))
    A = np.array([[0.15, 0.01, -10.0], [-0.01, 0.15, -15.0]])
    ev = mask_evidence(mask, A, P)
    prob = _Problem(X, x, K, W, ev, 30.0, 3.0, 40.0)
    e, m, Je, Jm = prob.residuals(R, t, jacobian=True)
    assert len(m) == len(P) + 2 * len(ev.outline)
    num_m = np.zeros_like(Jm)
    for k in range(6):
        d = np.zeros(6)
        d[k] = 1e-7
        hi = prob.residuals(axis_angle_to_matrix(d[:3]) @ R, t + d[3:])[1]
        lo = prob.residuals(axis_angle_to_matrix(-d[:3]) @ R, t - d[3:])[1]
        num_m[:, k] = (hi - lo) / 2e-7
    np.testing.assert_allclose(Jm, num_m, rtol=1e-4, atol=1e-6)


def test_the_outline_is_the_masks_contour_evenly_thinned():
    """A rectangle's outline: its border pixels (OpenCV's contour), every one while they are few, at most
    OUTLINE_POINTS spread along all of it when they are many; a hole's border counts too."""
    small = np.zeros((40, 50), bool)
    small[10:20, 5:30] = True
    q = MaskEvidence(mask_distance(small), IDENTITY, np.ones((1, 3))).outline
    border = {(x, y) for x in range(5, 30) for y in range(10, 20) if x in (5, 29) or y in (10, 19)}
    assert {tuple(p) for p in q.astype(int)} == border and len(q) == len(border)
    big = np.zeros((400, 500), bool)
    big[50:350, 40:460] = True
    big[150:250, 200:300] = False  # a hole
    q = MaskEvidence(mask_distance(big), IDENTITY, np.ones((1, 3))).outline
    assert len(q) == OUTLINE_POINTS
    on_hole = (q[:, 0] >= 199) & (q[:, 0] <= 300) & (q[:, 1] >= 149) & (q[:, 1] <= 250)
    # the two contours' shares of the points follow their lengths (1 436 and about 400 pixels)
    assert 0.15 < on_hole.mean() < 0.30
    on_rim = (q[:, 0] == 40) | (q[:, 0] == 459) | (q[:, 1] == 50) | (q[:, 1] == 349)
    assert np.all(on_hole | on_rim)


# --------------------------------------------------------------------------- a solid object's silhouette

BOX_SIZE = np.array([160.0, 90.0, 60.0])
BOX = box_mesh((0.0, 0.0, 0.0), BOX_SIZE)
BOX_POSE = (euler_to_matrix((30.0, -25.0, 20.0)), np.array([40.0, -30.0, 900.0]))


def _box_surface(n: int = 256) -> np.ndarray:
    """n farthest-point samples of points spread over the box's faces (what a file's tracking points are)."""
    rng = np.random.default_rng(5)
    dense = rng.uniform(-0.5, 0.5, (20000, 3)) * BOX_SIZE
    face = rng.integers(0, 3, len(dense))
    dense[np.arange(len(dense)), face] = np.sign(rng.uniform(-1, 1, len(dense))) * BOX_SIZE[face] / 2
    return farthest_point_sampling(dense, n, seed=0)


def _box_problem(hidden: float):
    """The box's corners as keypoints, shrunk 6 % towards their centre (what a PnP reads as a pose further
    away), σ = 2 px, and the true silhouette with its right ``hidden`` fraction occluded."""
    R, t = BOX_POSE
    kp3d = np.unique(BOX.vertices, axis=0)
    x = project(kp3d, K, R, t)
    x = x.mean(0) + 0.94 * (x - x.mean(0))
    mask = _silhouette(BOX, R, t, (480, 640))
    if hidden:
        cols = np.nonzero(mask.any(0))[0]
        mask[:, int(cols[-1] - hidden * (cols[-1] - cols[0])) :] = False
    cov = np.tile(np.eye(2) * 4.0, (len(kp3d), 1, 1))
    return kp3d, x, cov, mask_evidence(mask, IDENTITY, _box_surface())


@pytest.mark.parametrize("hidden", [0.0, 1 / 3])
def test_the_coverage_term_fits_a_solid_objects_silhouette_which_the_one_sided_fit_cannot(hidden):
    """Keypoints that say 'further away': the weighted PnP puts the box 6 % too far, beyond ADD's 0.1 d.  The
    one-sided fit keeps every point inside the mask, which a farther, smaller box does anyway, so it leaves the
    depth wrong; with the coverage term the silhouette must also cover the mask's outline, which pulls the box
    back within 0.1 d — also with a third of it hidden (that outline lies inside the silhouette: covered)."""
    R, t = BOX_POSE
    kp3d, x, cov, ev = _box_problem(hidden)
    pts = _box_surface(2000)
    d = float(np.linalg.norm(BOX_SIZE))
    plain = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="weighted")
    assert plain.success and plain.t[2] / t[2] > 1.05 and add(plain.R, plain.t, R, t, pts) > 0.1 * d
    one = fit_pose_to_mask(kp3d, x, K, [(plain.R, plain.t)], cov, ev, MASK_FIT_WEIGHT)
    assert one.t[2] / t[2] > 1.05 and add(one.R, one.t, R, t, pts) > 0.1 * d
    two = fit_pose_to_mask(
        kp3d, x, K, [(plain.R, plain.t)], cov, ev, MASK_FIT_WEIGHT, coverage_weight=MASK_COVERAGE_WEIGHT
    )
    assert abs(two.t[2] / t[2] - 1.0) < 0.025 and add(two.R, two.t, R, t, pts) < 0.1 * d
    cost = mask_fit_cost(kp3d, x, K, plain.R, plain.t, cov, ev, MASK_FIT_WEIGHT, coverage_weight=MASK_COVERAGE_WEIGHT)
    assert two.cost < cost[0]
    # keypoints_to_pose's two-sided variant runs it on the RANSAC pose (these keypoints all inliers)
    cal = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="ransac_weighted_mask", mask=ev)
    assert cal.success and abs(cal.t[2] / t[2] - 1.0) < 0.025


# --------------------------------------------------------------------------- the docking ring's mirror pose


def _ring():
    ring = docking_ring()
    return ring.mesh, ring.keypoints_3d, track_points_3d(ring.mesh.vertices)


def _silhouette(mesh, R, t, shape, A=IDENTITY):
    """The mesh's silhouette at (R, t) in the pixels ``A`` maps the frame's to, rasterised triangle by triangle
    (one fill per triangle: a single ``fillPoly`` of them all would cancel where they overlap)."""
    uv = project(mesh.vertices, K, R, t) @ A[:, :2].T + A[:, 2]
    img = np.zeros(shape, np.uint8)
    for tri in np.round(uv * 16).astype(np.int32)[mesh.faces]:
        cv2.fillConvexPoly(img, tri, 1, lineType=cv2.LINE_8, shift=4)
    return img.astype(bool)


RING_POSE = (euler_to_matrix((28.0, -14.0, 30.0)), np.array([60.0, -40.0, 1400.0]))


@pytest.mark.parametrize("crop", [False, True])
def test_the_mask_tells_the_ring_from_its_planar_mirror_which_its_keypoints_cannot(crop):
    """Keypoints that image the ring's mirror pose exactly: PnP returns the mirror (the keypoints' cost is 0
    there). The ring's silhouette at the true pose — its wall projects to the other side — pulls the fit back
    to the truth, from the mirror's own mirror."""
    mesh, kp3d, surface = _ring()
    R, t = RING_POSE
    R_m, t_m = planar_mirror_pose(R, t, kp3d, K)
    assert rot_err_deg(R_m, R) > 40.0
    x = project(kp3d, K, R_m, t_m)
    # the two images: a few pixels apart on a ring of about 190 px
    assert np.abs(x - project(kp3d, K, R, t)).max() < 10.0
    # the network's mask: the frame's, or an 80 px crop's as the zoom-in runtime gives it
    A = np.array([[0.25, 0.0, -46.0], [0.0, 0.25, -16.0]]) if crop else IDENTITY  # the ring's 48 px, centred
    shape = (80, 80) if crop else (480, 640)
    ev = mask_evidence(_silhouette(mesh, R, t, shape, A), A, surface)
    cov = np.tile(np.eye(2), (len(kp3d), 1, 1))
    plain = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="weighted")
    assert plain.success and rot_err_deg(plain.R, R_m) < 0.5
    est = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="weighted_mask", mask=ev)
    assert est.success and est.mask_fit["start"] == 1
    # the truth, within what keypoints that image the mirror exactly leave (ADD(-S)'s 0.1 d is 47 mm)
    assert rot_err_deg(est.R, R) < 5.0 and np.linalg.norm(est.t - t) < 30.0
    # the same keypoints with the mirror's silhouette: the fit stays on the mirror
    ev_m = mask_evidence(_silhouette(mesh, R_m, t_m, shape, A), A, surface)
    stay = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="weighted_mask", mask=ev_m)
    assert stay.mask_fit["start"] == 0 and rot_err_deg(stay.R, R_m) < 1.0
    # what each pose costs under the true silhouette: the mask term is what separates them
    tot_true, kp_true, mask_true = mask_fit_cost(kp3d, x, K, est.R, est.t, cov, ev, MASK_FIT_WEIGHT)
    tot_mirr, kp_mirr, mask_mirr = mask_fit_cost(kp3d, x, K, R_m, t_m, cov, ev, MASK_FIT_WEIGHT)
    assert kp_mirr < 1e-9 < kp_true and mask_true < mask_mirr and tot_true < tot_mirr


def test_an_occluded_mask_still_fits_the_truth():
    """Half the ring hidden (a plate in front of it): the mask lacks those pixels, so the points there leave it;
    the soft-L1 loss keeps them from dragging the pose, which stays within a few degrees of the truth."""
    mesh, kp3d, surface = _ring()
    R, t = RING_POSE
    rng = np.random.default_rng(3)
    x = project(kp3d, K, R, t) + rng.normal(0, 1.0, (len(kp3d), 2))
    mask = _silhouette(mesh, R, t, (480, 640))
    mask[:, 330:] = False  # the right half occluded
    ev = mask_evidence(mask, IDENTITY, surface)
    cov = np.tile(np.eye(2), (len(kp3d), 1, 1))
    fit = fit_pose_to_mask(kp3d, x, K, [(R, t)], cov, ev, MASK_FIT_WEIGHT)
    assert rot_err_deg(fit.R, R) < 3.0 and np.linalg.norm(fit.t - t) < 25.0


def test_bad_input_is_refused_by_name():
    mesh, kp3d, surface = _ring()
    R, t = RING_POSE
    ev = mask_evidence(_silhouette(mesh, R, t, (480, 640)), IDENTITY, surface)
    x = project(kp3d, K, R, t)
    cov = np.tile(np.eye(2), (len(kp3d), 1, 1))
    with pytest.raises(ValueError, match="distance: expected a finite"):
        MaskEvidence(np.full((4, 4), np.nan), IDENTITY, surface)
    with pytest.raises(ValueError, match="to_mask: expected a finite, invertible"):
        MaskEvidence(np.zeros((4, 4)), np.zeros((2, 3)), surface)
    with pytest.raises(ValueError, match="points_3d"):
        MaskEvidence(np.zeros((4, 4)), IDENTITY, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="mask_weight: expected a positive number"):
        fit_pose_to_mask(kp3d, x, K, [(R, t)], cov, ev, 0.0)
    with pytest.raises(ValueError, match="coverage_weight: expected a number ≥ 0"):
        fit_pose_to_mask(kp3d, x, K, [(R, t)], cov, ev, 30.0, coverage_weight=-1.0)
    with pytest.raises(ValueError, match="evidence: expected a MaskEvidence"):
        fit_pose_to_mask(kp3d, x, K, [(R, t)], cov, np.zeros((4, 4)), 30.0)
    with pytest.raises(ValueError, match="points_2d: expected 9 points"):
        fit_pose_to_mask(kp3d, x[:5], K, [(R, t)], cov, ev, MASK_FIT_WEIGHT)
    assert fit_pose_to_mask(kp3d, x, K, [(R, np.array([0.0, 0.0, 50.0]))], cov, ev, MASK_FIT_WEIGHT) is None  # behind
    assert mask_fit_cost(kp3d, x, K, R, np.array([0.0, 0.0, 50.0]), cov, ev, MASK_FIT_WEIGHT)[0] == np.inf
    missing = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="weighted_mask")
    assert missing.status == "pnp_failed" and missing.message.startswith("mask: the PnP spec fits the pose")
