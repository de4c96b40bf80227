"""The L–V solver (the L–V paper, §3.2): the pose of an axisymmetric
target from one beacon line L and its depth-measured centre point C.

Geometry (the L–V paper §3.1, Figs. 2–5; conventions docs/ARCHITECTURE.md §1).  The target's
symmetry axis is its model ``+y``; the beacon is a stripe parallel to the axis
on the surface at radius ``r``, at model ``−z`` (facing the camera at the
identity pose); ``R_m2c = Rz(φ) · Ry(θ)`` (eq. 15) with θ the rotation about
the axis — the angle corner methods barely see — and φ the in-image tilt about
``Z_C``; ``t_m2c`` is the axis centre C.  In camera coordinates the beacon's
centre line is ``Rz(φ) · (x′_C − r sin θ, y′, z_C − r cos θ)`` with
``(x′_C, y′_C, z_C) = Rz(φ)ᵀ C`` (eq. 12/14).

Signs, derived from that geometry in OpenCV axes (image y down) and checked
against exact projections of known poses (tests/baselines/test_solver.py):

* φ.  The beacon's direction is ``Rz(φ) · (0, 1, 0) = (−sin φ, cos φ, 0)``, so its
  image has direction ``(−sin φ, cos φ)`` and ``φ = arctan((x₂ − x₁) / (y₁ − y₂))``.
  Eq. (10) as printed, ``arctan((x₁ − x₂) / (y₁ − y₂))``, is −φ here (the paper's
  figures draw the image y axis up).  Both methods use the derived sign.
* ζ.  The beacon lies to the image left of C exactly when θ > α, so
  θ = α + β when C is *right* of L and θ = α − β when C is left: ζ = −1 left,
  +1 right, 0 on L — eq. (13)'s text.  Eq. (6)'s text ("−1 … left, −1 … right")
  is a misprint.  The side comes from eq. (8)'s scalar
  ``A = (y₂ − y₁) [(y − y₁)(x₂ − x₁) − (y₂ − y₁)(x − x₁)]``: A > 0 ⇔ C left of L
  (for any |φ| < 90°: A = k² cos φ · δ, δ the signed offset of L from C along x′).

Methods:

* ``"paper"`` — eqs. (7)–(15) as written (with the two signs above):
  ``d_CL = 2 S_ΔSEC / d_SE``, ``α = arctan(x′_C / z_C)``,
  ``β = arcsin(z_C d_CL cos α / (f r))`` (eq. 4's paraxial model: it ignores
  that the beacon lies r in front of C, which costs several degrees at short
  range and large θ: +4.4° at θ = 50°, z_C = 480 mm, r = 43 mm on the axis).
* ``"exact"`` — ours.  In the frame de-rotated by φ the beacon's centre line
  projects to the vertical image line ``u = f (x′_C − r sin θ) / (z_C − r cos θ)``
  (u relative to the principal point; ``u_C = f x′_C / z_C`` is C's own column,
  so ``u = u_C + δ``).  That is ``f r sin θ − u r cos θ = f x′_C − u z_C``, i.e.
  ``ρ sin(θ + γ) = k``, solved in closed form (what Newton from the paper's
  estimate converges to, without iterations): of the two roots — the plane
  through the camera and L cuts the beacon's circle twice — the visible one
  (``x′_C sin θ + z_C cos θ > r``: the beacon faces the camera) is returned.

Degenerate input gives a status, never an exception from inside (only a wrong
*shape* or a non-positive focal length / radius raises ``ValueError``):

* ``"no_line"`` (line_start or line_end is None), ``"degenerate_line"`` (S = E or
  non-finite), ``"invalid_center"`` (non-finite C, or z_C ≤ 0 as from a 0 depth),
  ``"line_horizontal"`` (|φ| within ``horizontal_tol_deg`` of 90°: the axis is
  across the image, φ and the side of C are ambiguous) — θ = φ = NaN, R = I;
* ``"clamped"`` — |arcsin argument| > 1 (L farther from C than the radius
  allows): the argument is clamped to ±1 and the pose is returned, flagged;
* C on L (A = 0) is not degenerate: β = 0 and θ = α (both methods).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hvnet.common.checks import as_float_array
from hvnet.geometry.rotations import rot_y, rot_z

__all__ = ["LVResult", "solve_lv", "LV_METHODS", "line_side_scalar", "point_line_distance"]

LV_METHODS = ("paper", "exact")

#: Statuses whose θ, φ, R are meaningful.
_USABLE = ("ok", "clamped")


@dataclass(frozen=True)
class LVResult:
    """Outcome of :func:`solve_lv`.

    theta_deg: θ, rotation about the target's axis (``Y_C`` after de-rotation), degrees.
    phi_deg: φ, rotation about ``Z_C``, degrees.
    R: (3, 3) ``R_m2c = Rz(φ) Ry(θ)``; t: (3,) ``t_m2c`` mm (the centre point).
    status: ``"ok"`` | ``"clamped"`` | ``"no_line"`` | ``"degenerate_line"`` |
      ``"invalid_center"`` | ``"line_horizontal"`` (module docstring).
    method: ``"paper"`` | ``"exact"``.
    alpha_deg, beta_deg: the paper's α and β (``"exact"``: β = θ − α).
    d_cl_px: distance from C to L (pixels); zeta: −1 (C left of L), +1 (right), 0 (on L).
    """

    theta_deg: float
    phi_deg: float
    R: np.ndarray
    t: np.ndarray
    status: str
    method: str
    alpha_deg: float = math.nan
    beta_deg: float = math.nan
    d_cl_px: float = math.nan
    zeta: int = 0
    extra: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """θ, φ and R are usable (``"ok"`` or ``"clamped"``)."""
        return self.status in _USABLE


def _failed(status: str, method: str, t=None) -> LVResult:
    t = np.zeros(3) if t is None else np.asarray(t, np.float64)
    return LVResult(theta_deg=math.nan, phi_deg=math.nan, R=np.eye(3), t=t, status=status, method=method)


def _point2(x, name: str) -> np.ndarray:
    arr = as_float_array(x, name).reshape(-1)
    if arr.shape != (2,):
        raise ValueError(f"{name}: expected 2 numbers (x, y) pixels, got shape {np.shape(x)}")
    return arr


def point_line_distance(S, E, C) -> float:
    """Eq. (7): ``d_CL = 2 S_ΔSEC / d_SE`` (pixels), the distance from C to line SE."""
    area2 = abs((E[0] - S[0]) * (C[1] - S[1]) - (E[1] - S[1]) * (C[0] - S[0]))
    return float(area2 / math.hypot(E[0] - S[0], E[1] - S[1]))


def line_side_scalar(S, E, C) -> float:
    """Eq. (8): ``A = (y₂ − y₁)[(y − y₁)(x₂ − x₁) − (y₂ − y₁)(x − x₁)]``; A > 0 ⇔ C left of L."""
    (x1, y1), (x2, y2), (x, y) = S, E, C
    return float((y2 - y1) * ((y - y1) * (x2 - x1) - (y2 - y1) * (x - x1)))


def _visible(theta: float, x_p: float, z: float, r: float) -> float:
    """> 0 when the beacon's outward normal at θ faces the camera."""
    return x_p * math.sin(theta) + z * math.cos(theta) - r


