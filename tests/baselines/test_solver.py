"""L–V solver (the L–V paper §3.2) on exact projections of known poses: the exact method
recovers θ, φ and R; the paper method equals eqs. (7)–(15) computed here from the
printed formulas; the linearisation's bias matches its closed form; edge cases."""

import math

import numpy as np
import pytest

from hvnet.baselines.lv import solve_lv
from hvnet.baselines.lv.solver import line_side_scalar, point_line_distance
from hvnet.geometry import project, rot_y, rot_z

F = 615.0
K = np.array([[F, 0.0, 319.5], [0.0, F, 239.5], [0.0, 0.0, 1.0]])
R_B = 44.5  # beacon radius (mm)


def observe(theta, phi, t, r=R_B):
    """Exact observations of the plug at R = Rz(φ) Ry(θ), t: beacon line ends S, E, centre pixel C."""
    R = rot_z(phi) @ rot_y(theta)
    t = np.asarray(t, float)
    S, E = project(np.array([[0.0, -60.0, -r], [0.0, 60.0, -r]]), K, R, t)
    C = project(np.zeros((1, 3)), K, R, t)[0]
    return S, E, C, R, t


def printed_equations(S, E, C, P, f, r):
    """Eqs. (7), (8), (10), (13), (14) as printed, with the two sign choices of the module
    docstring: φ = −(eq. 10) for image y down; ζ = −1 for A > 0 (C left), +1 for A < 0."""
    (x1, y1), (x2, y2), (x, y) = S, E, C
    phi = -math.atan((x1 - x2) / (y1 - y2))
    area = 0.5 * abs((x2 - x1) * (y - y1) - (y2 - y1) * (x - x1))  # S_ΔSEC
    d_cl = 2 * area / math.hypot(x2 - x1, y2 - y1)
    A = (y2 - y1) * ((y - y1) * (x2 - x1) - (y2 - y1) * (x - x1))
    zeta = -1 if A > 0 else (1 if A < 0 else 0)
    alpha = math.atan((P[0] * math.cos(phi) + P[1] * math.sin(phi)) / P[2])
    beta = math.asin(P[2] * d_cl * math.cos(alpha) / (f * r))
    return math.degrees(alpha + zeta * beta), math.degrees(phi)


# θ relative to α decides the side of C (θ > α: C right of L); x_C of both signs; off-axis in y too.
POSES = [
    (25.0, 0.0, (100.0, 0.0, 700.0)),  # x_C > 0, C right of L
    (-5.0, 0.0, (100.0, 0.0, 700.0)),  # x_C > 0, C left of L (α ≈ 8.1°)
    (5.0, 0.0, (-100.0, 0.0, 700.0)),  # x_C < 0, C right of L (α ≈ −8.1°)
    (-25.0, 0.0, (-100.0, 0.0, 700.0)),  # x_C < 0, C left of L
    (40.0, -20.0, (60.0, 45.0, 520.0)),
    (-50.0, 30.0, (-70.0, -50.0, 900.0)),
    (12.0, 8.0, (0.0, 0.0, 1100.0)),
    (-33.0, -28.0, (35.0, -60.0, 480.0)),
]


@pytest.mark.parametrize("theta,phi,t", POSES)
def test_exact_method_recovers_the_pose(theta, phi, t):
    S, E, C, R, t = observe(theta, phi, t)
    for a, b in ((S, E), (E, S)):  # the order of the two line points does not matter
        res = solve_lv(a, b, C, t, F, R_B, method="exact")
        assert res.status == "ok"
        assert abs(res.theta_deg - theta) < 0.05 and abs(res.phi_deg - phi) < 0.05
        np.testing.assert_allclose(res.R, R, atol=1e-6)
        np.testing.assert_allclose(res.t, t)


@pytest.mark.parametrize("theta,phi,t", POSES)
def test_paper_method_is_the_printed_equations(theta, phi, t):
    S, E, C, _, t = observe(theta, phi, t)
    th_ref, ph_ref = printed_equations(S, E, C, t, F, R_B)
    res = solve_lv(S, E, C, t, F, R_B, method="paper")
    assert res.status == "ok"
    assert res.theta_deg == pytest.approx(th_ref, abs=1e-9)
    assert res.phi_deg == pytest.approx(ph_ref, abs=1e-9)
    assert res.phi_deg == pytest.approx(phi, abs=1e-6)  # φ itself is exact (the beacon is parallel to the image)
    np.testing.assert_allclose(res.R, rot_z(ph_ref) @ rot_y(th_ref), atol=1e-12)  # eq. (15)
    # Eq. 4's paraxial model: within a few degrees, the right sign of θ always.
    assert abs(res.theta_deg - theta) < 5.0 and np.sign(res.theta_deg) == np.sign(theta)


def test_four_sign_cases_give_the_documented_zeta():
    expected = [1, -1, 1, -1]  # ζ = +1: C right of L, −1: left (eq. 13)
    for (theta, phi, t), z in zip(POSES[:4], expected, strict=True):
        S, E, C, _, t = observe(theta, phi, t)
        res = solve_lv(S, E, C, t, F, R_B, method="paper")
        assert res.zeta == z
        assert (line_side_scalar(S, E, C) > 0) == (z == -1)  # A > 0 ⇔ C left of L (eq. 8)


