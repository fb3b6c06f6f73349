"""Each detector stage against hand-made arrays whose answer is known."""

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from paddypilot.vision.clustering import (
    SpacingModel,
    StripClusters,
    horizontal_clusters,
    vertical_clusters,
)
from paddypilot.vision.features import extract_feature_points, strip_thresholds
from paddypilot.vision.indices import cive, exg, exg_float, ndi, veg
from paddypilot.vision.islands import remove_small_islands
from paddypilot.vision.rows import central_line
from paddypilot.vision.threshold import histogram, otsu2, otsu3


# -- indices ---------------------------------------------------------------------------------
def test_saturated_green_does_not_wrap():
    # 2G - R - B = 510 for pure green: a uint8 cast would wrap it to 254 or worse.
    px = np.array([[[0, 255, 0], [255, 0, 255], [255, 255, 255], [0, 0, 0], [40, 200, 30]]],
                  np.uint8)
    g = exg(px)
    assert g[0, 0] == 255  # pure green is the greenest
    assert g[0, 2] == 0 and g[0, 3] == 0  # white and black are not green
    assert g[0, 4] > 150
    assert g[0, 1] == 0  # magenta (R+B) is the opposite of green


def test_exg_integer_path_matches_float_definition():
    rng = np.random.default_rng(1)
    img = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    expected = np.clip(exg_float(img) * 255.0, 0, 255)
    assert np.abs(exg(img).astype(float) - expected).max() <= 1.0


def test_other_indices_rank_green_above_grey():
    px = np.array([[[40, 200, 30], [128, 128, 128]]], np.uint8)
    for fn in (ndi, cive, veg):
        out = fn(px)
        assert out.dtype == np.uint8 and out[0, 0] > out[0, 1], fn.__name__


# -- thresholds ---------------------------------------------------------------------------------
def brute_force_otsu3(img: np.ndarray) -> tuple[float, set[tuple[int, int]]]:
    """sigma_B^2 of Eq. 18 by its definition over all (k1, k2), and the argmax set."""
    x = img.ravel().astype(np.float64)
    mg = x.mean()
    best, arg = -1.0, set()
    levels = np.arange(256)
    hist = np.bincount(img.ravel(), minlength=256).astype(float)
    p = hist / hist.sum()
    for k1 in range(255):
        for k2 in range(k1 + 1, 255):
            s = 0.0
            for lo, hi in ((0, k1), (k1 + 1, k2), (k2 + 1, 255)):
                pc = p[lo : hi + 1].sum()
                if pc > 0:
                    mc = (levels[lo : hi + 1] * p[lo : hi + 1]).sum() / pc
                    s += pc * (mc - mg) ** 2
            if s > best + 1e-9:
                best, arg = s, {(k1, k2)}
            elif abs(s - best) <= 1e-9:
                arg.add((k1, k2))
    return best, arg


def partition(img, k1, k2):
    return np.digitize(img, [k1 + 0.5, k2 + 0.5])


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**32 - 1))
@pytest.mark.slow
def test_otsu3_maximises_eq18(seed):
    rng = np.random.default_rng(seed)
    img = (rng.random((24, 31)) ** rng.uniform(0.3, 3) * rng.integers(8, 64)).astype(np.uint8)
    if len(np.unique(img)) < 3:
        return
    _best, args = brute_force_otsu3(img)
    r = otsu3(histogram(img))
    k1, k2 = r.thresholds
    # The thresholds split the pixels exactly as a maximiser of Eq. 18 does.
    assert any(np.array_equal(partition(img, k1, k2), partition(img, a, b)) for a, b in args)


