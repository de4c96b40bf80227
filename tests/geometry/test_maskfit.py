"""hvnet.geometry.maskfit: the pose fitted to keypoints and the object's mask.

Truth: a brute-force distance transform, a linear field (the bilinear interpolant is exact there), central
differences of the residuals, and the docking ring's silhouette rasterised here with OpenCV from its mesh at
a known pose, against keypoints that image the ring's planar mirror pose.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hvnet.data.synth.objects import docking_ring
from hvnet.geometry import axis_angle_to_matrix, matrix_to_axis_angle, project
from hvnet.geometry.maskfit import (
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
from hvnet.pose import MASK_FIT_WEIGHT, keypoints_to_pose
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


# --------------------------------------------------------------------------- the docking ring's mirror pose


def _ring():
    ring = docking_ring()
    return ring.mesh, ring.keypoints_3d, track_points_3d(ring.mesh.vertices)


def _silhouette(mesh, R, t, shape, A=IDENTITY):
    """The mesh's silhouette at (R, t) in the pixels ``A`` maps the frame's to, rasterised triangle by triangle."""
    uv = project(mesh.vertices, K, R, t) @ A[:, :2].T + A[:, 2]
    img = np.zeros(shape, np.uint8)
    cv2.fillPoly(img, list(np.round(uv * 16).astype(np.int32)[mesh.faces]), 1, lineType=cv2.LINE_8, shift=4)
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
    with pytest.raises(ValueError, match="evidence: expected a MaskEvidence"):
        fit_pose_to_mask(kp3d, x, K, [(R, t)], cov, np.zeros((4, 4)), 30.0)
    with pytest.raises(ValueError, match="points_2d: expected 9 points"):
        fit_pose_to_mask(kp3d, x[:5], K, [(R, t)], cov, ev, MASK_FIT_WEIGHT)
    assert fit_pose_to_mask(kp3d, x, K, [(R, np.array([0.0, 0.0, 50.0]))], cov, ev, MASK_FIT_WEIGHT) is None  # behind
    assert mask_fit_cost(kp3d, x, K, R, np.array([0.0, 0.0, 50.0]), cov, ev, MASK_FIT_WEIGHT)[0] == np.inf
    missing = keypoints_to_pose(x, kp3d, K, covariance=cov, spec="weighted_mask")
    assert missing.status == "pnp_failed" and missing.message.startswith("mask: the PnP spec fits the pose")