def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


def solve_lv(
    line_start,
    line_end,
    center_px,
    center_cam,
    focal: float,
    radius: float,
    method: str = "paper",
    *,
    horizontal_tol_deg: float = 1.0,
) -> LVResult:
    """θ, φ and the pose from the beacon line and the centre point (module docstring).

    line_start, line_end: (2,) pixels, two points S, E on L (any order), or None.
    center_px: (2,) pixels, C in the image.  center_cam: (3,) mm, C in the camera
      frame (z_C its depth); it must lie on C's viewing ray (``"exact"`` uses C's
      column as the reference), as when it is back-projected from center_px.
    focal: f (pixels; fx = fy assumed).  radius: r (mm), the beacon's distance
      from the axis.  method: ``"paper"`` | ``"exact"``.
    horizontal_tol_deg: a line within this angle of horizontal → ``"line_horizontal"``.
    Returns an :class:`LVResult`.
    """
    f, r, C_px, P = _check_lv_inputs(center_px, center_cam, focal, radius, method)
    if line_start is None or line_end is None:
        return _failed("no_line", method)
    S, E = _point2(line_start, "line_start"), _point2(line_end, "line_end")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(C_px)) and P[2] > 0):
        return _failed("invalid_center", method)
    if not (np.all(np.isfinite(S)) and np.all(np.isfinite(E))) or math.hypot(*(E - S)) < 1e-9:
        return _failed("degenerate_line", method, P)

    phi = _line_phi(S, E)
    if abs(abs(phi) - math.pi / 2) < math.radians(horizontal_tol_deg):
        return _failed("line_horizontal", method, P)
    c_phi, s_phi = math.cos(phi), math.sin(phi)
    x_p, z = P[0] * c_phi + P[1] * s_phi, float(P[2])  # eq. (14): x′_C, z′_C = z_C
    paper = _theta_paper(S, E, C_px, x_p, z, f, r)
    if method == "paper":
        theta, clamped, extra = paper["theta"], paper["clamped"], paper["extra"]
    else:
        theta, clamped, extra = _theta_exact(S, C_px, c_phi, s_phi, x_p, z, f, r, paper)

    R = rot_z(math.degrees(phi)) @ rot_y(math.degrees(theta))  # eq. (15)
    alpha = paper["alpha"]
    return LVResult(
        theta_deg=math.degrees(theta) + 0.0,
        phi_deg=math.degrees(phi) + 0.0,
        R=R,
        t=P.copy(),
        status="clamped" if clamped else "ok",
        method=method,
        alpha_deg=math.degrees(alpha),
        beta_deg=math.degrees(theta - alpha) if method == "exact" else math.degrees(paper["beta"]),
        d_cl_px=paper["d_cl"],
        zeta=paper["zeta"],
        extra=extra,
    )