def neutral_hist(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The histogram for scikit-image with a negligible bin in front of it.

    scikit-image initialises its first moment with prob[0] instead of 0 (treating the
    lowest occupied level as one level higher), so on raw images it is off by one level
    in about one image in six; it also trims empty end bins. A leading bin of weight
    1e-30 is kept and makes that term vanish; the two searches then agree."""
    return np.r_[1e-30, counts.astype(float)], np.arange(-1, 256)


def test_otsu3_equals_scikit_image():
    skimage = pytest.importorskip("skimage.filters")
    rng = np.random.default_rng(0)
    for _ in range(30):
        img = (rng.random((60, 80)) ** rng.uniform(0.3, 3) * 255).astype(np.uint8)
        counts = np.bincount(img.ravel(), minlength=256)
        sk = skimage.threshold_multiotsu(hist=neutral_hist(counts), classes=3)
        assert tuple(int(v) for v in sk) == otsu3(histogram(img)).thresholds


def test_otsu3_equals_scikit_image_on_rendered_frames():
    skimage = pytest.importorskip("skimage.filters")
    from paddypilot.sim.dataset import synth_frames

    for img, _ in synth_frames(3, "strong", seed=4, width_px=320, height_px=240):
        g = exg(img)
        counts = np.bincount(g.ravel(), minlength=256)
        sk = skimage.threshold_multiotsu(hist=neutral_hist(counts), classes=3)
        assert tuple(int(v) for v in sk) == otsu3(histogram(g)).thresholds


def test_otsu3_maximises_eq18_with_a_class_of_one_pixel_in_20_mpx():
    # A level holding one pixel of 20 Mpx (a share below float32's resolution): the
    # thresholds still maximise Eq. 18.
    counts = np.zeros(256)
    counts[[20, 90, 91, 200]] = [8e6, 1.0, 6e6, 6e6]
    p = counts / counts.sum()

    def between(k1: int, k2: int) -> float:  # Eq. 18, class by class
        levels, m_g, s = np.arange(256.0), float(np.arange(256.0) @ p), 0.0
        for lo, hi in ((0, k1), (k1 + 1, k2), (k2 + 1, 255)):
            pc = p[lo:hi + 1].sum()
            if pc > 0:
                s += pc * (float(levels[lo:hi + 1] @ p[lo:hi + 1]) / pc - m_g) ** 2
        return s

    best = max(between(k1, k2) for k1 in range(20, 200) for k2 in range(k1 + 1, 200))
    assert between(*otsu3(counts).thresholds) == pytest.approx(best, rel=1e-12)


def test_otsu2_matches_opencv():
    rng = np.random.default_rng(2)
    for _ in range(20):
        img = (rng.random((50, 70)) ** rng.uniform(0.3, 3) * 255).astype(np.uint8)
        t, _ = cv2.threshold(img, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        assert otsu2(histogram(img)).thresholds[0] == int(t)


def test_three_populations_and_tied_thresholds_averaged():
    # Three grey values: every k1 in [10, 99] and k2 in [100, 199] ties; the paper
    # averages ties, so the thresholds fall mid-gap.
    img = np.array([10] * 50 + [100] * 30 + [200] * 20, np.uint8).reshape(10, 10)
    r = otsu3(histogram(img))
    assert r.thresholds == (55, 150)
    assert r.class_prob == pytest.approx((0.5, 0.3, 0.2))
    assert r.eta == pytest.approx(1.0)


# -- islands --------------------------------------------------------------------------------
def test_island_filter_area_and_8_connectivity():
    m = np.zeros((40, 40), np.uint8)
    m[2:7, 2:8] = 1  # 30 px: kept
    m[20:25, 20:25] = 1  # 25 px ...
    m[25, 25] = 1  # ... + a diagonal neighbour, 8-connected: 26 px, dropped
    m[30:32, 30:32] = 1  # 4 px: dropped
    out = remove_small_islands(m, 30)
    assert out[2:7, 2:8].all()
    assert out.sum() == 30


@pytest.mark.parametrize("n_specks", [50, 400])  # under and over 256 components
def test_island_filter_matches_a_reference_at_any_component_count(n_specks):
    rng = np.random.default_rng(n_specks)
    m = np.zeros((200, 300), np.uint8)
    for _ in range(n_specks):  # isolated specks of 1-4 px on a grid, never touching
        y, x = 4 * rng.integers(0, 50), 4 * rng.integers(0, 75)
        m[y:y + rng.integers(1, 3), x:x + rng.integers(1, 3)] = 1
    m[100:110, 100:110] = 1  # one big island
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    assert (n > 256) == (n_specks > 256)  # both lookup paths are exercised
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= 30)
    expected = np.isin(labels, big[big > 0]).astype(np.uint8)
    assert (remove_small_islands(m, 30) == expected).all()


def test_island_filter_past_what_16_bit_labels_hold():
    # 76 800 one-pixel specks 2 px apart (none 8-connected to another) and one big
    # island: more components than 16-bit labels hold, so the filter labels in 32 bits.
    m = np.zeros((480, 640), np.uint8)
    m[::2, ::2] = 1
    m[100:110, 100:110] = 1
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    assert n > 65536
    big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= 30)
    assert len(big) == 2  # the background and the island (with the specks it touches)
    assert (remove_small_islands(m, 30) == (labels == big[1])).all()


# -- feature points ---------------------------------------------------------------------------
def test_two_strips_two_bars_give_points_at_bar_centres():
    m = np.zeros((40, 100), np.uint8)
    m[:, 20:31] = 1  # bar centred at x = 25
    m[:, 60:65] = 1  # bar centred at x = 62
    fp = extract_feature_points(m, 20, mu=0.3)
    assert len(fp) == 4
    assert sorted(fp.x[fp.strip == 0]) == [25.0, 62.0]
    assert set(fp.y) == {9.5, 29.5}


def test_strip_threshold_follows_eq22():
    t = strip_thresholds(3, 20, 0.3)
    np.testing.assert_allclose(t, 0.3 * 20 * np.exp(np.array([1, 2, 3]) / 100))


def test_thin_noise_below_threshold_gives_no_point():
    m = np.zeros((20, 50), np.uint8)
    m[:5, 10] = 1  # 5 px in a column < T(1) = 6.06
    assert len(extract_feature_points(m, 20)) == 0


def test_run_cut_by_image_side_gives_no_point():
    m = np.zeros((20, 50), np.uint8)
    m[:, 0:6] = 1
    m[:, 30:36] = 1
    fp = extract_feature_points(m, 20)
    assert list(fp.x) == [32.5]


# -- clustering -------------------------------------------------------------------------------
def strips_from(points: list[tuple[float, int]], strip_h: float = 20.0) -> StripClusters:
    pts = sorted(points, key=lambda p: (p[1], p[0]))
    x = np.array([p[0] for p in pts])
    s = np.array([p[1] for p in pts])
    return StripClusters(x, s * strip_h + strip_h / 2, s, np.ones(len(x), int))


def test_horizontal_clustering_merges_points_of_one_row():
    from paddypilot.vision.features import FeaturePoints

    x = np.array([100.0, 106.0, 111.0, 300.0, 304.0, 500.0])
    fp = FeaturePoints(x=x, y=np.full(6, 10.0), strip=np.zeros(6, int),
                       width=np.ones(6), strip_y=np.array([10.0]), strip_height_px=20)
    hc = horizontal_clusters(fp, 640)
    np.testing.assert_allclose(hc.x, [(100 + 106 + 111) / 3, 302.0, 500.0])
    assert list(hc.members) == [3, 2, 1]


def test_gap_in_a_row_does_not_split_the_cluster():
    spacing = SpacingModel(100.0, 0.0, 10.0)
    # A vertical row at x = 200 with strips 10-13 missing, and its neighbour at x = 300.
    pts = [(200.0 + 0.3 * k, k) for k in range(24) if not 10 <= k <= 13]
    pts += [(300.0, k) for k in range(24)]
    rows = vertical_clusters(strips_from(pts), spacing)
    assert len(rows) == 2
    assert sorted(len(r.x) for r in rows) == [20, 24]


def test_distractor_between_rows_is_not_absorbed():
    spacing = SpacingModel(100.0, 0.0, 10.0)
    pts = [(200.0, k) for k in range(24)] + [(300.0, k) for k in range(24)]
    pts += [(250.0, 7), (252.0, 8)]  # a weed halfway between the rows
    rows = vertical_clusters(strips_from(pts), spacing)
    assert len(rows) == 2
    for r in rows:
        assert np.ptp(r.x) == 0.0  # no row took a weed point


def test_central_line_between_enclosing_rows():
    g = central_line(np.array([250.0, 330.0, 400.0]), np.array([100.0, 340.0, 560.0]), 640, 480)
    assert g is not None and (g.left, g.right) == (0, 1)
    assert g.x_bottom == pytest.approx(220.0) and g.x_top == pytest.approx(290.0)
    assert central_line(np.array([10.0]), np.array([10.0]), 640, 480) is None
    # Missing row between the pair (gap far wider than the others): no line.
    assert central_line(np.array([0.0, 100, 200, 700]), np.array([0.0, 100, 200, 700]),
                        640, 480) is None


def test_missed_row_is_inferred_for_the_lane_only():
    from paddypilot.vision.rows import RowLine, infer_missing_rows

    def row(xt, xb, pts=10):
        return RowLine(xt, xb, 480, pts, 2.0, 50.0, 479.0)

    # Rows every 100 px at the bottom (80 at the top); the one at 320 is missing.
    rows = [row(80, 20), row(160, 120), row(220, 220), row(380, 420), row(460, 520)]
    out = infer_missing_rows(rows)
    assert len(out) == 6
    inferred = [r for r in out if r.inferred]
    assert len(inferred) == 1
    assert inferred[0].x_bottom == 320 and inferred[0].x_top == 300
    # An irregular gap (1.3x) infers nothing.
    assert len(infer_missing_rows([row(0, 0), row(100, 100), row(230, 230), row(330, 330)])) == 4
    # Two rows missed side by side (a shadow over them): a gap of 3 spacings, evenly.
    three = [row(80, 20), row(160, 120), row(220, 220), row(460, 520), row(540, 620)]
    out = infer_missing_rows(three)
    assert [(r.x_top, r.x_bottom) for r in out if r.inferred] == [(300, 320), (380, 420)]
    # 2.5 spacings is neither one row missed nor two; more than max_missed: nothing.
    assert len(infer_missing_rows([row(0, 0), row(100, 100), row(350, 350),
                                   row(450, 450)])) == 4
    assert len(infer_missing_rows(three, max_missed=1)) == 5


def test_a_row_missed_between_the_only_two_found_is_inferred_from_the_crop_lattice():
    # crdld-train: the camera's own row sparse, only its neighbours found, 480 px apart
    # at the bottom where the crop mass's lattice is 240 px: the lane is half of that.
    from paddypilot.vision.rows import RowLine, central_line, infer_missing_rows

    def row(xt, xb):
        return RowLine(xt, xb, 480, 10, 2.0, 50.0, 479.0)

    two = [row(300, 80), row(340, 560)]
    out = infer_missing_rows(two, lattice_px=240.0)
    assert [r.inferred for r in out] == [False, True, False]
    assert (out[1].x_top, out[1].x_bottom) == (320, 320)
    g = central_line(np.array([r.x_top for r in out]), np.array([r.x_bottom for r in out]),
                     640, 480)
    assert g is not None and g.x_bottom == pytest.approx(200.0)  # not 320, on the row
    # Neighbours one lattice apart, no lattice, or a gap 1.4x it: nothing inferred.
    assert len(infer_missing_rows(two, lattice_px=480.0)) == 2
    assert len(infer_missing_rows(two)) == 2
    assert len(infer_missing_rows(two, lattice_px=340.0)) == 2


def test_the_missed_near_row_of_the_lane_the_camera_is_in_is_inferred():
    # Sparse young plants (crdld-train): the two rows found lie right of the bottom
    # centre (319.5 of 640); the lane's left row, one gap further left, was missed.
    from paddypilot.vision.rows import RowLine, central_line, infer_outer_row

    def row(xt, xb, pts=10):
        return RowLine(xt, xb, 480, pts, 2.0, 50.0, 479.0)

    rows = [row(330, 400, 12), row(360, 620, 7)]
    out = infer_outer_row(rows, 640)
    assert [r.inferred for r in out] == [True, False, False]
    assert (out[0].x_top, out[0].x_bottom) == (300, 180) and out[0].points == 7
    g = central_line(np.array([r.x_top for r in out]), np.array([r.x_bottom for r in out]),
                     640, 480)
    assert g is not None and g.x_bottom == pytest.approx(290.0)
    # Mirrored on the right; nothing where the centre lies between the rows, or more
    # than a gap beyond them (the lane there is not bounded by one missed row).
    right = infer_outer_row([row(300, 40), row(310, 240)], 640)
    assert right[-1].inferred and right[-1].x_bottom == 440
    assert not any(r.inferred for r in infer_outer_row([row(300, 200), row(340, 420)], 640))
    assert not any(r.inferred for r in infer_outer_row([row(330, 500), row(360, 620)], 640))
    assert infer_outer_row([row(330, 400)], 640) == [row(330, 400)]
    # A lone row: the crop lattice's spacing (at the top, at the bottom) stands in for
    # the gap, on the side of the bottom centre, within one spacing of it only.
    lone = infer_outer_row([row(330, 400)], 640, (20.0, 150.0))
    assert [r.inferred for r in lone] == [True, False]
    assert (lone[0].x_top, lone[0].x_bottom) == (310.0, 250.0)
    assert infer_outer_row([row(330, 200)], 640, (20.0, 150.0))[1].x_bottom == 350.0
    assert infer_outer_row([row(330, 100)], 640, (20.0, 150.0)) == [row(330, 100)]
