"""Zhang–Suen thinning: the vectorised implementation against a pixel-by-pixel loop
written straight from the 1984 paper's rules (the description the L–V paper §2 relies on),
plus the properties the seed paper states (one pixel wide, connectivity kept)."""

import cv2
import numpy as np
import pytest

from hvnet.baselines.lv.thinning import zhang_suen_tables, zhang_suen_thinning


def reference_zhang_suen(img: np.ndarray) -> np.ndarray:
    """Zhang & Suen (CACM 1984), literally: two parallel sub-iterations per pass."""
    a = np.pad(np.asarray(img, bool).astype(np.uint8), 1)
    while True:
        changed = False
        for step in (0, 1):
            delete = []
            for r in range(1, a.shape[0] - 1):
                for c in range(1, a.shape[1] - 1):
                    if not a[r, c]:
                        continue
                    p2, p3, p4, p5 = a[r - 1, c], a[r - 1, c + 1], a[r, c + 1], a[r + 1, c + 1]
                    p6, p7, p8, p9 = a[r + 1, c], a[r + 1, c - 1], a[r, c - 1], a[r - 1, c - 1]
                    seq = [p2, p3, p4, p5, p6, p7, p8, p9, p2]
                    B = sum(seq[:8])
                    A = sum(1 for i in range(8) if seq[i] == 0 and seq[i + 1] == 1)
                    if not (2 <= B <= 6 and A == 1):
                        continue
                    if step == 0 and p2 * p4 * p6 == 0 and p4 * p6 * p8 == 0:
                        delete.append((r, c))
                    if step == 1 and p2 * p4 * p8 == 0 and p2 * p6 * p8 == 0:
                        delete.append((r, c))
            for r, c in delete:
                a[r, c] = 0
            changed |= bool(delete)
        if not changed:
            return a[1:-1, 1:-1].astype(bool)


def blob_images():
    rng = np.random.default_rng(0)
    imgs = []
    for _ in range(6):
        img = np.zeros((28, 34), np.uint8)
        for _ in range(3):
            cv2.ellipse(
                img,
                (int(rng.integers(6, 28)), int(rng.integers(6, 22))),
                (int(rng.integers(2, 9)), int(rng.integers(2, 9))),
                float(rng.uniform(0, 180)),
                0,
                360,
                1,
                -1,
            )
        imgs.append(img)
    bar = np.zeros((20, 40), np.uint8)
    cv2.line(bar, (3, 5), (36, 14), 1, 5)
    imgs.append(bar)
    imgs.append((rng.random((16, 16)) < 0.55).astype(np.uint8))  # noise touching the border
    return imgs


@pytest.mark.parametrize("idx", range(8))
def test_matches_the_literal_algorithm(idx):
    img = blob_images()[idx]
    np.testing.assert_array_equal(zhang_suen_thinning(img), reference_zhang_suen(img))


def test_lookup_tables_follow_the_rules():
    t1, t2 = zhang_suen_tables()
    # P2..P9 = bits 0..7.  An east boundary pixel (N, S, W, NW, SW set; B = 5, A = 1):
    # P4 = 0 satisfies sub-iteration 1; sub-iteration 2 needs P2·P6·P8 = 0 and keeps it.
    east_empty = (1 << 0) | (1 << 4) | (1 << 6) | (1 << 7) | (1 << 5)
    assert t1[east_empty] and not t2[east_empty]
    # An end point (B = 1) and an isolated pixel (B = 0) are kept; so is a bridge (A = 2).
    assert not t1[1 << 0] and not t2[1 << 0] and not t1[0] and not t2[0]
    bridge = (1 << 0) | (1 << 4)  # N and S only: A = 2
    assert not t1[bridge] and not t2[bridge]
    # The mirror case, a west boundary pixel: only sub-iteration 2 removes it.
    west_empty = (1 << 0) | (1 << 1) | (1 << 2) | (1 << 3) | (1 << 4)  # N, NE, E, SE, S set; W, SW, NW empty
    assert not t1[west_empty] and t2[west_empty]


def test_thick_bar_becomes_its_one_pixel_centre_line():
    img = np.zeros((30, 80), np.uint8)
    img[10:19, 5:75] = 1  # 9 px thick (odd): centre row 14
    sk = zhang_suen_thinning(img)
    rows = np.nonzero(sk[:, 20:60])[0]
    assert set(rows.tolist()) == {14}
    # One pixel wide everywhere: no 2 × 2 block of skeleton pixels.
    blocks = sk[:-1, :-1] & sk[1:, :-1] & sk[:-1, 1:] & sk[1:, 1:]
    assert not blocks.any()


def test_connectivity_and_subset_and_idempotence():
    for img in blob_images()[:6]:
        sk = zhang_suen_thinning(img)
        assert not (sk & ~img.astype(bool)).any()
        n_in = cv2.connectedComponents(img.astype(np.uint8), connectivity=8)[0]
        n_out = cv2.connectedComponents(sk.astype(np.uint8), connectivity=8)[0]
        assert n_in == n_out
        np.testing.assert_array_equal(zhang_suen_thinning(sk), sk)


def test_edge_cases():
    assert not zhang_suen_thinning(np.zeros((5, 5))).any()
    with pytest.raises(ValueError, match="binary: expected a 2-D image"):
        zhang_suen_thinning(np.zeros((2, 3, 3)))
