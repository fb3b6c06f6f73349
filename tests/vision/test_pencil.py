"""The pencil stage (vision.pencil): vanishing point, rows as histogram peaks, joint fit."""

import numpy as np
import pytest

from paddypilot.vision.clustering import RowCluster, StripClusters
from paddypilot.vision.pencil import (
    Pencil,
    fit_pencil,
    pencil_clusters,
    pencil_row_lines,
    project,
)
from paddypilot.vision.pencil_search import find_vanishing_point

W, H, STRIP = 640, 480, 20
STRIP_Y = np.arange(H // STRIP) * STRIP + (STRIP - 1) / 2.0


def rows_through(vp_x: float, vp_y: float, x_bottoms: list[float]) -> list[tuple[float, float]]:
    """(x_top, x_bottom) of lines through (vp_x, vp_y) that cross y = H - 1 at x_bottoms."""
    out = []
    for xb in x_bottoms:
        slope = (xb - vp_x) / (H - 1 - vp_y)
        out.append((xb - slope * (H - 1), xb))
    return out


def strip_points(lines: list[tuple[float, float]], strips: list[np.ndarray] | None = None,
                 noise_px: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points of each line at the middle rows of the given strips (all by default)."""
    rng = np.random.default_rng(seed)
    xs, ks = [], []
    for i, (xt, xb) in enumerate(lines):
        k = np.arange(len(STRIP_Y)) if strips is None else strips[i]
        y = STRIP_Y[k]
        xs.append(xt + (xb - xt) * y / (H - 1) + rng.normal(0, noise_px, len(k)) * (noise_px > 0))
        ks.append(k)
    return np.concatenate(xs), np.concatenate(ks)


def clusters_of(x: np.ndarray, strip: np.ndarray) -> StripClusters:
    order = np.lexsort((x, strip))
    x, strip = x[order], strip[order]
    return StripClusters(x, STRIP_Y[strip], strip, np.ones(len(x), int))


def vp_xy(p: Pencil) -> tuple[float, float]:
    h = p.homogeneous
    return h[0] / h[2], h[1] / h[2]


def test_projection_puts_a_pencil_line_on_one_point():
    # Every point of a line through the VP projects to where that line crosses y_ref.
    vp_x, vp_y, y_ref, x_ref = 250.0, -200.0, 300.0, 320.0
    p = Pencil(x_ref, y_ref, 1.0 / (y_ref - vp_y), (vp_x - x_ref) / (y_ref - vp_y))
    assert vp_xy(p) == pytest.approx((vp_x, vp_y))
    ys = np.array([10.0, 200.0, 479.0])
    xs = vp_x + (ys - vp_y) * 0.4
    expected = vp_x + (y_ref - vp_y) * 0.4
    assert project(xs, ys, x_ref, y_ref, p.d, p.t) == pytest.approx(np.full(3, expected))


def test_vanishing_point_is_found_among_distractors():
    lines = rows_through(300.0, -150.0, [-180.0, 60.0, 300.0, 540.0, 780.0])
    x, strip = strip_points(lines, noise_px=1.5, seed=1)
    rng = np.random.default_rng(2)
    n_noise = 60  # weeds: a third as many points as the rows, anywhere
    x = np.r_[x, rng.uniform(0, W, n_noise)]
    strip = np.r_[strip, rng.integers(0, len(STRIP_Y), n_noise)]
    inside = (x > 0) & (x < W)
    hc = clusters_of(x[inside], strip[inside])
    p = find_vanishing_point(hc.x, hc.y, W)
    assert p is not None
    vx, vy = vp_xy(p)
    assert abs(vx - 300.0) < 15 and abs(vy + 150.0) < 40
    rows, spacing = pencil_clusters(hc, p, W)
    assert len(rows) == 5
    fitted, crossings, rows = fit_pencil(rows, p, spacing)
    vx, vy = vp_xy(fitted)
    assert abs(vx - 300.0) < 3 and abs(vy + 150.0) < 8
    # Compared at mid-height, where every row is in view: the outer rows' x_bottom lies
    # 180 px beyond the image, where a few hundredths of a degree are pixels.
    got = sorted(float(r.x_at(240.0)) for r in pencil_row_lines(fitted, crossings, rows, H))
    want = [300.0 + (xb - 300.0) * (240.0 + 150.0) / (H - 1 + 150.0) for xb, _ in
            [(-180.0, 0), (60.0, 0), (300.0, 0), (540.0, 0), (780.0, 0)]]
    assert got == pytest.approx(want, abs=1.5)


def test_parallel_rows_put_the_vanishing_point_at_infinity():
    # A camera looking straight down: rows are parallel, here tilted by a heading error.
    lines = [(xb - 0.2 * (H - 1), xb) for xb in (100.0, 260.0, 420.0, 580.0)]
    x, strip = strip_points(lines, noise_px=1.0, seed=3)
    hc = clusters_of(x, strip)
    p = find_vanishing_point(hc.x, hc.y, W)
    rows, _ = pencil_clusters(hc, p, W)
    fitted, crossings, rows = fit_pencil(rows, p)
    assert fitted.d * H < 0.02  # the VP is more than 50 image heights away
    slopes = [(r.x_bottom - r.x_top) / (H - 1)
              for r in pencil_row_lines(fitted, crossings, rows, H)]
    assert slopes == pytest.approx([0.2] * 4, abs=0.01)


def test_sparse_rows_are_kept_and_a_distractor_between_rows_is_not_absorbed():
    lines = rows_through(320.0, -300.0, [120.0, 320.0, 520.0])
    # Young plants a metre apart: each row has points in only 5 of 24 strips.
    strips = [np.array([2, 7, 12, 17, 22]), np.array([0, 5, 9, 15, 21]),
              np.array([3, 8, 11, 19, 23])]
    x, strip = strip_points(lines, strips, noise_px=1.0, seed=4)
    # A line of weeds midway between the first two rows, in 4 strips.
    weeds = rows_through(320.0, -300.0, [220.0])
    wx, wk = strip_points(weeds, [np.array([4, 10, 16, 20])], seed=5)
    hc = clusters_of(np.r_[x, wx], np.r_[strip, wk])
    p = find_vanishing_point(hc.x, hc.y, W)
    rows, _ = pencil_clusters(hc, p, W, min_points=5)
    assert len(rows) == 3
    members = np.concatenate([r.x for r in rows])
    assert not np.isin(wx, members).any()


def test_fit_pencil_is_exact_on_exact_points():
    lines = rows_through(180.0, -90.0, [-50.0, 150.0, 350.0, 550.0])
    rows = []
    for xt, xb in lines:
        y = STRIP_Y[::2]
        rows.append(RowCluster(xt + (xb - xt) * y / (H - 1), y))
    start = Pencil(W / 2, 240.0, 1 / 500.0, 0.1)  # well off the truth
    fitted, crossings, rows = fit_pencil(rows, start, iterations=50)
    vx, vy = vp_xy(fitted)
    assert (vx, vy) == pytest.approx((180.0, -90.0), abs=1e-3)
    lines_fit = pencil_row_lines(fitted, crossings, rows, H)
    for (xt, xb), r in zip(lines, lines_fit, strict=True):
        assert (r.x_top, r.x_bottom) == pytest.approx((xt, xb), abs=1e-3)
        assert r.residual_px < 1e-3


def noisy_pencil_rows(seed: int) -> list[RowCluster]:
    """2-5 rows of a random pencil, points in a random subset of the strips, 3 px noise."""
    rng = np.random.default_rng(seed)
    lines = rows_through(rng.uniform(150, 490), rng.uniform(-400, -60),
                         list(np.sort(rng.uniform(-300, 940, rng.integers(2, 6)))))
    rows = []
    for xt, xb in lines:
        y = np.sort(rng.choice(STRIP_Y, rng.integers(6, len(STRIP_Y)), replace=False))
        rows.append(RowCluster(xt + (xb - xt) * y / (H - 1) + rng.normal(0, 3.0, len(y)), y))
    return rows


@pytest.mark.parametrize("seed", range(6))
def test_fit_pencil_reaches_the_least_squares_optimum_of_noisy_rows(seed):
    # Against a general solver on the same model: a fit that stops early (as
    # alternating between the crossings and the VP does) leaves the optimum by pixels.
    from scipy.optimize import least_squares

    rows = noisy_pencil_rows(seed)
    start = Pencil(W / 2, 240.0, 1 / 600.0, 0.0)
    fitted, crossings, kept = fit_pencil(rows, start)

    def residuals(p: np.ndarray) -> np.ndarray:
        d, t, c = p[0], p[1], p[2:]
        return np.concatenate([r.x - (c[i] + (r.y - 240.0) * (d * (c[i] - W / 2) - t))
                               for i, r in enumerate(rows)])

    ref = least_squares(residuals, np.r_[fitted.d, fitted.t, crossings], x_scale="jac",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    ours = float(np.sum(residuals(np.r_[fitted.d, fitted.t, crossings]) ** 2))
    assert ours <= 2.0 * ref.cost * (1 + 1e-6) + 1e-9  # least_squares' cost is half the sum
    for got, want in zip(pencil_row_lines(fitted, crossings, kept, H),
                         pencil_row_lines(Pencil(W / 2, 240.0, ref.x[0], ref.x[1]), ref.x[2:],
                                          rows, H), strict=True):
        assert (got.x_top, got.x_bottom) == pytest.approx((want.x_top, want.x_bottom), abs=0.01)


@pytest.mark.parametrize("seed", range(4))
def test_the_weighted_pencil_reaches_its_weighted_least_squares_optimum(seed):
    # Each point's squared residual weighted by g^-p, g = 1 + d (y - y_ref) at the
    # starting VP: against a general solver on the same weighted model.
    from scipy.optimize import least_squares

    rows = noisy_pencil_rows(100 + seed)
    start = Pencil(W / 2, 240.0, 1 / 600.0, 0.0)
    fitted, crossings, _ = fit_pencil(rows, start, weight_power=1.0)
    sqrt_w = [np.sqrt(1.0 / (1.0 + start.d * (r.y - 240.0))) for r in rows]

    def residuals(p: np.ndarray) -> np.ndarray:
        d, t, c = p[0], p[1], p[2:]
        return np.concatenate([sw * (r.x - (c[i] + (r.y - 240.0) * (d * (c[i] - W / 2) - t)))
                               for i, (r, sw) in enumerate(zip(rows, sqrt_w, strict=True))])

    ref = least_squares(residuals, np.r_[fitted.d, fitted.t, crossings], x_scale="jac",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    ours = float(np.sum(residuals(np.r_[fitted.d, fitted.t, crossings]) ** 2))
    assert ours <= 2.0 * ref.cost * (1 + 1e-6) + 1e-9


def test_weighting_by_the_image_scale_fits_rows_whose_scatter_grows_with_it_better():
    # Points that scatter in proportion to the image scale g (a plant spans more pixels
    # near the camera): the inverse-variance weights (p = 2) place the rows' near ends
    # closer than the unweighted fit does, over many frames (measured: 1.23 against
    # 1.48 px).
    vp = (300.0, -150.0)
    lines = rows_through(*vp, [-100.0, 150.0, 400.0, 650.0])
    start = Pencil(W / 2, float(np.median(STRIP_Y)), 1 / (np.median(STRIP_Y) - vp[1]), 0.0)
    err = {0.0: [], 2.0: []}
    for seed in range(40):
        rng = np.random.default_rng(seed)
        rows = []
        for xt, xb in lines:
            y = STRIP_Y
            g = 1.0 + start.d * (y - start.y_ref)
            rows.append(RowCluster(xt + (xb - xt) * y / (H - 1) + rng.normal(0, 4.0 * g), y))
        for p, out in err.items():
            fitted, crossings, kept = fit_pencil(rows, start, weight_power=p)
            ends = [r.x_bottom for r in pencil_row_lines(fitted, crossings, kept, H)]
            out.append(np.abs(np.array(ends) - [xb for _, xb in lines]).mean())
    assert np.mean(err[2.0]) < 0.9 * np.mean(err[0.0]), (np.mean(err[2.0]), np.mean(err[0.0]))


def test_too_few_points_give_no_vanishing_point():
    assert find_vanishing_point(np.array([1.0, 2.0, 3.0]), np.array([5.0, 9.0, 20.0]), W) is None
    assert find_vanishing_point(np.arange(10.0), np.full(10, 100.0), W) is None


def _distracted_pencil(vp_x: float, vp_y: float, seed: int = 1) -> StripClusters:
    lines = rows_through(vp_x, vp_y, [-180.0, 60.0, 300.0, 540.0, 780.0])
    x, strip = strip_points(lines, noise_px=1.5, seed=seed)
    rng = np.random.default_rng(seed + 1)
    x = np.r_[x, rng.uniform(0, W, 60)]
    strip = np.r_[strip, rng.integers(0, len(STRIP_Y), 60)]
    inside = (x > 0) & (x < W)
    return clusters_of(x[inside], strip[inside])


def test_a_search_near_the_last_vanishing_point_finds_the_same_one():
    hc = _distracted_pencil(300.0, -150.0)
    full = find_vanishing_point(hc.x, hc.y, W)
    # The last frame's VP a few pixels off this one's.
    near = np.array([310.0, -140.0, 1.0])
    tracked = find_vanishing_point(hc.x, hc.y, W, near=near)
    assert tracked.tracked and not full.tracked
    assert vp_xy(tracked) == pytest.approx(vp_xy(full), abs=6.0)
    assert abs(vp_xy(tracked)[0] - 300.0) < 15 and abs(vp_xy(tracked)[1] + 150.0) < 40


def test_a_vanishing_point_that_moved_beyond_the_tracked_grid_is_searched_in_full():
    # The boat yawed: the VP is 260 px to the side of the last frame's.
    hc = _distracted_pencil(300.0, -150.0)
    near = np.array([560.0, -150.0, 1.0])
    p = find_vanishing_point(hc.x, hc.y, W, near=near)
    full = find_vanishing_point(hc.x, hc.y, W)
    assert not p.tracked
    assert (p.d, p.t) == (full.d, full.t)


def test_a_low_camera_sees_its_rows_fan_out_past_45_deg_but_never_parallel_at_45():
    # A forward camera at 5 deg pitch has the rows' VP in the image, 50 px above the
    # median point row: turned 8 deg from the rows, the VP sits 70 px aside, t = 1.4
    # (a real 1280x720 rover recording at 640 px: 13 % of its frames were refused).
    d = 1.0 / 50.0
    assert Pencil(W / 2.0, 224.0, d, 70.0 * d).forward_visible(W)
    # Parallel lines at 45 deg (a tree line's branches) are no forward camera's rows,
    # nor is a VP a forward camera's 35 deg of heading never puts that far aside.
    assert not Pencil(W / 2.0, 224.0, 0.0, 1.0).forward_visible(W)
    assert not Pencil(W / 2.0, 224.0, d, 1.2 * W * d).forward_visible(W)
