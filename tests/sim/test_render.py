import numpy as np
import pytest

from paddypilot.sim.dataset import SynthCamera, synth_dataset, synth_frames
from paddypilot.sim.field import FieldLayout, generate_field
from paddypilot.sim.labels import dataset_items, read_label
from paddypilot.sim.levels import LEVELS, appearance_for
from paddypilot.sim.render import FieldPose, frame_truth


def exg(img: np.ndarray) -> np.ndarray:
    f = img.astype(np.float64)
    s = f.sum(axis=2) + 1e-6
    return (2 * f[..., 1] - f[..., 0] - f[..., 2]) / s


def mean_along(img_exg: np.ndarray, x_at, ys: np.ndarray, half_width: int = 2) -> float:
    vals = []
    w = img_exg.shape[1]
    for y in ys:
        x = round(float(x_at(y)))
        lo, hi = max(0, x - half_width), min(w, x + half_width + 1)
        if lo < hi:
            vals.append(img_exg[int(y), lo:hi].mean())
    return float(np.mean(vals))


@pytest.mark.parametrize("level", LEVELS)
def test_every_level_renders_with_truth(level):
    img, label = next(synth_frames(1, level, seed=3))
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8
    assert len(label.rows) >= 3
    assert label.guidance is not None
    assert [r.x_bottom for r in label.rows] == sorted(r.x_bottom for r in label.rows)
    assert all(r.y_bottom == 479 for r in label.rows)


def test_truth_lines_pass_through_plants():
    # Green along the true rows, much less halfway between them: the lines are where the
    # plants are. Averaged over a few frames of the weak level.
    on, off = [], []
    for img, label in synth_frames(4, "weak", seed=11):
        e = exg(img)
        ys = np.arange(int(max(r.y_top for r in label.rows)) + 5, 475, 4)
        for a, b in zip(label.rows, label.rows[1:], strict=False):
            on.append(mean_along(e, a.x_at, ys))
            off.append(mean_along(e, lambda y, a=a, b=b: (a.x_at(y) + b.x_at(y)) / 2, ys))
    assert np.mean(on) > np.mean(off) + 0.08


def test_pose_truth_sign_convention():
    lay = FieldLayout(n_rows=7)
    fld = generate_field(lay, appearance_for("weak"), 1)
    cam = SynthCamera().model(640, 480)
    # Vehicle 5 cm left of lane 2's centre, turned 4 deg right of the rows.
    pose = FieldPose(1.0, lay.lane_centre_y_m(2) - 0.05, 4.0)
    t = frame_truth(fld, cam, pose)
    assert t.heading_err_deg == pytest.approx(-4.0)  # rows point to the vehicle's left
    assert t.xte_m == pytest.approx(0.05)  # the lane lies to the vehicle's right
    # Image: the lane centre leans left as it goes up (vehicle turned right).
    assert t.guidance.x_top < t.guidance.x_bottom


def test_deterministic_per_seed():
    a = [img for img, _ in synth_frames(2, "strong", seed=5)]
    b = [img for img, _ in synth_frames(2, "strong", seed=5)]
    c = [img for img, _ in synth_frames(2, "strong", seed=6)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_dataset_written_and_read_back(tmp_path):
    paths = list(synth_dataset(tmp_path, 3, "moderate", seed=2, width_px=320, height_px=240,
                               overlay=tmp_path / "overlay"))
    assert len(paths) == 3 and all(p.exists() for p in paths)
    assert (tmp_path / "index.json").exists()
    assert len(list((tmp_path / "overlay").glob("*.png"))) == 3
    items = dataset_items(tmp_path)
    assert len(items) == 3
    lab = read_label(tmp_path / "0000.json")
    assert lab.width == 320 and lab.condition == "moderate"
    assert lab.truth["xte_m"] is not None


def test_reads_real_dataset_format():
    from pathlib import Path

    root = Path(__file__).resolve().parents[3] / "shared" / "datasets" / "crdld-train"
    if not root.is_dir():
        pytest.skip("shared crdld-train not present")
    items = dataset_items(root)
    assert len(items) == 250
    assert all(p.exists() for p, _ in items[:5])


def test_bad_label_names_file(tmp_path):
    p = tmp_path / "x.json"
    p.write_text('{"image": "x.jpg", "width": 10}')
    with pytest.raises(ValueError, match=r"x\.json"):
        read_label(p)
