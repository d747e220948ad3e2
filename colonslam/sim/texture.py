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
from concurrent.futures import ThreadPoolExecutor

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


class _CellLayer:
    """Edges of a jittered Voronoi diagram: a polygonal network with Y-junctions, like mucosal vessels."""

    def __init__(self, rng: np.random.Generator, rows: int, cols: int, cell: int):
        if cols % cell:
            raise ValueError("the cell size must divide the atlas width")
        self.cell = cell
        self.points = rng.random((rows // cell + 6, cols // cell, 2)).astype(np.float32)

    def edge_distance(self, r0: int, r1: int, warp_r: np.ndarray, warp_c: np.ndarray, stride: int = 4) -> np.ndarray:
        """Distance (texels) from each texel of rows [r0, r1) to the nearest cell edge.

        The distance field is piecewise smooth, so it is computed every ``stride`` texels and
        interpolated (16 times cheaper than per texel, the same lines).
        """
        f32 = np.float32
        cell = f32(self.cell)
        n_cols = self.points.shape[1]
        half = f32((stride - 1) / 2)
        warp_r = cv2.resize(warp_r, None, fx=1 / stride, fy=1 / stride, interpolation=cv2.INTER_AREA)
        warp_c = cv2.resize(warp_c, None, fx=1 / stride, fy=1 / stride, interpolation=cv2.INTER_AREA)
        y = (np.arange(r0, r1, stride, dtype=f32)[:, None] + half + warp_r) / cell + f32(3)
        x = (np.arange(0, n_cols * self.cell, stride, dtype=f32)[None, :] + half + warp_c) / cell
        iy, ix = np.floor(y).astype(np.int32), np.floor(x).astype(np.int32)
        fy, fx = y - iy, x - ix
        f1 = np.full(y.shape, np.inf, f32)
        f2 = np.full(y.shape, np.inf, f32)
        for dy in (-1, 0, 1):
            rows = np.clip(iy + dy, 0, self.points.shape[0] - 1)
            for dx in (-1, 0, 1):
                p = self.points[rows, (ix + dx) % n_cols]
                d = (f32(dx) + p[..., 1] - fx) ** 2 + (f32(dy) + p[..., 0] - fy) ** 2
                np.minimum(f2, np.maximum(f1, d), out=f2)
                np.minimum(f1, d, out=f1)
        coarse = (np.sqrt(f2) - np.sqrt(f1)) * (cell / f32(2))
        return cv2.resize(coarse, None, fx=stride, fy=stride, interpolation=cv2.INTER_LINEAR)


def _lines(noise: np.ndarray, width: np.ndarray | float) -> np.ndarray:
    """Soft lines of about ``width`` texels along the zero-crossings of ``noise`` (with 1-texel margin)."""
    gx, gy = _gradient(noise)
    d = np.abs(noise[1:-1, 1:-1]) / (cv2.magnitude(gx, gy) + np.float32(1e-4))
    d /= width
    return np.exp(-(d * d))


_DIFF = np.array([[-0.5, 0.0, 0.5]], np.float32)


def _gradient(field: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Central differences, dropping the 1-texel margin (fast cv2 filters)."""
    gx = cv2.filter2D(field, -1, _DIFF)[1:-1, 1:-1]
    gy = cv2.filter2D(field, -1, _DIFF.T)[1:-1, 1:-1]
    return gx, gy


class TextureAtlas:
    def __init__(self, length_mm: float, config: AppearanceConfig, rng: np.random.Generator,
                 landmarks: list[Landmark] = (), reference_radius_mm: float = 22.0,
                 pole: tuple[float, float] | None = None):
        """``pole`` = (s of the closed end, its radius): there (s, theta) pinch to a point, so the
        texture comes from a flat decal of the same mucosa, stored past the end of the colon."""
        self.texel = config.texel_mm
        self.cols = int(round(2 * math.pi * reference_radius_mm / self.texel / 64)) * 64
        self.pole = pole
        self.decal_s = length_mm + 10.0 + (1.6 * pole[1] if pole else 0.0)  # decal centre, as an s
        extent = self.decal_s + (1.6 * pole[1] + 5.0 if pole else 0.0)
        self.rows = int(math.ceil(max(length_mm + 10.0, extent) / self.texel / STRIP_ROWS)) * STRIP_ROWS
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
        self.bump = (mk(9, 8), mk(10, 4))
        self.gloss = mk(11, 32)
        self.warp = mk(12, 32, 2)
        self.grain = mk(13, 2)
        self.cells_mid = _CellLayer(np.random.default_rng(seeds[14]), self.rows, self.cols, 48)
        self.cells_large = _CellLayer(np.random.default_rng(seeds[15]), self.rows, self.cols, 128)
        # per mip level: albedo RGB and surface (bump gradient x, y, gloss) in one 6-channel image
        self.levels = [np.zeros((self.rows >> lvl, self.cols >> lvl, 6), np.uint8) for lvl in range(LEVELS)]
        self.done = np.zeros(self.rows // STRIP_ROWS, bool)

    def row_of(self, s: np.ndarray) -> np.ndarray:
        return np.asarray(s, np.float32) / np.float32(self.texel)

    def col_of(self, theta: np.ndarray) -> np.ndarray:
        return np.asarray(theta, np.float32) * np.float32(self.cols / (2 * math.pi))

    def ensure(self, s_lo: float, s_hi: float, threads: int = 1) -> None:
        """Build the strips covering [s_lo, s_hi] that are not built yet (in parallel threads)."""
        first = max(int(self.row_of(max(s_lo, 0.0)) // STRIP_ROWS), 0)
        last = min(int(self.row_of(max(s_hi, 0.0)) // STRIP_ROWS), len(self.done) - 1)
        todo = [i for i in range(first, last + 1) if not self.done[i]]
        if threads > 1 and len(todo) > 1:
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(self._build_strip, todo))
        else:
            for i in todo:
                self._build_strip(i)
        self.done[todo] = True

    def _build_strip(self, index: int) -> None:
        r0, r1 = index * STRIP_ROWS, (index + 1) * STRIP_ROWS
        albedo, surface = self._strip(r0, r1)
        both = np.concatenate([albedo, surface], axis=2)
        for level in range(LEVELS):
            f = 1 << level
            image = both if level == 0 else cv2.resize(both, None, fx=1 / f, fy=1 / f, interpolation=cv2.INTER_AREA)
            self.levels[level][r0 // f: r1 // f] = cv2.convertScaleAbs(image, alpha=255.0)

    def _strip(self, r0: int, r1: int) -> tuple[np.ndarray, np.ndarray]:
        """Albedo (rows, cols, 3) and surface (bump gradient x, y, gloss), float32 in [0, 1]."""
        c = self.config
        f32 = np.float32
        tone = self.tone.strip(r0, r1)
        patches = self.patches.strip(r0, r1)
        width = f32(1.0) + f32(0.25) * self.width_mod.strip(r0, r1)[..., 0]
        mm = f32(1.0 / self.texel)
        line = lambda layer, w: _lines(layer.strip(r0, r1, 1)[..., 0], f32(w) * mm * width)
        warp = np.ascontiguousarray(self.warp.strip(r0, r1) * f32(14.0))
        net = lambda cells, w: np.exp(-(cells.edge_distance(r0, r1, warp[..., 0].copy(), warp[..., 1].copy()) / (f32(w) * mm * width)) ** 2)
        branches = np.clip(self.vessel_large[1].strip(r0, r1)[..., 0] + f32(0.3), 0, 1)  # only some edges carry a vessel
        large = np.maximum(net(self.cells_large, 0.4) * branches, f32(0.6) * line(self.vessel_large[0], 0.3))
        mid = np.maximum(net(self.cells_mid, 0.24), f32(0.35) * line(self.vessel_mid[0], 0.16))
        fine = np.maximum(line(self.vessel_fine[0], 0.12), line(self.vessel_fine[1], 0.1))
        strength = f32(c.vessel_contrast) * np.clip(f32(0.65) + f32(0.35) * patches[..., 0], 0.15, 1.0)
        pale = np.clip(patches[..., 1] - f32(1.0), 0, None) * f32(0.6)  # rare whitish (lymphoid) patches
        deep = strength * large
        red = strength * (f32(0.85) * mid + f32(0.3) * fine)
        shade = f32(1) + f32(0.05) * tone[..., 0] + f32(0.035) * self.grain.strip(r0, r1)[..., 0]
        tint = (tone[..., 1] * f32(0.02), tone[..., 2] * f32(0.025), tone[..., 2] * f32(0.02))
        albedo = np.empty((r1 - r0, self.cols, 3), f32)
        for ch, (m, p, d, r) in enumerate(zip(_MUCOSA * np.asarray(c.mucosa_tint), _PALE, (0.38, 0.62, 0.45), (0.12, 0.7, 0.62))):
            base = f32(m) * shade + tint[ch]
            base += (f32(p) - base) * pale
            albedo[..., ch] = base * (f32(1) - f32(d) * deep) * (f32(1) - f32(r) * red)
        height = self.bump[0].strip(r0, r1, 1)[..., 0] + f32(0.6) * self.bump[1].strip(r0, r1, 1)[..., 0]
        gx, gy = _gradient(np.ascontiguousarray(height))
        surface = np.empty((r1 - r0, self.cols, 3), f32)
        surface[..., 0] = f32(0.5) + f32(0.25) * gx
        surface[..., 1] = f32(0.5) + f32(0.25) * gy
        surface[..., 2] = np.clip(f32(0.7) + f32(0.3) * self.gloss.strip(r0, r1)[..., 0], 0.2, 1.0)
        albedo = self._paint_landmarks(albedo, r0, r1)
        return albedo, np.clip(surface, 0, 1, out=surface)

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
        out = self._sample(self.row_of(s), self.col_of(np.mod(theta, 2 * math.pi)), footprint_mm)
        if self.pole is not None:
            end, radius = self.pole
            u = (np.asarray(s, np.float32) - np.float32(end - radius)) / np.float32(radius)
            blend = np.clip((u - 0.83) / 0.1, 0, 1)
            near = np.flatnonzero(blend > 0)
            if len(near):
                g = radius * np.arccos(np.clip(u[near], -1, 1))  # geodesic distance from the pole
                row = self.row_of(self.decal_s + g * np.cos(theta[near]))
                col = np.float32(self.cols / 2) + self.col_of(0) + (g * np.sin(theta[near])) / np.float32(self.texel)
                decal = self._sample(row, col.astype(np.float32), footprint_mm[near])
                w = blend[near, None]
                out[near] = out[near] * (1 - w) + decal * w
        out *= np.float32(1 / 255)
        return out[:, :3], out[:, 3:]

    def _sample(self, row: np.ndarray, col: np.ndarray, footprint_mm: np.ndarray) -> np.ndarray:
        level = np.clip(np.log2(np.maximum(footprint_mm / np.float32(self.texel), 1e-6)), 0, LEVELS - 1)
        lo = np.minimum(level.astype(np.int32), LEVELS - 2)
        frac = (level - lo).astype(np.float32)
        out = np.zeros((len(row), 6), np.float32)
        for lvl in range(LEVELS):
            use = np.flatnonzero((lo == lvl) | (lo == lvl - 1))
            if len(use) == 0:
                continue
            f = np.float32(1 << lvl)
            texels = _remap(self.levels[lvl], (col[use] + 0.5) / f - 0.5, (row[use] + 0.5) / f - 0.5)
            weight = np.where(lo[use] == lvl, 1 - frac[use], frac[use])
            out[use] += weight[:, None] * texels
        return out


def _remap(src: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of N points (cv2 wants 2-D maps narrower than 32767)."""
    n = len(x)
    width = 1024
    pad = (-n) % width
    mx = np.concatenate([x, np.zeros(pad, np.float32)]).reshape(-1, width)
    my = np.concatenate([y, np.zeros(pad, np.float32)]).reshape(-1, width)
    out = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out.reshape(-1, src.shape[2])[:n]
