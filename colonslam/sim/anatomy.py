"""A procedural colon: centreline through the eight anatomical segments, lumen radius, folds, landmarks.

The wall is described in surface parameters (s = arc length along the centreline in mm,
theta = angle around it in a twist-free frame) so that texture, deformation and ground-truth
cells all attach to the same material point of the wall.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from colonslam.sim.config import AnatomyConfig
from colonslam.sim.geometry import catmull_rom, parallel_transport_frames, resample_by_arclength, smooth_polyline

SEGMENTS = ("rectum", "sigmoid", "descending", "splenic_flexure", "transverse", "hepatic_flexure",
            "ascending", "cecum")

# Control points (mm; x = patient's left, y = anterior, z = cranial); each segment ends at its last one.
_LAYOUT = {
    "rectum": [(0, 0, 0), (0, -15, 50), (0, -35, 100), (5, -30, 135)],
    "sigmoid": [(30, -10, 150), (65, 20, 138), (80, 55, 115), (50, 75, 105), (20, 65, 130), (25, 40, 170),
                (60, 15, 190), (105, -5, 205)],
    "descending": [(112, -15, 260), (115, -20, 350), (115, -20, 420)],
    "splenic_flexure": [(112, -12, 448), (100, 8, 458), (86, 28, 448)],
    "transverse": [(65, 50, 405), (35, 80, 320), (0, 95, 280), (-40, 85, 300), (-70, 60, 360), (-90, 38, 410)],
    "hepatic_flexure": [(-100, 20, 428), (-112, 0, 425), (-115, -12, 405)],
    "ascending": [(-115, -12, 330), (-112, -6, 265)],
    "cecum": [(-108, 0, 225), (-105, 5, 195)],
}
# Mean lumen radius (mm), fold depth (fraction of the radius) and triangularity weight per segment.
_RADIUS = {"rectum": 24, "sigmoid": 16, "descending": 19, "splenic_flexure": 21, "transverse": 23,
           "hepatic_flexure": 24, "ascending": 26, "cecum": 29}
_FOLD_DEPTH = {"rectum": 0.0, "sigmoid": 0.13, "descending": 0.17, "splenic_flexure": 0.22, "transverse": 0.3,
               "hepatic_flexure": 0.26, "ascending": 0.27, "cecum": 0.12}
_TRIANGULAR = {"rectum": 0.1, "sigmoid": 0.2, "descending": 0.35, "splenic_flexure": 0.5, "transverse": 1.0,
               "hepatic_flexure": 0.7, "ascending": 0.6, "cecum": 0.2}
LANDMARK_KINDS = ("polyp", "diverticulum", "ileocecal_valve", "appendiceal_orifice")


@dataclass
class Landmark:
    kind: str
    s: float
    theta: float
    size_mm: float  # footprint radius on the wall
    height_mm: float  # positive: into the lumen (polyp, valve); negative: a pit (diverticulum, orifice)

    def to_dict(self) -> dict:
        return {"kind": self.kind, "s": round(self.s, 3), "theta": round(self.theta, 5),
                "size_mm": round(self.size_mm, 3), "height_mm": round(self.height_mm, 3)}


@dataclass
class Centreline:
    """Points every ``step`` mm from the anus (s = 0) to the cecal pole, with twist-free frames."""

    s: np.ndarray
    points: np.ndarray
    tangent: np.ndarray
    n1: np.ndarray
    n2: np.ndarray
    segments: list[tuple[str, float, float]]
    clearance: np.ndarray = field(default=None)  # free radius around the centreline (mm), for the camera

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def index(self, s) -> np.ndarray:
        step = self.s[1] - self.s[0]
        return np.clip(np.rint((np.asarray(s, float) - self.s[0]) / step).astype(int), 0, len(self.s) - 1)

    def point(self, s) -> np.ndarray:
        s = np.asarray(s, float)
        return np.stack([np.interp(s, self.s, self.points[:, k]) for k in range(3)], axis=-1)

    def frame(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = self.index(s)
        return self.tangent[i], self.n1[i], self.n2[i]

    def segment_at(self, s: float) -> str:
        for name, _s0, s1 in self.segments:
            if s < s1:
                return name
        return self.segments[-1][0]

    def segment_index(self, s: np.ndarray) -> np.ndarray:
        ends = np.array([s1 for _, _, s1 in self.segments])
        return np.minimum(np.searchsorted(ends, np.asarray(s, float), side="right"), len(ends) - 1)

    def to_dict(self) -> dict:
        return {"units": "mm", "s": np.round(self.s, 3).tolist(), "points": np.round(self.points, 3).tolist(),
                "clearance": None if self.clearance is None else np.round(self.clearance, 3).tolist(),
                "segments": [{"name": n, "s_start": round(a, 3), "s_end": round(b, 3)} for n, a, b in self.segments]}


@dataclass
class ProceduralColon:
    centreline: Centreline
    ring_s: np.ndarray  # (R,) arc length of each mesh ring
    angles: np.ndarray  # (A,) angle of each mesh column
    radius: np.ndarray  # (R, A) static wall radius (folds, lumen shape, landmarks, cecal cap)
    landmarks: list[Landmark]
    cap_mm: float  # length of the closed cecal pole (a hemisphere)


def build_centreline(config: AnatomyConfig, rng: np.random.Generator, step: float = 1.0) -> Centreline:
    controls, ends = [], []
    for name in SEGMENTS:
        controls += _LAYOUT[name]
        ends.append(len(controls) - 1)
    controls = np.asarray(controls, float)
    controls[1:] += rng.normal(scale=6.0, size=controls[1:].shape)  # anatomical variability
    per = 64
    curve = catmull_rom(controls, per)
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    s_curve = np.concatenate([[0.0], np.cumsum(seg)])
    target = config.length_mm * (1.0 + rng.uniform(-config.length_jitter, config.length_jitter))
    scale = target / s_curve[-1]
    fractions = np.array([s_curve[min(e * per, len(s_curve) - 1)] for e in ends]) / s_curve[-1]
    coarse, s_coarse = resample_by_arclength(curve * scale, 6.0)
    seg_of = np.minimum(np.searchsorted(fractions * s_coarse[-1], s_coarse, side="right"), len(SEGMENTS) - 1)
    wall = np.array([_RADIUS[n] * (1 + 0.13 * _TRIANGULAR[n]) for n in SEGMENTS])[seg_of] * 1.15
    coarse = relax_centreline(coarse, wall, 6.0)
    points, s = resample_by_arclength(coarse, step)
    points = smooth_polyline(points, 2.0 / step)
    tangent, n1, n2 = parallel_transport_frames(points)
    bounds = list(fractions * s[-1])
    bounds[-1] = s[-1]
    segments, start = [], 0.0
    for name, end in zip(SEGMENTS, bounds):
        segments.append((name, float(start), float(end)))
        start = end
    return Centreline(s=s, points=points, tangent=tangent, n1=n1, n2=n2, segments=segments)


def relax_centreline(points: np.ndarray, wall: np.ndarray, spacing: float, iterations: int = 250) -> np.ndarray:
    """Move a polyline until no bend is tighter than the lumen and no two stretches interpenetrate.

    A tube bent tighter than its radius folds over itself on the inner side; two loops closer
    than the sum of their radii cut through each other's lumen. Both would show impossible walls.
    """
    p = points.copy()
    n = len(p)
    idx = np.arange(n)
    apart = np.abs(idx[:, None] - idx[None, :]) * spacing > 2.5 * (wall[:, None] + wall[None, :])
    for _ in range(iterations):
        a, b, c = p[:-2], p[1:-1], p[2:]
        half_chord = np.linalg.norm(c - a, axis=1) / (np.linalg.norm(b - a, axis=1) + np.linalg.norm(c - b, axis=1))
        radius = spacing / (2 * np.sqrt(np.maximum(1 - half_chord ** 2, 1e-12)))  # circle through a, b, c
        tight = radius < 0.9 * wall[1:-1]
        moved = False
        if tight.any():
            target = 0.5 * (a + c)
            p[1:-1][tight] += 0.3 * (target[tight] - b[tight])
            moved = True
        diff = p[:, None, :] - p[None, :, :]
        dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
        need = wall[:, None] + wall[None, :] + 4.0
        clash = apart & (dist < need)
        if clash.any():
            push = np.where(clash, (need - dist) / np.maximum(dist, 1e-6), 0.0)[..., None] * diff
            p[1:] += 0.5 * push.sum(axis=1)[1:] / np.maximum(clash.sum(axis=1)[1:, None], 1)
            moved = True
        for _ in range(3):  # keep the spacing (and so the length)
            d = p[1:] - p[:-1]
            length = np.linalg.norm(d, axis=1, keepdims=True)
            corr = 0.5 * (length - spacing) / np.maximum(length, 1e-9) * d
            p[:-1] += corr
            p[1:] -= corr
            p[0] = points[0]
        if not moved:
            break
    return p


def _per_segment(centreline: Centreline, table: dict, smooth_mm: float) -> np.ndarray:
    values = np.array([table[name] for name, _, _ in centreline.segments], float)
    raw = values[centreline.segment_index(centreline.s)]
    step = centreline.s[1] - centreline.s[0]
    return smooth_polyline(raw[:, None], smooth_mm / step)[:, 0]


def _fold_positions(centreline: Centreline, config: AnatomyConfig, rng: np.random.Generator) -> np.ndarray:
    folds = []
    rectum_end = centreline.segments[0][2]
    folds += list(rng.uniform(0.25, 0.85, size=3) * rectum_end)  # the three rectal valves (Houston)
    s = rectum_end + rng.uniform(*config.fold_spacing_mm)
    while s < centreline.length - 40.0:
        folds.append(s)
        s += rng.uniform(*config.fold_spacing_mm)
    return np.sort(np.asarray(folds))


def _place_landmarks(centreline: Centreline, config: AnatomyConfig, rng: np.random.Generator,
                     cap_mm: float) -> list[Landmark]:
    landmarks = []
    by_name = {name: (a, b) for name, a, b in centreline.segments}
    for _ in range(config.num_polyps):
        a, b = by_name[rng.choice(["sigmoid", "descending", "transverse", "ascending"])]
        landmarks.append(Landmark("polyp", rng.uniform(a + 10, b - 10), rng.uniform(0, 2 * np.pi),
                                  rng.uniform(2.5, 5.0), rng.uniform(3.0, 6.5)))
    for _ in range(config.num_diverticula):
        a, b = by_name[rng.choice(["sigmoid", "sigmoid", "descending"])]
        landmarks.append(Landmark("diverticulum", rng.uniform(a + 5, b - 5), rng.uniform(0, 2 * np.pi),
                                  rng.uniform(1.6, 2.6), -rng.uniform(2.0, 3.5)))
    a, b = by_name["cecum"]
    landmarks.append(Landmark("ileocecal_valve", a + 12.0, rng.uniform(0, 2 * np.pi), 9.0, 6.0))
    landmarks.append(Landmark("appendiceal_orifice", centreline.length - 0.55 * cap_mm,
                              rng.uniform(0, 2 * np.pi), 3.0, -2.5))
    return landmarks


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _landmark_displacement(lm: Landmark, s: np.ndarray, theta: np.ndarray, r0: np.ndarray) -> np.ndarray:
    """Radial displacement (mm, positive outward) of one landmark on an (s, theta) grid."""
    ds = s[:, None] - lm.s
    da = _wrap(theta[None, :] - lm.theta) * r0[:, None]
    if lm.kind == "ileocecal_valve":  # two lips around a slit, elongated around the lumen
        body = np.exp(-(ds / 5.5) ** 2 - (da / lm.size_mm) ** 2)
        slit = np.exp(-(ds / 1.1) ** 2 - (da / (0.7 * lm.size_mm)) ** 2)
        return -lm.height_mm * body + 0.8 * lm.height_mm * slit
    if lm.kind == "polyp":  # sessile dome, a little lobulated
        d2 = (ds ** 2 + da ** 2) / lm.size_mm ** 2
        return -lm.height_mm * np.exp(-d2 ** 1.5) * (1 + 0.08 * np.cos(5 * np.arctan2(da, ds)))
    d2 = (ds ** 2 + da ** 2) / lm.size_mm ** 2  # pits: diverticulum, appendiceal orifice
    return -lm.height_mm * np.exp(-d2 ** 2)


def build_procedural_colon(config: AnatomyConfig, rng: np.random.Generator) -> ProceduralColon:
    line = build_centreline(config, rng, step=config.ring_step_mm)
    s = line.s
    angles = np.linspace(0, 2 * np.pi, config.angular_steps, endpoint=False)
    r0 = _per_segment(line, _RADIUS, 40.0) * rng.uniform(0.92, 1.08)
    r0 *= 1 + 0.04 * np.sin(2 * np.pi * s / rng.uniform(90, 160) + rng.uniform(0, 2 * np.pi))
    depth = _per_segment(line, _FOLD_DEPTH, 25.0)
    tri = _per_segment(line, _TRIANGULAR, 40.0) * config.triangular_lumen
    taenia = rng.uniform(0, 2 * np.pi) + 2 * np.pi * s / rng.uniform(1800, 3000)

    lobes = np.cos(3 * (angles[None, :] - taenia[:, None]))
    radius = r0[:, None] * (1 + tri[:, None] * lobes)
    between_taeniae = 0.5 - 0.5 * lobes  # folds are deepest midway between two taeniae
    fold = np.zeros_like(radius)
    w = config.fold_width_mm
    rectum_end = line.segments[0][2]
    for fs in _fold_positions(line, config, rng):
        lo, hi = np.searchsorted(s, [fs - 5 * w, fs + 5 * w])
        if hi <= lo:
            continue
        i = line.index(fs)
        phase, tilt = rng.uniform(0, 2 * np.pi), rng.uniform(-2.5, 2.5)
        shift = tilt * np.sin(angles - phase)
        profile = np.exp(-((s[lo:hi, None] - fs - shift[None, :]) / (w * rng.uniform(0.8, 1.25))) ** 2)
        if fs < rectum_end:  # rectal valves: semilunar shelves covering part of the circumference
            extent = np.clip(np.cos(angles - phase) + 0.2, 0, None) ** 0.7
            amp = 0.32 * extent[None, :]
        else:
            crescent = (0.35 + 0.65 * between_taeniae[lo:hi]) * (0.75 + 0.25 * np.cos(angles - phase))[None, :]
            amp = depth[i] * rng.uniform(0.6, 1.3) * crescent
        fold[lo:hi] = np.maximum(fold[lo:hi], amp * profile)
    radius *= 1 - fold
    radius = _limit_inner_bend(line, radius, angles)
    cap = float(r0[-1])
    landmarks = _place_landmarks(line, config, rng, cap)
    for lm in landmarks:
        lo, hi = np.searchsorted(s, [lm.s - 4 * lm.size_mm, lm.s + 4 * lm.size_mm])
        radius[lo:hi] += _landmark_displacement(lm, s[lo:hi], angles, r0[lo:hi])
    pole = s > s[-1] - cap  # the closed cecal pole: a hemisphere
    u = (s[pole] - (s[-1] - cap)) / cap
    radius[pole] *= np.sqrt(np.clip(1 - u ** 2, 0, 1))[:, None]
    radius = np.maximum(radius, 0.0)
    line.clearance = _clearance(radius, int(round(6.0 / config.ring_step_mm)))
    return ProceduralColon(centreline=line, ring_s=s, angles=angles, radius=radius, landmarks=landmarks,
                           cap_mm=cap)


def _limit_inner_bend(line: Centreline, radius: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Compress the inner wall of tight bends so the tube never folds through itself there."""
    step = line.s[1] - line.s[0]
    curvature = smooth_polyline(np.gradient(line.tangent, axis=0) / step, 3.0 / step)
    k = np.linalg.norm(curvature, axis=1)
    inner = np.arctan2(np.sum(curvature * line.n2, axis=1), np.sum(curvature * line.n1, axis=1))
    towards = np.cos(angles[None, :] - inner[:, None])
    limit = 0.85 / np.maximum(k, 1e-6)[:, None] / np.maximum(towards, 1e-3)
    return np.minimum(radius, limit)


def _clearance(radius: np.ndarray, window: int) -> np.ndarray:
    ring_min = radius.min(axis=1)
    padded = np.pad(ring_min, window, mode="edge")
    return np.min(np.lib.stride_tricks.sliding_window_view(padded, 2 * window + 1), axis=1)
