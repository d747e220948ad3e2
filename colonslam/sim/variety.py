"""Per-seed variation of the simulator's settings: many different-looking colons from one profile.

A network trained on colons that all share one light, one lens, one mucosa colour and one
resolution learns those constants. ``varied_config(config, seed)`` draws, from the seed alone,
new values for the settings a real colonoscopy varies between patients and scopes: anatomy (length,
fold spacing and depth, lumen shape, landmarks), mucosa colour and vessel contrast, fluid, light
power, specularity and glints, vignetting, lens field of view, blur, noise, image resolution, and
the endoscopist's pace and revisits. Ranges are centred on the profile's defaults and stay within
what the simulator renders plausibly. The draw uses its own random stream, so the colon's own
random choices (trajectory, texture) still come from the seed exactly as without variation.
"""

from __future__ import annotations

import dataclasses
import zlib

import numpy as np

from colonslam.sim.config import SimulationConfig

RESOLUTIONS = ((256, 208), (288, 232), (320, 256), (352, 280), (384, 304))


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(b"variety")])


def varied_config(config: SimulationConfig, seed: int) -> SimulationConfig:
    """``config`` with appearance, optics, anatomy and pace drawn for ``seed`` (deterministic)."""
    rng = _rng(seed)
    u = lambda lo, hi: float(round(rng.uniform(lo, hi), 3))
    a, ap, r, t = config.anatomy, config.appearance, config.render, config.trajectory
    width, height = RESOLUTIONS[int(rng.integers(len(RESOLUTIONS)))]
    scale = width / r.width  # blur and motion blur are in pixels: keep them proportional to resolution
    spacing = u(15.0, 22.0)
    anatomy = dataclasses.replace(
        a, length_mm=u(0.9, 1.1) * a.length_mm, fold_spacing_mm=(spacing, spacing + u(10.0, 16.0)),
        fold_width_mm=u(2.4, 4.2), triangular_lumen=u(0.06, 0.2), num_polyps=int(rng.integers(1, 6)),
        num_diverticula=int(rng.integers(0, 9)))
    appearance = dataclasses.replace(
        ap, vessel_contrast=u(0.45, 1.15), num_fluid_patches=int(rng.integers(4, 26)),
        illumination_gain_range=(u(0.6, 0.85), u(1.1, 1.5)), deformation_mm=u(0.8, 2.6),
        insufflation=u(0.03, 0.1), mucosa_tint=(u(0.92, 1.06), u(0.85, 1.18), u(0.8, 1.3)))
    render = dataclasses.replace(
        r, width=width, height=height, fov_deg=u(120.0, 145.0), light_power=u(0.7, 1.45), ambient=u(0.01, 0.05),
        specular=u(1.2, 3.8), shininess=u(50.0, 220.0), bump=u(0.2, 0.7), glint=u(0.6, 3.2),
        vignetting=u(0.9, 2.3), blur_sigma_px=u(0.35, 1.3) * scale, noise_sigma=u(0.8, 3.2),
        max_motion_blur_px=u(3.0, 10.0) * scale)
    withdrawal = u(2.0, 4.0)
    trajectory = dataclasses.replace(
        t, withdrawal_speed_mm_s=(withdrawal, withdrawal + u(2.5, 5.0)),
        local_revisit_probability=u(0.2, 0.55), long_term_revisits=int(rng.integers(1, 3)),
        wall_look_probability=u(0.1, 0.4))
    return dataclasses.replace(config, anatomy=anatomy, appearance=appearance, render=render, trajectory=trajectory)
