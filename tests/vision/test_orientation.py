"""The orientation cue to the rows' vanishing point (vision.orientation) and the lattice
spacing's choice of the fundamental (vision.pencil.lattice_spacing)."""

import cv2
import numpy as np
import pytest

from paddypilot.vision.orientation import (
    orientation_field,
    orientation_scores,
    vanishing_point_from_orientation,
)
from paddypilot.vision.pencil import lattice_spacing

W, H = 640, 480


def stripes_through(vp: tuple[float, float], x_bottoms: np.ndarray, width_px: int = 9,
                    top_px: int = 0) -> np.ndarray:
    """A grey image of green stripes (255) on soil (0) that meet at ``vp``, drawn from
    the bottom row up to ``top_px``."""
    img = np.zeros((H, W), np.uint8)
    for xb in x_bottoms:
        s = (xb - vp[0]) / (H - 1 - vp[1])  # dx/dy
        y0 = max(top_px, int(vp[1]) + 1)
        cv2.line(img, (round(xb - s * (H - 1 - y0)), y0), (round(xb), H - 1), 255, width_px)
    return img


def vp_of(h: np.ndarray) -> tuple[float, float]:
    return h[0] / h[2], h[1] / h[2]


@pytest.mark.parametrize("vp", [(300.0, -400.0), (420.0, -150.0), (250.0, 120.0)])
def test_the_vanishing_point_of_a_pencil_of_stripes(vp):
    grey = stripes_through(vp, np.arange(-200.0, 900.0, 70.0))
    found = vanishing_point_from_orientation(orientation_field(grey, W // 64), W, H)
    x, y = vp_of(found)
    # Direction to the VP from the bottom centre within 2 deg: a prior, which the
    # points' search refines in a window of +-8 deg about it (measured 0.1-1.4 deg).
    a_true = np.degrees(np.arctan2(vp[0] - W / 2, H - vp[1]))
    a_found = np.degrees(np.arctan2(x - W / 2, H - y))
    assert abs(a_found - a_true) < 2.0
    # Its distance is the weaker part (near the VP the stripes merge and lose their
    # orientation): a prior for the points' search, which fixes it.
    assert abs(y - vp[1]) < 0.2 * (H - vp[1])


def test_what_lies_above_a_vanishing_point_does_not_vote_for_it():
    # Rows meet on a horizon at a third of the height; above it a tree line of
    # slanted stripes (trunks and branches) that agree with a VP far off to the side.
    vp = (330.0, 160.0)
    grey = stripes_through(vp, np.arange(-300.0, 1000.0, 80.0), top_px=175)
    for x0 in range(0, W, 24):
        cv2.line(grey, (x0, 150), (x0 + 60, 20), 255, 5)
    field = orientation_field(grey, W // 64)
    found = vanishing_point_from_orientation(field, W, H)
    x, y = vp_of(found)
    assert abs(x - vp[0]) < 25 and abs(y - vp[1]) < 40
    # And the score of a VP counts no cell above it.
    above = field.y < 100
    only_above = orientation_field(np.where(np.arange(H)[:, None] < 100, grey, 0)
                                   .astype(np.uint8), W // 64)
    assert np.any(only_above.a[above] != 0)
    s = orientation_scores(only_above, np.array([330.0], np.float32),
                           np.array([60.0], np.float32))
    assert s[0] == pytest.approx(
        orientation_scores(_only(only_above, only_above.y > 60),
                           np.array([330.0], np.float32), np.array([60.0], np.float32))[0],
        abs=1e-3)


def _only(field, keep):
    from paddypilot.vision.orientation import OrientationField

    return OrientationField(field.x[keep], field.y[keep], field.a[keep], field.b[keep])


def test_no_orientation_gives_no_vanishing_point():
    field = orientation_field(np.zeros((H, W), np.uint8), W // 64)
    assert vanishing_point_from_orientation(field, W, H) is None


def lattice(spacing_px: float, n: int, bin_px: float = 2.5, size: int = 768,
            jitter_px: float = 3.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    hist = np.zeros(size)
    for k in range(n):
        c = 200 + k * spacing_px
        for _ in range(12):
            i = int((c + rng.normal(0, jitter_px)) / bin_px)
            if 0 <= i < size:
                hist[i] += 1
    return hist


def test_lattice_spacing_finds_the_fundamental_not_a_multiple():
    hist = lattice(85.0, 9)
    assert lattice_spacing(hist, 2.5, 50.0, 400.0) == pytest.approx(85.0, abs=5.0)


def test_lattice_spacing_is_not_the_lower_edge_for_a_lattice_with_a_larger_spacing():
    # A wide lattice: the autocorrelation's maximum over the range must be its peak,
    # not the range's lower edge where an aperiodic fall-off would put it.
    hist = lattice(160.0, 5, jitter_px=12.0)
    assert lattice_spacing(hist, 2.5, 40.0, 400.0) == pytest.approx(160.0, abs=8.0)
