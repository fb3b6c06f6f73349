"""Fixtures shared by the test modules (none is imported from another test module)."""

import cv2
import numpy as np
import pytest

from paddypilot.sim.field import FieldLayout, generate_field
from paddypilot.sim.levels import appearance_for
from paddypilot.sim.render import FieldPose, render_frame
from paddypilot.sim.world import synthetic_camera


def pytest_collection_modifyitems(items):
    """A test on a companion wired to a loopback autopilot (the ``rig`` fixture) is an
    integration test, wherever it lives."""
    for item in items:
        if "rig" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.integration)


@pytest.fixture(scope="session")
def frames(tmp_path_factory):
    """A folder of lane frames and a folder of bare water, rendered once per test run."""
    root = tmp_path_factory.mktemp("frames")
    cam = synthetic_camera()
    lay = FieldLayout(n_rows=9, row_length_m=6.0, headland_m=4.0)
    fld = generate_field(lay, appearance_for("weak"), 1)
    (root / "rows").mkdir()
    (root / "water").mkdir()
    for i in range(6):
        pose = FieldPose(1.0 + 0.1 * i, lay.lane_centre_y_m(4) + 0.04, 2.0)
        cv2.imwrite(str(root / "rows" / f"{i}.jpg"),
                    render_frame(fld, cam, pose, np.random.default_rng(i)))
        cv2.imwrite(str(root / "water" / f"{i}.jpg"),
                    render_frame(fld, cam, FieldPose(7.0, 0.0, 0.0), np.random.default_rng(i)))
    return root
