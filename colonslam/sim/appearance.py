"""What changes on the wall from pass to pass: fluid, stool and bubbles that move, and the light's gain.

Fluid pools on the lowest wall (gravity, patient supine), bubbles float on the highest; both
drift slowly and oscillate along the colon, so a place seen at insertion and again at withdrawal
is partly covered differently. The light source's gain drifts over minutes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonslam.sim.anatomy import Centreline
from colonslam.sim.config import AppearanceConfig

FLUID_KINDS = ("clear", "stool", "bubbles")
_GRAVITY = np.array([0.0, -1.0, 0.0])  # supine patient: posterior is down


@dataclass
class FluidPatch:
    kind: str
    s: float
    theta: float
    length_mm: float
    width_mm: float
    drift_mm: float
    drift_period_s: float
    phase: float
    shape: tuple[float, float, float, float]  # edge wobble: two amplitudes, two phases


@dataclass
class AppearanceState:
    """Appearance at one instant: light gain and where each fluid patch is."""

    t: float
    gain: float
    patches: list[tuple[int, FluidPatch, float, float]]  # (id, patch, s now, theta now)


class Appearance:
    def __init__(self, centreline: Centreline, config: AppearanceConfig, rng: np.random.Generator,
                 s_range: tuple[float, float] | None = None):
        self.config = config
        lo, hi = s_range or (20.0, centreline.length - 10.0)
        self.patches: list[FluidPatch] = []
        for _ in range(config.num_fluid_patches):
            kind = FLUID_KINDS[int(rng.choice(3, p=[0.45, 0.3, 0.25]))]
            s = rng.uniform(lo, hi)
            tangent, n1, n2 = centreline.frame(s)
            down = np.arctan2(_GRAVITY @ n2, _GRAVITY @ n1)
            theta = (down + np.pi if kind == "bubbles" else down) + rng.normal(0, 0.35)
            size = rng.uniform(0.6, 1.6)
            self.patches.append(FluidPatch(kind=kind, s=s, theta=float(theta), length_mm=10.0 * size + rng.uniform(0, 8),
                                           width_mm=9.0 * size + rng.uniform(0, 6), drift_mm=rng.uniform(4, 15),
                                           drift_period_s=rng.uniform(60, 240), phase=rng.uniform(0, 2 * np.pi),
                                           shape=(rng.uniform(0.05, 0.18), rng.uniform(0.03, 0.1),
                                                  rng.uniform(0, 2 * np.pi), rng.uniform(0, 2 * np.pi))))
        self.gain_periods = rng.uniform(25.0, 150.0, 3)
        self.gain_phases = rng.uniform(0, 2 * np.pi, 3)

    def gain(self, t: float) -> float:
        lo, hi = self.config.illumination_gain_range
        x = np.mean(np.sin(2 * np.pi * t / self.gain_periods + self.gain_phases)) * 1.2
        u = 0.5 + 0.5 * np.clip(x, -1, 1)
        return float(np.exp(np.log(lo) + u * (np.log(hi) - np.log(lo))))

    def state(self, t: float) -> AppearanceState:
        now = []
        for i, p in enumerate(self.patches):
            wave = np.sin(2 * np.pi * t / p.drift_period_s + p.phase)
            now.append((i, p, p.s + p.drift_mm * wave, p.theta + 0.15 * wave))
        return AppearanceState(t=t, gain=self.gain(t), patches=now)


def _hash(a: np.ndarray, b: np.ndarray, salt: float) -> np.ndarray:
    x = np.sin(a * 12.9898 + b * 78.233 + salt * 37.719) * 43758.5453
    return x - np.floor(x)


def apply_fluids(state: AppearanceState, s: np.ndarray, theta: np.ndarray, albedo: np.ndarray,
                 gloss: np.ndarray, bump: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Cover the wall under each patch; returns albedo, gloss, bump and an extra sharp-specular weight."""
    fluid_spec = np.zeros(len(s), np.float32)
    if len(s) == 0:
        return albedo, gloss, bump, fluid_spec
    s_lo, s_hi = float(s.min()), float(s.max())
    for pid, p, ps, pt in state.patches:
        if ps + 2 * p.length_mm < s_lo or ps - 2 * p.length_mm > s_hi:
            continue
        near = np.flatnonzero(np.abs(s - ps) < 1.6 * p.length_mm)
        if len(near) == 0:
            continue
        ds = s[near] - ps
        da = ((theta[near] - pt + np.pi) % (2 * np.pi) - np.pi) * 22.0
        ang = np.arctan2(da / p.width_mm, ds / p.length_mm)
        d = np.hypot(ds / p.length_mm, da / p.width_mm)
        d = d * (1 + p.shape[0] * np.sin(3 * ang + p.shape[2]) + p.shape[1] * np.sin(7 * ang + p.shape[3]))
        cover = np.clip((1.0 - d) / (0.08 if p.kind == "clear" else 0.3), 0, 1)
        inside = cover > 0
        if not inside.any():
            continue
        near, cover, ds, da = near[inside], cover[inside], ds[inside], da[inside]
        c = cover[:, None]
        if p.kind == "clear":
            albedo[near] = albedo[near] * (1 - 0.15 * c) + 0.15 * c * np.array([0.9, 0.75, 0.55])
            bump[near] *= 1 - 0.85 * cover
            fluid_spec[near] += cover
            gloss[near] = np.maximum(gloss[near], cover)
        elif p.kind == "stool":
            tone = 0.8 + 0.2 * _hash(np.floor(ds / 0.8), np.floor(da / 0.8), pid)
            c = 0.9 * c * (0.6 + 0.4 * _hash(np.floor(ds / 2.5), np.floor(da / 2.5), pid + 0.1))[:, None]
            albedo[near] = albedo[near] * (1 - c) + c * (np.array([0.66, 0.42, 0.1], np.float32) * tone[:, None])
            bump[near] *= 1 - 0.5 * cover
            gloss[near] *= 1 - 0.3 * cover
        else:
            cell = 2.4
            i, j = np.floor(ds / cell), np.floor(da / cell)
            exists = _hash(i, j, pid + 0.5) < 0.75
            r = cell * (0.15 + 0.25 * _hash(i, j, pid + 0.25))
            cx = (i + 0.5 + (0.5 - r / cell) * (2 * _hash(i, j, pid + 0.75) - 1)) * cell
            cy = (j + 0.5 + (0.5 - r / cell) * (2 * _hash(j, i, pid + 0.33) - 1)) * cell
            dist = np.hypot(ds - cx, da - cy)
            rim = np.exp(-((dist - r) / 0.12) ** 2) * exists * cover
            body = (dist < r) * exists * cover
            albedo[near] = albedo[near] * (1 - 0.25 * body[:, None]) + 0.25 * body[:, None] * np.array([0.95, 0.85, 0.8])
            albedo[near] += 0.5 * rim[:, None] * (1 - albedo[near])
            fluid_spec[near] += 2.0 * rim + 0.3 * body
            bump[near] *= 1 - 0.6 * body
    return albedo, gloss, bump, fluid_spec
