"""The detector's parameters (:class:`DetectorConfig`), with the paper's values as
defaults; the ``[detector]`` table of paddypilot.toml."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from paddypilot.vision.indices import INDICES

Method = Literal["auto", "otsu3", "otsu2"]
METHODS = ("auto", "otsu3", "otsu2")
Clustering = Literal["pencil", "paper"]
CLUSTERINGS = ("pencil", "paper")


@dataclass(frozen=True)
class DetectorConfig:
    """Detector parameters, with the paper's values as defaults.

    Pixel sizes are given for a ``reference_height_px`` = 480 image (the paper's
    640x480) and scale with the image height (areas with its square), so the same
    configuration works at any resolution.

    Attributes
    ----------
    method : {"auto", "otsu3", "otsu2"}
        Threshold: treble-classification Otsu (the paper's method), typical Otsu (the
        paper's "traditional method"), or a per-frame choice between them (see
        :func:`choose_classes`).
    index : {"exg", "ndi", "cive", "veg"}
        Grey-level transform (paper 2.1.1; ExG is the one the paper uses).
    crop_min_exg : float
        Floor of the crop threshold, in ExG units: a pixel greener than this is needed
        to be crop whatever Otsu says, so a frame without plants (bare water, the
        headland) has no crop pixels instead of thresholded noise.
    min_eta : float
        Least class separability (Eq. 16) for any crop class at all.
    auto_min_middle_exg, auto_min_middle_prob, auto_min_top_exg : float
        The ``auto`` rule: use three classes only when the middle class is a green
        distractor (its mean ExG at least ``auto_min_middle_exg``, and at least
        ``auto_min_middle_prob`` of the pixels) and the top class is clearly greener
        (mean ExG at least ``auto_min_top_exg``).
    island_min_area_px : int
        Island filter (paper 2.1.3): drop 8-connected components below this area.
    strip_height_px : int
        Strip height h (paper: 20 at 480 rows, i.e. 24 strips).
    strip_mu : float
        Coefficient mu of T(k) = mu * h * e^(k/100) (Eq. 22).
    cluster_alpha : float
        alpha of horizontal clustering (paper: 0.8).
    split_width_frac : float
        Second horizontal pass for clusters at least this fraction of W wide.
    clustering : {"pencil", "paper"}
        How feature points become rows. ``paper``: the double-dimensional clustering
        of section 2.3 (``vision.clustering``), horizontal then vertical. ``pencil``:
        horizontal clustering as in the paper, then all points vote for one vanishing
        point and the rows are the peaks of the pencil of lines through it
        (``vision.pencil``, beyond the paper), which copes with sparse plants and the
        crowded far field where vertical chains break.
    tp_frac, tl_frac : float
        T_p and T_l as fractions of the local row spacing (``vision.clustering``).
    pencil_window_frac, pencil_separation_frac : float
        Row membership window (half width) and least separation of two rows, as
        fractions of the row spacing (``vision.pencil.pencil_clusters``): a row's
        plants spread about +-0.2 of the spacing about its line, a weed midway between
        rows lies 0.5 away, and two peaks closer than 0.6 are one row seen twice.
    pencil_min_strips : int
        A pencil row needs points in this many strips. Fewer than the paper's 6 points
        of a vertical chain, because the vanishing point already fixes most of a
        row's line: on the synthetic sets and crdld-train, 5 keeps sparse young rows
        at no loss of precision (6 loses about 5 % of the real rows, 4 admits weeds).
    lone_row_min_strips : int
        A row that no other row of its pencil confirms (the others too sparse for
        ``pencil_min_strips``: tiny seedlings, a shadow over the neighbours) is still
        given, on its own least-squares line, when its points lie in this many strips,
        twice what a pencil row needs; 0: never. A lone row has no lane of its own: the
        lane beside it is inferred at the crop lattice's spacing.
    min_row_points : int
        Clusters with fewer points are dropped (paper: 6).
    outlier_frac : float
        Row refit without points farther than this fraction of the local row spacing
        from the first fit (:func:`vision.rows.fit_row`).
    pencil_weight_power : float
        The pencil's least squares weights each point by ``g^-p``, g the image scale at
        its row over the reference row's (``vision.pencil.fit_pencil``): near the
        camera a plant spans more pixels and its points scatter further. 0 (the
        default) is the paper's unweighted fit. p = 1 lowers theta and d-bar on all five
        evaluation sets (crdld-train d-bar 9.46 -> 8.88 px, crdld-v2-test 11.90 ->
        10.82 px; guidance ok 0.936 -> 0.924 and 0.825 -> 0.829), but moves
        ``calibrate --from-footage``'s row spacing on a 15 deg forward camera from
        +4.5 % to +5.1 % (0.5: +5.5 %), past its 5 % target: see docs/detector.md.
    vanishing_tolerance_deg : float
        Drop rows that miss the vanishing point most rows share by more than this
        (``vision.vanishing``, beyond the paper); 0 turns the check off.
    vanishing_refine : bool
        Cluster a second time with the vanishing point of the first pass as a prior
        for the direction of young clusters (``vision.clustering``), which lets sparse,
        steep rows chain up.
    guidance_max_gap_ratio : float
        See :func:`vision.rows.central_line`.
    infer_missing_rows : bool
        Find the lane also across a row the detector missed (beyond the paper; see
        :func:`vision.rows.infer_missing_rows`).
    vp_full_search_frames : int
        In a sequence (``detect(frame, previous=...)``) the pencil's vanishing point is
        searched near the previous frame's, a quarter of the full search's work, and in
        full at least once in this many frames, whenever the tracked VP moved beyond
        its search grid, and whenever it gave fewer than two rows or two fewer than
        the previous frame; 1 searches every frame in full.
    vp_orientation_prior : bool
        Find the pencil's vanishing point first from the orientation of the green
        (``vision.orientation``: the structure tensor of the grey index on cells
        ``W / orientation_cells_across`` wide), then refine it on the feature points;
        False: the points' own full search, as before (it has false maxima on real
        fields, where the crowded far field bunches under a VP far above the image).
    orientation_cells_across : int
        Cells across the image for the orientation cue (64: 10 px at 640).
    lowest_vp_frac : float
        The lowest a vanishing point may lie, as a fraction of the image height from the
        top, in the searches about a prior or tracked VP: a forward camera that sees the
        horizon has its VP inside the image, with sky, trees and the far headland
        above it, which then do not vote (``vision.pencil.find_vanishing_point``).
    vp_band_clamp : float
        With a camera model the rows' VP lies in a band about the horizon
        (``detect(..., vp_band_px=...)``). When no search finds a VP inside it, a
        pencil whose VP lies outside by no more than this many band heights is fitted
        again with its VP on the band's nearer edge (the best pencil the band allows)
        rather than refused: rows whose end is in view span a few strips, and their free
        VP scatters a few degrees (PX4's rover, camera 60 deg down, from 1.2 m before
        the rows' end: the free VP 20-30 px outside a band 400 px high; refused, every
        row is lost for 9 frames running and the lane coasts blind past its end). A VP
        further off (a tree line's lines at 45 deg) is refused as before; 0 refuses
        every VP outside the band.
    pencil_regroup_rounds : int
        Times the rows are grouped again at the jointly fitted VP (more precise than the
        searched one) and the pencil refitted; a regrouping is kept only when it finds a
        finer lattice (``REGROUP_MAX_SPACING_RATIO``): under a VP a few pixels off, a
        low camera's strong perspective smears every other row and the lattice comes
        out at twice the spacing.
    work_width_px : int
        Frames wider than this are detected on a copy resized to it, the aspect kept
        (the paper downsampled its 1280x960 frames to 640x480), and the rows come back
        in the frame's own pixels; 0 works at whatever size the camera delivers. The
        strips, islands and cells scale with the working size, so a 1280x720 camera
        costs what a 640x360 one does.
    reference_height_px : int
        The image height (px) at which the pixel sizes above hold; other heights scale
        them (areas with the square).
    keep_debug : bool
        Keep intermediate images and points in the result (for overlays).
    """

    method: Method = "auto"
    index: str = "exg"
    crop_min_exg: float = 0.05
    min_eta: float = 0.5
    auto_min_middle_exg: float = 0.14
    auto_min_middle_prob: float = 0.05
    auto_min_top_exg: float = 0.25
    island_min_area_px: int = 30
    strip_height_px: int = 20
    strip_mu: float = 0.3
    cluster_alpha: float = 0.8
    split_width_frac: float = 0.1
    clustering: Clustering = "pencil"
    pencil_window_frac: float = 0.2
    pencil_separation_frac: float = 0.6
    pencil_min_strips: int = 5
    lone_row_min_strips: int = 10
    tp_frac: float = 0.35
    tl_frac: float = 0.25
    min_row_points: int = 6
    outlier_frac: float = 0.15
    pencil_weight_power: float = 0.0
    vanishing_tolerance_deg: float = 3.0
    vanishing_refine: bool = True
    guidance_max_gap_ratio: float = 1.6
    infer_missing_rows: bool = True
    vp_full_search_frames: int = 10
    work_width_px: int = 640
    vp_orientation_prior: bool = True
    orientation_cells_across: int = 64
    lowest_vp_frac: float = 0.4
    vp_band_clamp: float = 1.0
    pencil_regroup_rounds: int = 1
    reference_height_px: int = 480
    keep_debug: bool = False

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.clustering not in CLUSTERINGS:
            raise ValueError(f"clustering must be one of {CLUSTERINGS}, got "
                             f"{self.clustering!r}")
        if self.index not in INDICES:
            raise ValueError(f"index must be one of {INDICES}, got {self.index!r}")
        for name in ("strip_height_px", "min_row_points", "reference_height_px",
                     "pencil_min_strips", "vp_full_search_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("cluster_alpha", "tp_frac", "tl_frac", "strip_mu", "pencil_window_frac",
                     "pencil_separation_frac"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.pencil_weight_power <= 4.0:
            raise ValueError(f"pencil_weight_power must be in [0, 4] (0: unweighted), got "
                             f"{self.pencil_weight_power}")
        if self.lone_row_min_strips < 0:
            raise ValueError(f"lone_row_min_strips must be >= 0 (0: never), got "
                             f"{self.lone_row_min_strips}")
        if self.work_width_px < 0:
            raise ValueError(f"work_width_px must be >= 0 (0: the frame's own width), got "
                             f"{self.work_width_px}")
        if not 0.0 <= self.crop_min_exg < 1.0:
            raise ValueError(f"crop_min_exg must be in [0, 1), got {self.crop_min_exg}")

    def scaled_px(self, height_px: int) -> tuple[int, int]:
        """(strip height, island area) for an image ``height_px`` rows tall."""
        s = height_px / self.reference_height_px
        return max(1, round(self.strip_height_px * s)), max(1, round(self.island_min_area_px
                                                                     * s * s))