def test_paper_linearisation_bias_matches_its_closed_form():
    # Centre on the optical axis: d_CL = f r sin θ / (z − r cos θ), so eq. 4 gives
    # sin β = z sin θ / (z − r cos θ): about +4.4° at θ = 50°, z = 480 mm, r = 43 mm; 1.8° at 1100 mm.
    r = 43.0
    for z, expected in ((480.0, 4.4), (1100.0, 1.8)):
        S, E, C, _, t = observe(50.0, 0.0, (0.0, 0.0, z), r=r)
        res = solve_lv(S, E, C, t, F, r, method="paper")
        closed = math.degrees(math.asin(z * math.sin(math.radians(50)) / (z - r * math.cos(math.radians(50))))) - 50
        assert res.theta_deg - 50 == pytest.approx(closed, abs=1e-6)
        assert closed == pytest.approx(expected, abs=0.1)
        assert abs(solve_lv(S, E, C, t, F, r, method="exact").theta_deg - 50) < 1e-6


def test_distance_and_side_helpers():
    S, E = np.array([10.0, 0.0]), np.array([10.0, 100.0])
    assert point_line_distance(S, E, np.array([4.0, 30.0])) == pytest.approx(6.0)
    assert line_side_scalar(S, E, np.array([4.0, 30.0])) > 0  # left
    assert line_side_scalar(E, S, np.array([4.0, 30.0])) > 0  # independent of the order of S, E
    assert line_side_scalar(S, E, np.array([14.0, 30.0])) < 0
    assert line_side_scalar(S, E, np.array([10.0, 30.0])) == 0


def test_centre_on_the_line_is_not_degenerate():
    # θ = α exactly: the beacon projects onto C (d_CL = 0, A = 0 → ζ = 0, β = 0).
    t = np.array([80.0, 0.0, 700.0])
    alpha = math.degrees(math.atan(80.0 / 700.0))
    S, E, C, _, _ = observe(alpha, 0.0, t)
    for method in ("paper", "exact"):
        res = solve_lv(S, E, C, t, F, R_B, method=method)
        assert res.status == "ok" and res.theta_deg == pytest.approx(alpha, abs=1e-6)


def test_near_vertical_and_tilted_lines():
    for phi in (0.0, 1e-7, -1e-7, 60.0, -75.0):
        S, E, C, _, t = observe(20.0, phi, (30.0, 20.0, 600.0))
        res = solve_lv(S, E, C, t, F, R_B, method="exact")
        assert res.status == "ok" and abs(res.phi_deg - phi) < 1e-6 and abs(res.theta_deg - 20.0) < 1e-6


def test_degenerate_inputs_give_a_status_not_an_exception():
    S, E, C, _, t = observe(20.0, 0.0, (0.0, 0.0, 600.0))
    for method in ("paper", "exact"):
        assert solve_lv(None, E, C, t, F, R_B, method=method).status == "no_line"
        assert solve_lv(S, S, C, t, F, R_B, method=method).status == "degenerate_line"
        assert solve_lv(S, [np.nan, 1.0], C, t, F, R_B, method=method).status == "degenerate_line"
        assert solve_lv(S, E, C, [0.0, 0.0, 0.0], F, R_B, method=method).status == "invalid_center"  # depth 0
        assert solve_lv(S, E, C, [0.0, 0.0, np.nan], F, R_B, method=method).status == "invalid_center"
        assert solve_lv(S, E, [np.nan, np.nan], t, F, R_B, method=method).status == "invalid_center"
        res = solve_lv([100.0, 200.0], [300.0, 200.5], C, t, F, R_B, method=method)
        assert res.status == "line_horizontal" and not res.ok and math.isnan(res.theta_deg)
        np.testing.assert_array_equal(res.R, np.eye(3))
        # L farther from C than r allows: |arcsin argument| > 1 → clamped to ±90° and flagged.
        far = solve_lv(S + [200.0, 0.0], E + [200.0, 0.0], C, t, F, R_B, method=method)
        assert far.status == "clamped" and far.ok and np.isfinite(far.theta_deg)


def test_bad_arguments_raise():
    S, E, C, _, t = observe(20.0, 0.0, (0.0, 0.0, 600.0))
    with pytest.raises(ValueError, match="method"):
        solve_lv(S, E, C, t, F, R_B, method="nope")
    with pytest.raises(ValueError, match="focal"):
        solve_lv(S, E, C, t, 0.0, R_B)
    with pytest.raises(ValueError, match="radius"):
        solve_lv(S, E, C, t, F, -1.0)
    with pytest.raises(ValueError, match="center_cam"):
        solve_lv(S, E, C, t[:2], F, R_B)
    with pytest.raises(ValueError, match="line_start"):
        solve_lv([1.0, 2.0, 3.0], E, C, t, F, R_B)
