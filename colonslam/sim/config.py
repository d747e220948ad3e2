"""Every knob of the simulator in one dataclass tree, with the defaults of the ``demo`` profile.

Units: millimetres, seconds, degrees, pixels. Profiles (``profiles.py``) change only a few fields;
anything else can be overridden from a TOML table or ``--set sim.<group>.<field>=value``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from colonslam.config import above, at_least, one_of, ordered_range, within
from colonslam.errors import ConfigError
from colonslam.io.images import MAX_IMAGE_PIXELS, MIN_IMAGE_SIDE


@dataclass
class AnatomyConfig:
    # The layout of the eight segments (rectum ... cecum) is fixed; its total length is scaled to this.
    length_mm: float = 1400.0
    length_jitter: float = 0.06  # per-seed relative variation of the length (and the layout)
    fold_spacing_mm: tuple[float, float] = (18.0, 32.0)  # haustral fold spacing (uniform range)
    fold_width_mm: float = 3.2  # Gaussian half-width of a fold ridge
    triangular_lumen: float = 0.13  # 3-lobed radius modulation in the transverse colon
    ring_step_mm: float = 1.0  # mesh resolution along the centreline
    angular_steps: int = 192  # mesh vertices around the lumen
    num_polyps: int = 3
    num_diverticula: int = 5

    def __post_init__(self) -> None:
        above(self, length_mm=0, fold_width_mm=0, ring_step_mm=0)
        at_least(self, angular_steps=8, num_polyps=0, num_diverticula=0)
        within(self, length_jitter=(0.0, 0.5), triangular_lumen=(0.0, 0.9))
        ordered_range(self, "fold_spacing_mm", minimum=1e-3)


@dataclass
class AppearanceConfig:
    texel_mm: float = 0.12  # texture atlas resolution on the wall
    vessel_contrast: float = 0.8
    num_fluid_patches: int = 14  # fluid / stool / bubble patches along the colon (they move between passes)
    illumination_gain_range: tuple[float, float] = (0.75, 1.3)  # slow per-pass gain of the light source
    deformation_mm: float = 1.6  # std of the smooth radial wall displacement between passes
    insufflation: float = 0.06  # relative slow global change of the lumen radius
    mucosa_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)  # RGB factors on the mucosa's base colour

    def __post_init__(self) -> None:
        above(self, texel_mm=0)
        at_least(self, vessel_contrast=0.0, num_fluid_patches=0, deformation_mm=0.0)
        within(self, insufflation=(0.0, 0.5))
        ordered_range(self, "illumination_gain_range", minimum=1e-3)


@dataclass
class RenderConfig:
    width: int = 320
    height: int = 256
    fov_deg: float = 140.0  # across the image diagonal inside the optics (equidistant fisheye)
    octagon_cut: tuple[float, float] = (0.115, 0.185)  # corner cut as fractions of width, height (Olympus)
    border_grey: int = 16
    light_power: float = 1.0
    ambient: float = 0.02
    specular: float = 2.5
    shininess: float = 120.0
    bump: float = 0.4
    glint: float = 2.0  # strength of the small glints on the wet mucus film
    glint_bump: float = 3.0  # how rough that film is (more: more, smaller glints)
    vignetting: float = 1.6
    blur_sigma_px: float = 0.6
    noise_sigma: float = 1.8  # grey levels
    max_motion_blur_px: float = 6.0
    look_ahead_mm: float = 260.0  # mesh kept ahead of the camera (beyond it the lumen is dark anyway)
    look_behind_mm: float = 150.0  # a looping sigmoid shows wall far behind in arc length; a shorter cut leaves holes
    threads: int = 2  # frames (and texture strips) rendered in parallel threads; output does not depend on it

    def __post_init__(self) -> None:
        at_least(self, width=MIN_IMAGE_SIDE, height=MIN_IMAGE_SIDE, threads=1, light_power=0.0, ambient=0.0,
                 specular=0.0, bump=0.0, glint=0.0, glint_bump=0.0, vignetting=0.0, blur_sigma_px=0.0,
                 noise_sigma=0.0, max_motion_blur_px=0.0, look_behind_mm=0.0)
        above(self, shininess=0, look_ahead_mm=0)
        within(self, fov_deg=(1.0, 250.0), border_grey=(0, 255))
        if self.width * self.height > MAX_IMAGE_PIXELS:
            raise ConfigError(None, f"width x height must be at most {MAX_IMAGE_PIXELS} pixels (what the "
                                    f"sequence reader accepts), got {self.width}x{self.height}")
        ordered_range(self, "octagon_cut")
        if max(self.octagon_cut) >= 0.5:
            raise ConfigError(None, f"octagon_cut fractions must be below 0.5, got {self.octagon_cut}")


@dataclass
class TrajectoryConfig:
    fps: float = 25.0
    num_submaps: int = 35
    insertion_fraction: float = 0.22  # share of submaps tracked during the (fast) insertion
    submap_seconds: tuple[float, float] = (3.5, 6.5)
    insertion_speed_mm_s: tuple[float, float] = (25.0, 45.0)
    withdrawal_speed_mm_s: tuple[float, float] = (3.0, 7.0)
    withdrawal_gap_seconds: tuple[float, float] = (0.6, 3.0)
    local_revisit_probability: float = 0.35  # after a tracking loss, the scope was pushed back in
    local_revisit_mm: tuple[float, float] = (15.0, 45.0)
    long_term_revisits: int = 1  # re-insertions to a place inspected minutes before
    long_term_revisit_mm: tuple[float, float] = (180.0, 350.0)
    wall_look_probability: float = 0.25  # chance per submap of turning to inspect the wall
    explore_to_mm: float | None = None  # deepest point reached (None: the cecum)
    start_mm: float = 35.0

    def __post_init__(self) -> None:
        above(self, fps=0, explore_to_mm=0)
        at_least(self, num_submaps=1, long_term_revisits=0, start_mm=0.0)
        within(self, insertion_fraction=(0.0, 1.0), local_revisit_probability=(0.0, 1.0),
               wall_look_probability=(0.0, 1.0))
        ordered_range(self, "submap_seconds", "insertion_speed_mm_s", "withdrawal_speed_mm_s", minimum=1e-3)
        ordered_range(self, "withdrawal_gap_seconds", "local_revisit_mm", "long_term_revisit_mm")


@dataclass
class MultiMapConfig:
    """The simulated metric multi-map SLAM (``sim/multimap.py``); its TOML / ``--set`` table is ``slam``."""

    keyframes_per_submap: tuple[int, int] = (12, 18)
    min_keyframes: int = 6  # shorter surviving stretches do not initialise a map: dropped
    max_speed_mm_s: float = 60.0  # tracking is lost above these camera speeds
    max_angular_speed_deg_s: float = 120.0
    min_wall_distance_mm: float = 3.0
    scale_range: tuple[float, float] = (0.05, 5.0)  # monocular scale per submap (log-uniform)
    drift_rotation_deg: float = 0.15  # random-walk step per keyframe
    drift_translation: float = 0.004  # relative to the distance travelled per keyframe
    points_per_submap: int = 1500
    min_views: int = 3  # a point must be seen by this many keyframes of its submap
    point_noise: float = 0.01  # relative depth noise
    outlier_fraction: float = 0.02
    max_point_depth_mm: float = 70.0

    def __post_init__(self) -> None:
        ordered_range(self, "keyframes_per_submap", minimum=1)
        ordered_range(self, "scale_range", minimum=1e-6)
        at_least(self, min_keyframes=1, min_views=1, points_per_submap=0, min_wall_distance_mm=0.0,
                 drift_rotation_deg=0.0, drift_translation=0.0, point_noise=0.0)
        above(self, max_speed_mm_s=0, max_angular_speed_deg_s=0, max_point_depth_mm=0)
        within(self, outlier_fraction=(0.0, 1.0))


@dataclass
class GroundTruthConfig:
    cell_s_mm: float = 6.0  # surface cells: bins of arc length x angle, attached to the tissue
    cell_angle_bins: int = 16
    max_range_mm: float = 150.0  # wall farther than this is lost in the dark lumen
    min_pixels_per_cell: int = 16  # a keyframe observes a cell that covers this many of its pixels
    # Two submaps are covisible (the paper's pair labels: "observe the same location") when this
    # measure of their walls reaches place_threshold: "overlap" is |A n B| / min(|A|, |B|) (most of
    # the smaller one's wall is shared), "jaccard" |A n B| / |A u B| (the stricter earlier labels).
    place_measure: str = "overlap"
    place_threshold: float = 0.5
    keyframe_threshold: float = 0.1  # overlap coefficient at which two keyframes saw a common wall
    local_revisit_seconds: float = 60.0  # a revisit is "local" when the place was last seen this recently
    local_revisit_submaps: int = 3  # ... and at most this many submaps before
    write_depth: bool = False

    def __post_init__(self) -> None:
        above(self, cell_s_mm=0, max_range_mm=0)
        at_least(self, cell_angle_bins=1, min_pixels_per_cell=1, local_revisit_seconds=0.0, local_revisit_submaps=0)
        within(self, place_threshold=(0.0, 1.0), keyframe_threshold=(0.0, 1.0))
        one_of(self, place_measure=("overlap", "jaccard"))


@dataclass
class SimulationConfig:
    profile: str = "demo"
    anatomy: AnatomyConfig = field(default_factory=AnatomyConfig)
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    slam: MultiMapConfig = field(default_factory=MultiMapConfig)
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)
    sequences: list[int] = field(default_factory=lambda: [35])  # submaps per sequence (paper: five)

    def __post_init__(self) -> None:
        if not isinstance(self.sequences, list) or not self.sequences or not all(
                isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in self.sequences):
            raise ConfigError(None, f"sequences must be a non-empty list of submap counts >= 1, got {self.sequences}")
