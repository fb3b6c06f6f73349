"""The project's label format: one JSON per image, read by every dataset tool.

::

    {"image": "0001.jpg", "width": W, "height": H, "condition": "strong",
     "rows": [{"x_top": .., "y_top": .., "x_bottom": .., "y_bottom": ..}, ...],
     "rows_partial": [...],              # optional: rows seen over < half the height
     "guidance": {...} or null,          # optional: the true central guidance line
     "truth": {"heading_err_deg": .., "xte_m": ..},   # optional (synthetic sets)
     "camera": {...}}                    # optional

Each row is the straight line through (x_top, y_top) and (x_bottom, y_bottom) in pixels,
``y_bottom = H - 1``, ``y_top`` = the row's highest visible point; rows sorted by
``x_bottom``. ``../shared/datasets/crdld-train`` (real frames) uses the same format.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

LINE_KEYS = ("x_top", "y_top", "x_bottom", "y_bottom")


@dataclass(frozen=True)
class ImageLine:
    """Image line through (x_top, y_top) and (x_bottom, y_bottom), pixels."""

    x_top: float
    y_top: float
    x_bottom: float
    y_bottom: float

    def x_at(self, y: float | np.ndarray) -> float | np.ndarray:
        """x of the line at image row(s) ``y``."""
        t = (np.asarray(y, float) - self.y_top) / (self.y_bottom - self.y_top)
        return self.x_top + t * (self.x_bottom - self.x_top)

    def as_dict(self) -> dict[str, float]:
        return {k: round(float(getattr(self, k)), 3) for k in LINE_KEYS}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ImageLine:
        try:
            line = cls(*(float(d[k]) for k in LINE_KEYS))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"a row needs numeric {', '.join(LINE_KEYS)}; got {d!r}") from e
        if line.y_top == line.y_bottom:
            raise ValueError(f"a row line needs y_top != y_bottom; got {d!r}")
        return line


@dataclass(frozen=True)
class Label:
    image: str
    width: int
    height: int
    condition: str
    rows: list[ImageLine]
    rows_partial: list[ImageLine] = field(default_factory=list)
    guidance: ImageLine | None = None
    truth: dict[str, Any] = field(default_factory=dict)
    camera: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "image": self.image, "width": self.width, "height": self.height,
            "condition": self.condition, "rows": [r.as_dict() for r in self.rows],
            "rows_partial": [r.as_dict() for r in self.rows_partial],
            "guidance": self.guidance.as_dict() if self.guidance else None,
        }
        if self.truth:
            d["truth"] = self.truth
        if self.camera:
            d["camera"] = self.camera
        return d


def read_label(path: str | Path) -> Label:
    """Parse one label file; raises ValueError naming the file on a malformed label."""
    path = Path(path)
    try:
        d = json.loads(path.read_text())
        g = d.get("guidance")
        return Label(
            image=str(d["image"]), width=int(d["width"]), height=int(d["height"]),
            condition=str(d.get("condition", "unknown")),
            rows=[ImageLine.from_dict(r) for r in d["rows"]],
            rows_partial=[ImageLine.from_dict(r) for r in d.get("rows_partial", [])],
            guidance=ImageLine.from_dict(g) if g else None,
            truth=dict(d.get("truth") or {}), camera=dict(d.get("camera") or {}),
        )
    except (OSError, json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: not a valid label file ({e})") from e


def write_label(path: str | Path, label: Label) -> None:
    Path(path).write_text(json.dumps(label.to_json(), indent=1))


def dataset_items(root: str | Path) -> list[tuple[Path, Label]]:
    """Every (image path, label) of a labelled folder, in name order.

    A label is any ``*.json`` beside its image other than ``index.json``."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root}: not a directory")
    items = []
    for p in sorted(root.glob("*.json")):
        if p.name == "index.json":
            continue
        lab = read_label(p)
        items.append((root / lab.image, lab))
    if not items:
        raise ValueError(f"{root}: no label files (*.json) found")
    return items
