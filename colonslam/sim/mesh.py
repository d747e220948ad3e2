"""Wall meshes with surface parameters, and the smooth radial deformation between passes.

The renderer never sees the whole colon: it asks for the stretch of wall around the camera
(``chunk``), deformed for the current time. Each vertex carries its surface parameters
(s, theta) and a tangent frame, so texture and bump shading stay glued to the wall.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonslam.sim.anatomy import Centreline, ProceduralColon


@dataclass
class MeshChunk:
    vertices: np.ndarray  # (V, 3) float32, mm, world frame
    faces: np.ndarray  # (F, 3) uint32
    s: np.ndarray  # (V,) arc length of the material point
    theta: np.ndarray  # (V,) angle around the centreline
    normals: np.ndarray  # (V, 3) unit, pointing into the lumen
    tangent_s: np.ndarray  # (V, 3) unit, along the colon
    tangent_theta: np.ndarray  # (V, 3) unit, around the colon
    segment: np.ndarray  # (V,) int8 index of the anatomical segment


@dataclass
class Deformation:
    """Radial wall displacement d(s, theta, t) in mm: a sum of smooth standing modes whose
    amplitudes drift over tens of seconds, plus slow insufflation of the whole lumen."""

    wavelength: np.ndarray
    phase_s: np.ndarray
    order: np.ndarray
    phase_theta: np.ndarray
    amplitude: np.ndarray
    period: np.ndarray
    phase_t: np.ndarray
    insufflation: float
    insufflation_period: float
    insufflation_phase: float

    @classmethod
    def random(cls, rng: np.random.Generator, std_mm: float, insufflation: float, modes: int = 10) -> Deformation:
        return cls(wavelength=rng.uniform(25.0, 110.0, modes), phase_s=rng.uniform(0, 2 * np.pi, modes),
                   order=rng.integers(0, 4, modes).astype(float), phase_theta=rng.uniform(0, 2 * np.pi, modes),
                   amplitude=np.full(modes, std_mm * np.sqrt(8.0 / modes)) * rng.uniform(0.6, 1.4, modes),
                   period=rng.uniform(40.0, 240.0, modes), phase_t=rng.uniform(0, 2 * np.pi, modes),
                   insufflation=insufflation, insufflation_period=rng.uniform(90.0, 300.0),
                   insufflation_phase=rng.uniform(0, 2 * np.pi))

    def time_weights(self, t: float) -> np.ndarray:
        return self.amplitude * np.sin(2 * np.pi * t / self.period + self.phase_t)

    def radial_scale(self, t: float) -> float:
        return 1.0 + self.insufflation * np.sin(2 * np.pi * t / self.insufflation_period + self.insufflation_phase)

    def displacement_grid(self, s: np.ndarray, theta: np.ndarray, t: float) -> np.ndarray:
        """(len(s), len(theta)) displacement on a separable grid (cheap outer products)."""
        w = self.time_weights(t)
        along = np.cos(2 * np.pi * s[:, None] / self.wavelength + self.phase_s)  # (R, K)
        around = np.cos(theta[:, None] * self.order + self.phase_theta)  # (A, K)
        return (along * w) @ around.T

    def displacement(self, s: np.ndarray, theta: np.ndarray, t: float) -> np.ndarray:
        w = self.time_weights(t)
        along = np.cos(2 * np.pi * s[:, None] / self.wavelength + self.phase_s)
        around = np.cos(theta[:, None] * self.order + self.phase_theta)
        return (along * around) @ w


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-9)


class TubeSurface:
    """The procedural colon as a ring x angle grid; chunks are slices of it."""

    def __init__(self, colon: ProceduralColon):
        self.colon = colon
        self.centreline: Centreline = colon.centreline
        self.angles = np.concatenate([colon.angles, [2 * np.pi]])  # duplicated seam column
        self.radius = np.concatenate([colon.radius, colon.radius[:, :1]], axis=1)
        self.segment = self.centreline.segment_index(colon.ring_s).astype(np.int8)

    def chunk(self, s_lo: float, s_hi: float, t: float, deformation: Deformation | None) -> MeshChunk:
        line = self.centreline
        i0, i1 = int(line.index(s_lo)), int(line.index(s_hi)) + 1
        s = line.s[i0:i1]
        radius = self.radius[i0:i1].copy()
        if deformation is not None:
            fade = np.clip(radius / 8.0, 0.0, 1.0)  # nothing moves at the pole
            radius = radius * deformation.radial_scale(t) + fade * deformation.displacement_grid(s, self.angles, t)
            radius = np.maximum(radius, 0.0)
        cos, sin = np.cos(self.angles), np.sin(self.angles)
        direction = (cos[None, :, None] * line.n1[i0:i1, None, :] + sin[None, :, None] * line.n2[i0:i1, None, :])
        grid = line.points[i0:i1, None, :] + radius[..., None] * direction
        ds = np.gradient(grid, axis=0) if len(s) > 1 else np.broadcast_to(line.tangent[i0:i1, None], grid.shape)
        dtheta = np.roll(grid, -1, axis=1) - np.roll(grid, 1, axis=1)
        dtheta[:, 0] = grid[:, 1] - grid[:, -2]
        dtheta[:, -1] = dtheta[:, 0]
        t_s, t_theta = _unit(ds), _unit(dtheta)
        normal = _unit(np.cross(t_s, t_theta))
        inward = -direction
        flip = np.sum(normal * inward, axis=-1) < 0
        normal[flip] *= -1
        degenerate = np.linalg.norm(np.cross(ds, dtheta), axis=-1) < 1e-6
        normal[degenerate] = -line.tangent[i0:i1, None, :].repeat(grid.shape[1], 1)[degenerate]
        rings, cols = grid.shape[:2]
        idx = np.arange(rings * cols).reshape(rings, cols)
        a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        faces = np.concatenate([np.stack([a, c, d], 1), np.stack([a, d, b], 1)]).astype(np.uint32)
        n = rings * cols
        return MeshChunk(vertices=grid.reshape(n, 3).astype(np.float32), faces=faces,
                         s=np.repeat(s, cols), theta=np.tile(self.angles, rings),
                         normals=normal.reshape(n, 3), tangent_s=t_s.reshape(n, 3),
                         tangent_theta=t_theta.reshape(n, 3),
                         segment=np.repeat(self.segment[i0:i1], cols))


class TriangleSurface:
    """Any triangle mesh (e.g. CT-derived) whose vertices know their (s, theta) on a centreline."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, s: np.ndarray, theta: np.ndarray,
                 centreline: Centreline):
        self.vertices = np.asarray(vertices, np.float64)
        self.faces = np.asarray(faces, np.int64)
        self.s = np.asarray(s, float)
        self.theta = np.asarray(theta, float)
        self.centreline = centreline
        self.normals = vertex_normals(self.vertices, self.faces)
        centre = centreline.point(self.s)
        flip = np.sum(self.normals * (centre - self.vertices), axis=1) < 0
        self.normals[flip] *= -1
        tangent = centreline.tangent[centreline.index(self.s)]
        t_s = tangent - self.normals * np.sum(tangent * self.normals, axis=1, keepdims=True)
        self.tangent_s = _unit(t_s)
        self.tangent_theta = _unit(np.cross(self.normals, self.tangent_s))
        self.face_s_min = self.s[self.faces].min(axis=1)
        self.face_s_max = self.s[self.faces].max(axis=1)
        self.segment = centreline.segment_index(self.s).astype(np.int8)

    def chunk(self, s_lo: float, s_hi: float, t: float, deformation: Deformation | None) -> MeshChunk:
        keep = (self.face_s_max >= s_lo) & (self.face_s_min <= s_hi)
        faces = self.faces[keep]
        used, inverse = np.unique(faces, return_inverse=True)
        vertices = self.vertices[used]
        normals = self.normals[used]
        s, theta = self.s[used], self.theta[used]
        if deformation is not None:
            centre = self.centreline.point(s)
            scale = deformation.radial_scale(t)
            vertices = centre + (vertices - centre) * scale - normals * deformation.displacement(s, theta, t)[:, None]
            normals = vertex_normals(vertices, inverse.reshape(-1, 3), reference=normals)
        return MeshChunk(vertices=vertices.astype(np.float32), faces=inverse.reshape(-1, 3).astype(np.uint32),
                         s=s, theta=theta, normals=normals, tangent_s=self.tangent_s[used],
                         tangent_theta=self.tangent_theta[used], segment=self.segment[used])


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Area-weighted vertex normals; oriented like ``reference`` when given."""
    tri = vertices[faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals = np.zeros_like(vertices, dtype=np.float64)
    for k in range(3):
        for axis in range(3):
            normals[:, axis] += np.bincount(faces[:, k], weights=face_n[:, axis], minlength=len(vertices))
    normals = _unit(normals)
    if reference is not None:
        flip = np.sum(normals * reference, axis=1) < 0
        normals[flip] *= -1
    return normals