def _check_lv_inputs(center_px, center_cam, focal, radius, method):
    """solve_lv's argument checks: (f, r, C_px, P)."""
    if method not in LV_METHODS:
        raise ValueError(f"method: expected one of {LV_METHODS}, got {method!r}")
    f, r = float(focal), float(radius)
    if not (math.isfinite(f) and f > 0):
        raise ValueError(f"focal: must be a finite number > 0 (pixels), got {focal!r}")
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"radius: must be a finite number > 0 (mm), got {radius!r}")
    C_px = _point2(center_px, "center_px")
    P = as_float_array(center_cam, "center_cam").reshape(-1)
    if P.shape != (3,):
        raise ValueError(f"center_cam: expected 3 numbers (x, y, z) mm, got shape {np.shape(center_cam)}")
    return f, r, C_px, P


def _line_phi(S, E) -> float:
    """φ (eq. 10, sign for image y down): L's direction (−sin φ, cos φ), oriented downwards."""
    d = E - S if E[1] >= S[1] else S - E
    return math.atan2(-d[0], d[1])


def _theta_paper(S, E, C_px, x_p: float, z: float, f: float, r: float) -> dict:
    """The paper's θ = α + ζ·β (eqs. 7, 8, 13): a dict of theta, alpha, beta, zeta,
    d_cl, clamped and extra (A, arcsin_arg)."""
    alpha = math.atan(x_p / z)
    d_cl = point_line_distance(S, E, C_px)  # eq. (7)
    A = line_side_scalar(S, E, C_px)  # eq. (8)
    zeta = 0 if A == 0 else (-1 if A > 0 else 1)
    arg = z * d_cl * math.cos(alpha) / (f * r)
    beta = math.asin(max(-1.0, min(1.0, arg)))
    return {
        "theta": alpha + zeta * beta,  # eq. (13)
        "alpha": alpha,
        "beta": beta,
        "zeta": zeta,
        "d_cl": d_cl,
        "clamped": abs(arg) > 1.0,
        "extra": {"A": A, "arcsin_arg": arg},
    }


def _theta_exact(S, C_px, c_phi, s_phi, x_p, z, f, r, paper: dict):
    """The exact θ: the visible root of L's projection closest to the paper's θ;
    returns (theta, clamped, extra)."""
    # Signed offset of L from C along x′ = (cos φ, sin φ); u = L's column in the de-rotated image.
    delta = float((S - C_px) @ np.array([c_phi, s_phi]))
    u = f * x_p / z + delta
    a, b, k = f * r, -u * r, f * x_p - u * z
    rho, gamma = math.hypot(a, b), math.atan2(b, a)
    s = k / rho
    base = math.asin(max(-1.0, min(1.0, s)))
    roots = [_wrap(base - gamma), _wrap(math.pi - base - gamma)]
    visible = [th for th in roots if _visible(th, x_p, z, r) > 0]
    pool = visible or roots
    theta = min(pool, key=lambda th: abs(_wrap(th - paper["theta"])))
    extra = {**paper["extra"], "delta_px": delta, "sin_arg": s, "roots_deg": [math.degrees(v) for v in roots]}
    return theta, abs(s) > 1.0, extra
