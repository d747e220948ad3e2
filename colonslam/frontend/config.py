"""Every knob of the video front end, with defaults that keep up with 25 fps video on a 2-core CPU.

The paper-faithful / high-quality settings are one switch away (``FrontendConfig.quality()``):
every frame, 1024 keypoints at a 640-pixel long side.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

from colonslam.config import at_least, one_of, within


@dataclass
class SourceConfig:
    stride: int | None = None  # process every n-th frame; None: the stride that comes closest to process_fps
    process_fps: float = 12.5  # frames per second of video processed by default (25 fps video: every 2nd)
    fps: float | None = None  # frame rate of a frame folder (default 25), or override a video's
    max_frames: int | None = None  # stop after this many input frames (previews, benchmarks)
    fov_frames: int = 24  # frames sampled to find the optics' field of view

    def __post_init__(self) -> None:
        at_least(self, stride=1, process_fps=0.1, fps=1e-6, max_frames=1, fov_frames=1)


@dataclass
class TriageConfig:
    """Cheap image measures that reject untrackable frames; all on a small grey/colour copy."""

    analysis_size: int = 160  # long side of the copy the measures run on
    dark_level: int = 30  # grey level below which a pixel is dark
    min_brightness: float = 28.0  # mean grey level inside the field of view
    max_saturated: float = 0.35  # fraction of clipped pixels (over exposure)
    min_sharpness: float = 0.55  # detail relative to the video's sharp frames, below it: motion blur
    contact_sharpness: float = 0.2  # a nearly flat frame ...
    contact_redness: float = 1.5  # ... dominated by red (mean red / mean green): the tip touches the wall
    max_specular: float = 0.06  # fraction of bright colourless pixels: water, bubbles on the lens
    bubble_sharpness: float = 0.5  # ... on tissue that is soft behind them (a film of water on the lens)
    reference_quantile: float = 0.9  # the video's sharp frames: this quantile of the sampled frames' detail
    max_lumen: float = 0.75  # fraction of the field of view that is dark lumen
    min_texture: float = 0.12  # fraction of the field of view where keypoints may be found

    def __post_init__(self) -> None:
        at_least(self, analysis_size=32, min_sharpness=0, contact_sharpness=0, bubble_sharpness=0)
        within(self, max_saturated=(0, 1), max_specular=(0, 1), max_lumen=(0, 1), min_texture=(0, 1),
               reference_quantile=(0, 1))


@dataclass
class OverlayConfig:
    """Finding a capture card's burnt-in text and boxes (``overlay.py``); sizes at a 384-pixel long side."""

    enabled: bool = True
    stroke_px: int = 3  # opening radius: strokes thinner than about twice this are overlay, not the view
    min_blob: float = 0.1  # bright blobs at least this share of the largest belong to the view
    margin_px: int = 3  # the view's hull is widened by this much: its rim is never blanked
    min_outside: float = 0.001  # share of the frame steady and bright outside the view for an overlay
    static_range: int = 32  # grey levels: a pixel spanning fewer across the samples is steady (compression
    # noise on the letters' edges spans about 20; tissue moves, highlights move with the light)
    static_white: int = 180  # overlay over the view: steady, at least this bright ...
    static_grey: int = 40  # ... and this colourless (max - min of R, G, B)
    min_samples: int = 6  # fewer samples cannot tell steady from slow

    def __post_init__(self) -> None:
        at_least(self, stroke_px=1, margin_px=0, static_range=1, min_samples=2)
        within(self, min_blob=(0, 1), min_outside=(0, 1))


