"""Zhang–Suen thinning (Zhang & Suen, "A fast parallel algorithm for thinning digital
patterns", CACM 27(3), 1984), vectorised with numpy — the L–V paper §2 thins the
segmented beacon to a one-pixel skeleton before the Hough transform.

Why our own and not a dependency: OpenCV's ``ximgproc.thinning`` exists only in
opencv-contrib, which replaces (and conflicts with) the opencv-python-headless
this project depends on; scikit-image would add a package and its dependencies
for one short algorithm.  The rules below are the published ones, and
tests/baselines/test_thinning.py checks this implementation against a
pixel-by-pixel loop written straight from them.

The rules.  For a foreground pixel P1 with neighbours P2 … P9 clockwise from
north (P2 = N, P3 = NE, P4 = E, P5 = SE, P6 = S, P7 = SW, P8 = W, P9 = NW),
B(P1) = number of foreground neighbours, A(P1) = number of 0 → 1 transitions in
the cyclic sequence P2, P3, …, P9, P2.  One iteration is two parallel
sub-iterations (all pixels judged on the same snapshot, then deleted at once):

1. delete P1 if 2 ≤ B ≤ 6, A = 1, P2·P4·P6 = 0 and P4·P6·P8 = 0 (south-east boundary
   and north-west corner points);
2. delete P1 if 2 ≤ B ≤ 6, A = 1, P2·P4·P8 = 0 and P2·P6·P8 = 0 (north-west boundary
   and south-east corner points);

repeated until neither deletes anything.  Pixels outside the image count as
background.  Here each sub-iteration is one look-up in a 256-entry table of the
8-neighbourhood code ``Σ P_k · 2^(k−2)``, computed for the whole image at once
(one 3 × 3 correlation).
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["zhang_suen_thinning", "zhang_suen_tables", "neighbourhood_codes"]

# (row, column) offsets of P2 … P9 (clockwise from north).
_OFFSETS = ((-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1))


def _deletable(bits: tuple[int, ...], step: int) -> bool:
    p2, p3, p4, p5, p6, p7, p8, p9 = bits
    b = sum(bits)
    a = sum((bits[k] == 0 and bits[(k + 1) % 8] == 1) for k in range(8))
    if not (2 <= b <= 6 and a == 1):
        return False
    if step == 0:
        return p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0
    return p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0


def zhang_suen_tables() -> tuple[np.ndarray, np.ndarray]:
    """The two sub-iterations' deletion tables: bool (256,) each, indexed by the
    neighbourhood code ``Σ_k P_k · 2^(k−2)`` (P2 is bit 0, …, P9 bit 7)."""
    tables = np.zeros((2, 256), dtype=bool)
    for code in range(256):
        bits = tuple((code >> k) & 1 for k in range(8))
        tables[0, code] = _deletable(bits, 0)
        tables[1, code] = _deletable(bits, 1)
    return tables[0], tables[1]


_TABLES = zhang_suen_tables()


_CODE_KERNEL = np.zeros((3, 3), np.float32)
for _k, (_dr, _dc) in enumerate(_OFFSETS):
    _CODE_KERNEL[1 + _dr, 1 + _dc] = float(1 << _k)


def neighbourhood_codes(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 codes ``Σ_k P_k · 2^(k−2)`` of each pixel's 8 neighbours (outside = 0).

    One ``cv2.filter2D`` (a correlation, exact in float32 for sums < 2^24)."""
    img = np.asarray(image, dtype=bool)
    codes = cv2.filter2D(img.astype(np.float32), -1, _CODE_KERNEL, borderType=cv2.BORDER_CONSTANT)
    return codes.astype(np.uint8)


def zhang_suen_thinning(binary, max_iterations: int = 1000) -> np.ndarray:
    """One-pixel-wide skeleton of a binary image (rules: module docstring).

    binary: (H, W) array, non-zero = foreground (bool, 0/1, 0/255 …).
    max_iterations: safety bound on full iterations (the algorithm stops by
      itself after about half the thickest stroke's width).
    Returns (H, W) bool, a subset of the input.  Raises ValueError for a
    non-2-D input.
    """
    img = np.asarray(binary)
    if img.ndim != 2:
        raise ValueError(f"binary: expected a 2-D image, got shape {img.shape}")
    out = img != 0
    if not out.any():
        return out
    # Work inside the foreground's bounding box (plus the 1-pixel border the rules read).
    rows, cols = np.nonzero(out)
    r0, r1 = max(int(rows.min()) - 1, 0), min(int(rows.max()) + 2, out.shape[0])
    c0, c1 = max(int(cols.min()) - 1, 0), min(int(cols.max()) + 2, out.shape[1])
    sub = out[r0:r1, c0:c1].copy()
    for _ in range(int(max_iterations)):
        changed = False
        for table in _TABLES:
            delete = sub & table[neighbourhood_codes(sub)]
            if delete.any():
                sub &= ~delete
                changed = True
        if not changed:
            break
    out[r0:r1, c0:c1] = sub
    return out
