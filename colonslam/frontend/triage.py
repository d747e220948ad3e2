"""Frame triage: cheap image measures that say a frame cannot be tracked, and why.

Colonoscopy video is full of frames no tracker can use: motion blur, over- or under-exposure,
the tip touching the wall (a flat red frame), water and bubbles on the lens, or nothing but the
dark lumen. Rejecting them before feature extraction saves most of the cost of a bad stretch and
gives the user counts per reason. Every measure runs on a ~160-pixel copy inside the optics'
field of view, in a few milliseconds.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from colonslam.features.local import resize_long_side
from colonslam.features.masks import MaskConfig, border_mask, lumen_mask
from colonslam.frontend.config import TriageConfig

LATE = "late"  # not an image measure: a live run (colonslam live) fell behind the video and skipped the frame
REASONS = ("under_exposed", "over_exposed", "lens_contact", "bubbles", "motion_blur", "lumen_only", LATE)


@dataclass
class Measures:
    brightness: float  # mean grey level in the field of view
    saturated: float  # fraction of clipped pixels
    detail: float  # mid-frequency energy per grey level (what blur removes)
    redness: float  # mean red / mean green
    specular: float  # fraction of bright, colourless pixels
    lumen: float  # fraction of the field of view that is dark lumen
    texture: float  # fraction of the field of view usable for keypoints

    def to_dict(self) -> dict:
        return {k: round(float(v), 4) for k, v in asdict(self).items()}


def field_of_view(samples: list[np.ndarray], size: int, mask_config: MaskConfig | None = None) -> np.ndarray:
    """The optics' field of view at analysis size: pixels inside the border in most sampled frames.

    One dark or flat frame has no visible border; the majority over frames spread through the
    video finds it anyway.
    """
    mask_config = mask_config or MaskConfig()
    masks = [border_mask(resize_long_side(s, size), mask_config) for s in samples]
    votes = np.mean(masks, axis=0)
    fov = votes >= 0.5
    if fov.mean() < 0.05:  # nothing bright anywhere: use the whole frame
        fov = np.ones_like(fov)
    return fov


def detail(grey: np.ndarray, mask: np.ndarray) -> float:
    """Energy of a fine band (between Gaussian blurs of 0.7 and 2 px at analysis size) per grey level.

    Blur, defocus and a film of water remove exactly this band; dividing by the brightness makes
    it indifferent to the light's gain. Absolute values depend on the tissue, so triage compares
    each frame with the same video's typical frame (``Triage.reference``).
    """
    g = grey.astype(np.float32)
    fine = cv2.GaussianBlur(g, (0, 0), 0.7)  # above sensor noise
    coarse = cv2.GaussianBlur(g, (0, 0), 2.0)
    inside = mask if mask.any() else np.ones_like(mask)
    return float(np.abs(fine - coarse)[inside].mean() / (g[inside].mean() + 1.0))


def measure(rgb: np.ndarray, fov: np.ndarray, config: TriageConfig) -> Measures:
    small = resize_long_side(rgb, config.analysis_size)
    if small.shape[:2] != fov.shape:
        small = cv2.resize(small, (fov.shape[1], fov.shape[0]), interpolation=cv2.INTER_AREA)
    grey = cv2.cvtColor(small, cv2.COLOR_RGB2GRAY)
    inside = grey[fov]
    n = max(len(inside), 1)
    hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
    bright = (hsv[..., 2] >= 230) & (hsv[..., 1] <= 70)
    mean_rgb = small[fov].reshape(-1, 3).mean(axis=0) if len(inside) else np.zeros(3)
    lumen = lumen_mask(small) & fov
    # highlights and bubble rims are sharp whatever the tissue behind them: judge sharpness without them
    glare = cv2.dilate(bright.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    tissue = fov & ~glare
    return Measures(brightness=float(inside.mean()) if len(inside) else 0.0,
                    saturated=float((hsv[..., 2][fov] >= 250).sum() / n),
                    detail=detail(grey, tissue if tissue.sum() > 0.1 * n else fov),
                    redness=float(mean_rgb[0] / max(mean_rgb[1], 1.0)),
                    specular=float(bright[fov].sum() / n),
                    lumen=float(lumen.sum() / n),
                    texture=float(((grey > config.dark_level) & fov & ~lumen).sum() / n))


def classify(m: Measures, config: TriageConfig, reference_detail: float) -> str | None:
    """The reason a frame cannot be tracked, or None. The first matching reason wins.

    ``reference_detail`` is the detail of this video's sharp frames: blur is judged relative to it.
    """
    sharpness = m.detail / max(reference_detail, 1e-6)
    if m.brightness < config.min_brightness:
        return "under_exposed"
    if m.saturated > config.max_saturated:
        return "over_exposed"
    if sharpness < config.contact_sharpness and m.redness > config.contact_redness:
        return "lens_contact"
    if m.specular > config.max_specular and sharpness < config.bubble_sharpness:
        return "bubbles"
    if sharpness < config.min_sharpness:
        return "motion_blur"
    if m.lumen > config.max_lumen or m.texture < config.min_texture:
        return "lumen_only"
    return None


def reference_detail(samples: list[Measures], config: TriageConfig) -> float:
    """The detail of a typical sharp frame of this video: an upper quantile over well-exposed samples."""
    values = [m.detail for m in samples if config.min_brightness <= m.brightness and m.saturated <= config.max_saturated]
    return float(np.quantile(values, config.reference_quantile)) if values else 0.0


class Triage:
    """Classifies frames of one video (its field of view found once) and counts the reasons."""

    def __init__(self, config: TriageConfig, samples: list[np.ndarray]):
        """``samples``: frames spread over the video, for its field of view and its typical sharpness."""
        self.config = config
        self.fov = field_of_view(samples, config.analysis_size)
        self.reference = reference_detail([measure(s, self.fov, config) for s in samples], config)
        self.counts: dict[str, int] = {reason: 0 for reason in REASONS}
        self.usable = 0

    def __call__(self, rgb: np.ndarray) -> tuple[str | None, Measures]:
        """Why the frame cannot be tracked (None: usable) and its measures; counts nothing (see ``count``)."""
        m = measure(rgb, self.fov, self.config)
        return classify(m, self.config, self.reference), m

    def count(self, reason: str | None) -> None:
        if reason is None:
            self.usable += 1
        else:
            self.counts[reason] += 1
