"""The mucosa as a texture atlas over the wall's surface parameters (rows = s, columns = theta).

Texture lives on the wall, not on the image: the same material point looks the same from every
pose, so local features can match nearby views, while the statistics (colour, vessel density,
vessel widths) are the same everywhere, so places are hard to tell apart by texture alone.
Vessel networks are zero-crossings of band-limited noise at three scales, drawn with a width
in texels that does not depend on the noise's slope. The atlas is built lazily in strips along
the colon, each strip a pure function of the seed and its position: generation order never
changes a texel. Mip levels keep distant wall from aliasing into flicker.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from colonslam.sim.anatomy import Landmark
from colonslam.sim.config import AppearanceConfig

STRIP_ROWS = 1024
LEVELS = 4
_MUCOSA = np.array([0.86, 0.25, 0.145])
_PALE = np.array([0.93, 0.44, 0.32])


class _NoiseLayer:
    """White noise on a coarse grid (cell = ``k`` texels), smoothed, upsampled on demand."""

    def __init__(self, rng: np.random.Generator, rows: int, cols: int, k: int, channels: int = 1):
        grid_rows = rows // k + 8
        self.k = k
        grid = rng.standard_normal((grid_rows, cols // k, channels)).astype(np.float32)
        grid = np.concatenate([grid[:, -3:], grid, grid[:, :3]], axis=1)  # wrap around the lumen
        for c in range(channels):
            grid[..., c] = cv2.GaussianBlur(grid[..., c], (0, 0), 0.85, borderType=cv2.BORDER_REFLECT)
        grid[:, :3], grid[:, -3:] = grid[:, -6:-3], grid[:, 3:6]
        self.grid = grid / grid[:, 3:-3].std()

    def strip(self, r0: int, r1: int, margin: int = 0) -> np.ndarray:
        """Texel rows [r0 - margin, r1 + margin), columns [-margin, cols + margin)."""
        k = self.k
        lo, hi = r0 - margin + 4 * k, r1 + margin + 4 * k  # the grid starts 4 cells before s = 0
        g0 = max(lo // k - 2, 0)
        g1 = min(hi // k + 3, self.grid.shape[0])
        up = cv2.resize(self.grid[g0:g1], None, fx=k, fy=k, interpolation=cv2.INTER_CUBIC)
        if up.ndim == 2:
            up = up[..., None]
        rows = up[lo - g0 * k: hi - g0 * k]
        cols = self.grid.shape[1] - 6
        return rows[:, 3 * k - margin: 3 * k + cols * k + margin]


def _lines(noise: np.ndarray, width: np.ndarray | float) -> np.ndarray:
    """Soft lines of about ``width`` texels along the zero-crossings of ``noise`` (with 1-texel margin)."""
    gy, gx = np.gradient(noise)
    slope = np.sqrt(gx * gx + gy * gy) + 1e-4
    d = np.abs(noise) / slope
    return np.exp(-(d / width) ** 2)[1:-1, 1:-1]


class TextureAtlas:
    def __init__(self, length_mm: float, config: AppearanceConfig, rng: np.random.Generator,
                 landmarks: list[Landmark] = (), reference_radius_mm: float = 22.0):
        self.texel = config.texel_mm
        self.cols = int(round(2 * math.pi * reference_radius_mm / self.texel / 64)) * 64
        self.rows = int(math.ceil((length_mm + 10.0) / self.texel / STRIP_ROWS)) * STRIP_ROWS
        self.config = config
        self.landmarks = list(landmarks)
        seeds = rng.integers(0, 2 ** 63, 16)
        mk = lambda i, k, ch=1: _NoiseLayer(np.random.default_rng(seeds[i]), self.rows, self.cols, k, ch)
        self.tone = mk(0, 64, 3)
        self.patches = mk(1, 32, 2)
        self.vessel_large = (mk(2, 32), mk(3, 32))
        self.vessel_mid = (mk(4, 16), mk(5, 16))
        self.vessel_fine = (mk(6, 8), mk(7, 8))
        self.width_mod = mk(8, 64)
        self.bump = (mk(9, 4), mk(10, 2))
        self.gloss = mk(11, 32)
        self.albedo = [np.zeros((self.rows >> l, self.cols >> l, 3), np.uint8) for l in range(LEVELS)]
        self.surface = [np.zeros((self.rows >> l, self.cols >> l, 3), np.uint8) for l in range(LEVELS)]
        self.done = np.zeros(self.rows // STRIP_ROWS, bool)

    def row_of(self, s: np.ndarray) -> np.ndarray:
        return np.asarray(s, np.float32) / np.float32(self.texel)

    def col_of(self, theta: np.ndarray) -> np.ndarray:
        return np.asarray(theta, np.float32) * np.float32(self.cols / (2 * math.pi))

    def ensure(self, s_lo: float, s_hi: float) -> None:
        first = max(int(self.row_of(max(s_lo, 0.0)) // STRIP_ROWS), 0)
        last = min(int(self.row_of(max(s_hi, 0.0)) // STRIP_ROWS), len(self.done) - 1)
        for i in range(first, last + 1):
            if not self.done[i]:
                self._build_strip(i)
                self.done[i] = True

    def _build_strip(self, index: int) -> None:
        r0, r1 = index * STRIP_ROWS, (index + 1) * STRIP_ROWS
        albedo, surface = self._strip(r0, r1)
        for level in range(LEVELS):
            f = 1 << level
            a = albedo if level == 0 else cv2.resize(albedo, None, fx=1 / f, fy=1 / f, interpolation=cv2.INTER_AREA)
            b = surface if level == 0 else cv2.resize(surface, None, fx=1 / f, fy=1 / f, interpolation=cv2.INTER_AREA)
            self.albedo[level][r0 // f: r1 // f] = np.clip(a * 255 + 0.5, 0, 255).astype(np.uint8)
            self.surface[level][r0 // f: r1 // f] = np.clip(b * 255 + 0.5, 0, 255).astype(np.uint8)

    def _strip(self, r0: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        tone = self.tone.strip(r0, r1)
        patches = self.patches.strip(r0, r1)
        width = 1.0 + 0.25 * self.width_mod.strip(r0, r1, 1)[..., 0]
        mm = 1.0 / self.texel
        large = np.maximum(_lines(self.vessel_large[0].strip(r0, r1, 1)[..., 0], 0.30 * mm * width),
                           0.7 * _lines(self.vessel_large[1].strip(r0, r1, 1)[..., 0], 0.22 * mm * width))
        mid = np.maximum(_lines(self.vessel_mid[0].strip(r0, r1, 1)[..., 0], 0.16 * mm * width),
                         _lines(self.vessel_mid[1].strip(r0, r1, 1)[..., 0], 0.13 * mm * width))
        fine = np.maximum(_lines(self.vessel_fine[0].strip(r0, r1, 1)[..., 0], 0.09 * mm * width),
                          _lines(self.vessel_fine[1].strip(r0, r1, 1)[..., 0], 0.08 * mm * width))
        visible = np.clip(0.65 + 0.35 * patches[..., 0], 0.15, 1.0)  # vessels show through in patches
        strength = c.vessel_contrast * visible
        pale = np.clip(patches[..., 1] - 0.6, 0, None) * 0.5
        base = _MUCOSA * (1 + 0.05 * tone[..., :1]) + np.stack(
            [0.02 * tone[..., 1], 0.025 * tone[..., 2], 0.02 * tone[..., 2]], axis=-1)
        base = base * (1 - pale[..., None]) + _PALE * pale[..., None]
        deep = strength * large
        red = strength * (0.75 * mid + 0.45 * fine)
        albedo = base * (1 - deep[..., None] * np.array([0.38, 0.62, 0.45]))
        albedo = albedo * (1 - red[..., None] * np.array([0.12, 0.7, 0.62]))
        height = self.bump[0].strip(r0, r1, 1)[..., 0] + 0.6 * self.bump[1].strip(r0, r1, 1)[..., 0]
        gy, gx = np.gradient(height)
        gloss = np.clip(0.7 + 0.3 * self.gloss.strip(r0, r1)[..., 0], 0.2, 1.0)
        surface = np.stack([0.5 + 0.25 * gx[1:-1, 1:-1], 0.5 + 0.25 * gy[1:-1, 1:-1], gloss], axis=-1)
        albedo = self._paint_landmarks(albedo, r0, r1)
        return albedo.astype(np.float32), np.clip(surface, 0, 1).astype(np.float32)

    def _paint_landmarks(self, albedo: np.ndarray, r0: int, r1: int) -> np.ndarray:
        for lm in self.landmarks:
            reach = int(3.5 * max(lm.size_mm, 6.0) / self.texel)
            row = int(lm.s / self.texel)
            lo, hi = max(row - reach, r0), min(row + reach, r1)
            if hi <= lo:
                continue
            col = int(self.col_of(lm.theta)) % self.cols
            cols = (np.arange(col - reach, col + reach) % self.cols)
            ds = (np.arange(lo, hi)[:, None] - lm.s / self.texel) * self.texel
            da = (np.arange(col - reach, col + reach)[None, :] - self.col_of(lm.theta)) * self.texel
            d = np.sqrt(ds ** 2 + da ** 2) / lm.size_mm
            patch = albedo[lo - r0:hi - r0][:, cols]
            if lm.kind == "polyp":
                w = np.exp(-d ** 3)[..., None]
                pits = 0.5 + 0.5 * np.cos(ds * 7.0) * np.cos(da * 7.0)
                tint = np.array([0.86, 0.34, 0.28]) * (0.9 + 0.1 * pits[..., None])
                patch = patch * (1 - w) + tint * w
            elif lm.kind == "ileocecal_valve":
                w = np.exp(-(ds / 6.0) ** 2 - (da / lm.size_mm) ** 2)[..., None]
                patch = patch * (1 - 0.6 * w) + np.array([0.93, 0.68, 0.42]) * 0.6 * w
            else:  # pits: dark centre, pale rim
                core = np.exp(-(d / 0.7) ** 4)[..., None]
                rim = np.exp(-((d - 1.1) / 0.35) ** 2)[..., None]
                patch = patch * (1 - 0.75 * core) * (1 - 0.35 * rim) + _PALE * 0.35 * rim
            albedo[lo - r0:hi - r0, cols] = patch
        return albedo

    def sample(self, s: np.ndarray, theta: np.ndarray, footprint_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Trilinear lookup: albedo (N, 3) and surface (N, 3: bump gx, gy, gloss) in [0, 1]."""
        row = self.row_of(s)
        col = self.col_of(np.mod(theta, 2 * math.pi))
        level = np.clip(np.log2(np.maximum(footprint_mm / self.texel, 1e-6)), 0, LEVELS - 1).astype(np.float32)
        lo = np.floor(level).astype(int)
        frac = (level - lo)[:, None]
        albedo = np.zeros((len(row), 3), np.float32)
        surface = np.zeros((len(row), 3), np.float32)
        for l in range(LEVELS):
            w = np.where(lo == l, 1 - frac[:, 0], 0) + np.where(lo + 1 == l, frac[:, 0], 0)
            use = w > 0
            if not use.any():
                continue
            f = np.float32(1 << l)
            mx = (col[use] + 0.5) / f - 0.5
            my = (row[use] + 0.5) / f - 0.5
            a = _remap(self.albedo[l], mx, my)
            b = _remap(self.surface[l], mx, my)
            albedo[use] += w[use, None] * a.astype(np.float32)
            surface[use] += w[use, None] * b.astype(np.float32)
        return albedo / 255.0, surface / 255.0


def _remap(src: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of N points (cv2 wants 2-D maps narrower than 32767)."""
    n = len(x)
    width = 1024
    pad = (-n) % width
    mx = np.concatenate([x, np.zeros(pad, np.float32)]).reshape(-1, width)
    my = np.concatenate([y, np.zeros(pad, np.float32)]).reshape(-1, width)
    out = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out.reshape(-1, src.shape[2])[:n]