@dataclass
class TrackingConfig:
    matcher: str = "xfeat+lighterglue"  # or aliked+lightglue (slower, for the paper's features)
    max_keypoints: int = 512
    resize: int | None = 320  # long side features are extracted at (None: native)
    detection_threshold: float = 0.01
    min_matches: int = 40  # LightGlue matches needed to track a frame
    min_inliers: int = 30  # ... and inliers of the essential matrix (MAGSAC)
    ransac_threshold_px: float = 1.5  # inlier threshold, pixels at the extraction resolution
    ransac_confidence: float = 0.999
    lost_after_s: float = 0.3  # untracked for longer than this: the submap ends (tracking lost)
    min_lost_frames: int = 2  # ... and for at least this many processed frames
    keyframe_overlap: float = 0.55  # new keyframe when inliers drop below this share of the keyframe's best
    keyframe_parallax: float = 0.06  # ... or the median flow exceeds this fraction of the image diagonal
    keyframe_max_interval_s: float = 0.5  # ... or this long passed since the last keyframe
    keyframe_min_interval_s: float = 0.2
    min_keyframes: int = 4  # shorter tracked runs never initialise a submap (reported, not written)
    min_submap_s: float = 0.7  # a multi-map SLAM initialises a map from about this much tracked video
    max_keyframes: int = 32  # a very long stretch is split so each submap stays local (~10-20 keyframes)

    def __post_init__(self) -> None:
        from colonslam.features.matching import MATCHERS

        one_of(self, matcher=MATCHERS)
        at_least(self, max_keypoints=16, resize=32, min_matches=8, min_inliers=8, ransac_threshold_px=1e-3,
                 lost_after_s=0, min_lost_frames=1, keyframe_min_interval_s=0, min_keyframes=2, min_submap_s=0)
        within(self, keyframe_overlap=(0, 1), ransac_confidence=(0.5, 1 - 1e-9))
        at_least(self, max_keyframes=self.min_keyframes)


@dataclass
class ReconstructionConfig:
    window: int = 3  # each keyframe is matched with this many following keyframes
    min_inliers: int = 20  # pairs with fewer verified matches are not given to the mapper
    init_min_inliers: int = 40
    init_min_tri_angle_deg: float = 3.0  # endoscope baselines are short: small triangulation angles
    init_max_forward_motion: float = 1.0  # COLMAP avoids forward-moving initial pairs; an endoscope always moves so
    # Points of smaller angles and larger residuals are the least accurate, but 2 deg / 2 px left two of
    # seven submaps of a real clip (guessed camera) unposed; 1 deg / 3 px poses all seven (docs/frontend.md).
    min_tri_angle_deg: float = 1.0
    max_reprojection_px: float = 3.0
    min_track_length: int = 3  # points seen by at least this many keyframes (2-view points are the noisiest)
    refine_focal: bool = False  # refine the focal length in bundle adjustment (a guessed camera)
    min_registered: float = 0.6  # a submap is posed only when this share of its keyframes registers
    threads: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        at_least(self, window=1, min_inliers=8, init_min_inliers=8, init_min_tri_angle_deg=0, min_tri_angle_deg=0,
                 max_reprojection_px=0.1, min_track_length=2, threads=1)
        within(self, min_registered=(0, 1), init_max_forward_motion=(0, 1))


@dataclass
class FrontendConfig:
    source: SourceConfig = field(default_factory=SourceConfig)
    triage: TriageConfig = field(default_factory=TriageConfig)
    overlay: OverlayConfig = field(default_factory=OverlayConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    reconstruction: ReconstructionConfig = field(default_factory=ReconstructionConfig)
    default_fov_deg: float = 140.0  # field of view (diagonal) assumed without --camera: a fisheye guess
    image_format: Literal["png", "jpg"] = "png"  # keyframe images written into the sequence
    device: str | None = None  # torch device (None: cuda when available, else cpu)

    def __post_init__(self) -> None:
        within(self, default_fov_deg=(10, 200))
        one_of(self, image_format=("png", "jpg"))

    @staticmethod
    def quality() -> FrontendConfig:
        """Every frame, more keypoints at a higher resolution: slower than real time on a CPU."""
        config = FrontendConfig()
        return dataclasses.replace(
            config, source=dataclasses.replace(config.source, stride=1, process_fps=1000.0),
            tracking=dataclasses.replace(config.tracking, max_keypoints=1024, resize=640))
