"""The camera's mounting from the rows it sees (guidance.selfcal), on exact image rows."""

from dataclasses import dataclass

import numpy as np
import pytest

from paddypilot.guidance.camera import CameraModel
from paddypilot.guidance.selfcal import combine, gap_error, level_pitch_deg, mount_from_rows


@dataclass(frozen=True)
class Row:
    x_top: float
    x_bottom: float
    height_px: int
    y_min_px: float
    y_max_px: float


def rows_seen(cam: CameraModel, spacing_m: float, lanes: range, skip: tuple[int, ...] = ()
              ) -> tuple[list[Row], np.ndarray]:
    """Image rows of ground lines ``spacing_m`` apart along the vehicle's x, and their
    homogeneous VP."""
    h = cam.height_px
    rows, lines = [], []
    for k in lanes:
        if k in skip:
            continue
        y = (k + 0.5) * spacing_m
        uv, ok = cam.ground_to_pixels(np.array([[2.0, y], [40.0, y]]))
        assert ok.all()
        (u0, v0), (u1, v1) = uv
        slope = (u1 - u0) / (v1 - v0)
        x_top = u0 - slope * v0
        rows.append(Row(x_top, x_top + slope * (h - 1), h, max(v1, 0.0), h - 1.0))
        lines.append(np.cross([u0, v0, 1.0], [u1, v1, 1.0]))
    vp = np.cross(lines[0], lines[-1])
    return rows, vp if vp[2] >= 0 else -vp


@pytest.mark.parametrize(("pitch", "roll", "height"), [(15.0, 0.0, 0.9), (35.0, 2.0, 1.5),
                                                       (55.0, -3.0, 1.2)])
def test_pitch_roll_and_spacing_come_back_from_exact_rows(pitch, roll, height):
    cam = CameraModel.from_hfov(1280, 720, 69.0, height_m=height, pitch_deg=pitch,
                                roll_deg=roll)
    rows, vp = rows_seen(cam, 0.3, range(-4, 4), skip=(1,))  # one row missed
    e = mount_from_rows(cam, rows, vp)
    assert e is not None
    assert e.pitch_deg == pytest.approx(pitch, abs=0.05)
    assert e.roll_deg == pytest.approx(roll, abs=0.15)
    assert e.spacing_per_height * height == pytest.approx(0.3, rel=0.01)


def test_the_vp_ray_is_level_at_the_pitch_found():
    cam = CameraModel.from_hfov(640, 480, 60.0, height_m=1.5, pitch_deg=40.0)
    _, vp = rows_seen(cam, 0.3, range(-2, 2))
    assert level_pitch_deg(cam, vp, 0.0) == pytest.approx(40.0, abs=0.01)


def test_gaps_of_one_and_two_spacings_are_one_lattice():
    spacing, err = gap_error(np.array([0.0, 0.3, 0.9, 1.2]))
    assert spacing == pytest.approx(0.3) and err == pytest.approx(0.0, abs=1e-12)


def test_the_scale_follows_from_the_one_length_given():
    cam = CameraModel.from_hfov(640, 480, 60.0, height_m=1.5, pitch_deg=45.0)
    rows, vp = rows_seen(cam, 0.3, range(-3, 3))
    e = mount_from_rows(cam, rows, vp)
    by_height = combine([e], height_m=1.5)
    by_spacing = combine([e], row_spacing_m=0.3)
    assert by_height.row_spacing_m == pytest.approx(0.3, rel=0.01)
    assert by_spacing.height_m == pytest.approx(1.5, rel=0.01)
    with pytest.raises(ValueError, match="exactly one"):
        combine([e], height_m=1.5, row_spacing_m=0.3)
    with pytest.raises(ValueError, match="three rows"):
        combine([], height_m=1.5)
    assert mount_from_rows(cam, rows[:2], vp) is None  # roll needs two gaps
