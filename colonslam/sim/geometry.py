"""Curves, frames, rotations and the endoscope's fisheye camera, in plain numpy."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def catmull_rom(points: np.ndarray, samples_per_segment: int = 64) -> np.ndarray:
    """A C1 curve through every control point (centripetal parametrisation avoids loops)."""
    p = np.asarray(points, float)
    p = np.vstack([2 * p[0] - p[1], p, 2 * p[-1] - p[-2]])
    out = []
    u = np.linspace(0, 1, samples_per_segment, endpoint=False)[:, None]
    for i in range(1, len(p) - 2):
        p0, p1, p2, p3 = p[i - 1], p[i], p[i + 1], p[i + 2]
        t0 = 0.0
        t1 = t0 + np.linalg.norm(p1 - p0) ** 0.5
        t2 = t1 + np.linalg.norm(p2 - p1) ** 0.5
        t3 = t2 + np.linalg.norm(p3 - p2) ** 0.5
        t = t1 + u * (t2 - t1)
        a1 = (t1 - t) / (t1 - t0) * p0 + (t - t0) / (t1 - t0) * p1
        a2 = (t2 - t) / (t2 - t1) * p1 + (t - t1) / (t2 - t1) * p2
        a3 = (t3 - t) / (t3 - t2) * p2 + (t - t2) / (t3 - t2) * p3
        b1 = (t2 - t) / (t2 - t0) * a1 + (t - t0) / (t2 - t0) * a2
        b2 = (t3 - t) / (t3 - t1) * a2 + (t - t1) / (t3 - t1) * a3
        out.append((t2 - t) / (t2 - t1) * b1 + (t - t1) / (t2 - t1) * b2)
    out.append(p[-2][None])
    return np.vstack(out)


def resample_by_arclength(curve: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` mm along a polyline, and their arc lengths."""
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s_new = np.arange(0.0, s[-1], step)
    return np.stack([np.interp(s_new, s, curve[:, k]) for k in range(3)], axis=1), s_new


def smooth_polyline(points: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along a polyline (index units), ends held in place by reflection."""
    if sigma <= 0:
        return points.copy()
    radius = int(3 * sigma) + 1
    k = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    k /= k.sum()
    padded = np.pad(points, ((radius, radius), (0, 0)), mode="reflect")
    return np.stack([np.convolve(padded[:, i], k, mode="valid") for i in range(points.shape[1])], axis=1)


def parallel_transport_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tangent and two normals per point that do not twist: the angle around the lumen stays meaningful."""
    tangent = np.gradient(points, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    n1 = np.zeros_like(points)
    seed = np.array([0.0, 0.0, 1.0]) if abs(tangent[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = seed - tangent[0] * (seed @ tangent[0])
    n1[0] = n / np.linalg.norm(n)
    for i in range(1, len(points)):
        n = n1[i - 1] - tangent[i] * (n1[i - 1] @ tangent[i])
        n1[i] = n / np.linalg.norm(n)
    n2 = np.cross(tangent, n1)
    return tangent, n1, n2


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis)
    x, y, z = axis
    c, s, C = np.cos(angle), np.sin(angle), 1 - np.cos(angle)
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def look_rotation(forward: np.ndarray, up_hint: np.ndarray) -> np.ndarray:
    """Camera-to-world rotation of an OpenCV camera (x right, y down, z forward)."""
    z = forward / np.linalg.norm(forward)
    x = np.cross(-up_hint, z)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = translation
    return pose


def angle_between_rotations(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a.T @ b) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


@dataclass(frozen=True)
class FisheyeCamera:
    """Equidistant fisheye (Kannala-Brandt with k = 0): image radius = f * angle off the axis.

    Endoscopes see 120-140 degrees; a pinhole model would waste most pixels on the rim.
    """

    width: int
    height: int
    f: float
    cx: float
    cy: float

    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float) -> FisheyeCamera:
        half_diag = 0.5 * np.hypot(width, height)
        return cls(width, height, half_diag / np.radians(fov_deg / 2), width / 2 - 0.5, height / 2 - 0.5)

    def ray_directions(self) -> np.ndarray:
        """(H, W, 3) unit rays in the camera frame."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return self.unproject(np.stack([u, v], axis=-1))

    def unproject(self, uv: np.ndarray) -> np.ndarray:
        x = (uv[..., 0] - self.cx) / self.f
        y = (uv[..., 1] - self.cy) / self.f
        theta = np.hypot(x, y)
        phi = np.arctan2(y, x)
        st = np.sin(theta)
        return np.stack([st * np.cos(phi), st * np.sin(phi), np.cos(theta)], axis=-1)

    def project(self, xyz: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points -> (N, 2) pixels (points behind the camera land off-image)."""
        r = np.hypot(xyz[:, 0], xyz[:, 1])
        theta = np.arctan2(r, xyz[:, 2])
        scale = np.where(r > 1e-12, self.f * theta / np.maximum(r, 1e-12), 0.0)
        return np.stack([self.cx + scale * xyz[:, 0], self.cy + scale * xyz[:, 1]], axis=1)

    def to_dict(self) -> dict:
        return {"model": "kannala_brandt", "width": self.width, "height": self.height, "fx": self.f,
                "fy": self.f, "cx": self.cx, "cy": self.cy, "k": [0.0, 0.0, 0.0, 0.0]}
