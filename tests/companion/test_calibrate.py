"""Calibration from rendered chessboard photos of a known camera."""

import tomllib

import cv2
import numpy as np

from paddypilot.companion.desk.calibrate import board_points
from paddypilot.companion.desk.cli import main


def render_board(k: np.ndarray, rvec, tvec, size=(640, 480), cols=9, rows=6, sq=0.025):
    """A chessboard photo: the board texture warped by the homography of its pose."""
    px = 40  # texture pixels per square
    tex = np.full(((rows + 3) * px, (cols + 3) * px), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y0, x0 = (r + 1) * px, (c + 1) * px
                tex[y0 : y0 + px, x0 : x0 + px] = 0
    # Texture pixel -> board metres (corner (0, 0) is the first inner corner).
    m = np.array([[sq / px, 0, -2 * sq], [0, sq / px, -2 * sq], [0, 0, 1.0]])
    r, _ = cv2.Rodrigues(np.asarray(rvec, float))
    h = k @ np.column_stack((r[:, 0], r[:, 1], np.asarray(tvec, float))) @ m
    return cv2.warpPerspective(tex, h, size, borderValue=180)


def test_calibration_recovers_the_focal_length(tmp_path, capsys):
    k = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    rng = np.random.default_rng(0)
    for i in range(8):
        rvec = rng.uniform(-0.35, 0.35, 3)
        tvec = np.array([rng.uniform(-0.12, 0.0), rng.uniform(-0.1, 0.0), rng.uniform(0.45, 0.6)])
        cv2.imwrite(str(tmp_path / f"b{i}.png"), render_board(k, rvec, tvec))
    (tmp_path / "junk.png").write_bytes(b"not a png")
    out = tmp_path / "cam.toml"
    assert main(["calibrate", str(tmp_path), "--board", "9x6", "--square-mm", "25",
                 "--write", str(out)]) == 0
    cam = tomllib.loads(out.read_text())["camera"]
    assert abs(cam["fx_px"] - 600) < 6 and abs(cam["cy_px"] - 240) < 6
    assert "height_m" not in cam  # mounting must be measured, never defaulted
    assert "junk.png" in capsys.readouterr().err


def test_calibration_without_boards_is_a_clear_error(tmp_path):
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((100, 100), 128, np.uint8))
    import pytest

    with pytest.raises(SystemExit, match="at least 3"):
        main(["calibrate", str(tmp_path)])


def test_board_points_grid():
    p = board_points(3, 2, 0.1)
    assert p.shape == (6, 3)
    np.testing.assert_allclose(p[-1], [0.2, 0.1, 0.0], atol=1e-7)
