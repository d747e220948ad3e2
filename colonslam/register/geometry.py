"""The geometry registration needs: camera rays for the sequence's camera, a robust size, and Sim(3) fits.

Endoscope cameras are fisheyes seeing well over 90 degrees off the axis at the rim, where a pinhole
undistortion has no answer, so keypoints are turned into unit rays (Kannala-Brandt inverted by
Newton steps) rather than normalised image coordinates.
"""

from __future__ import annotations

import numpy as np

from colonslam.io.model import Camera


def _theta_d(theta: np.ndarray, k: np.ndarray) -> np.ndarray:
    t2 = theta * theta
    return theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


def _coefficients(camera: Camera) -> np.ndarray:
    return np.array((list(camera.k) + [0.0] * 4)[:4], np.float64)


def pixel_rays(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """(N, 2) pixels -> (N, 3) unit rays in the camera frame (z forward, pixel centres at integers)."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    mx, my = (uv[:, 0] - camera.cx) / camera.fx, (uv[:, 1] - camera.cy) / camera.fy
    if camera.model != "kannala_brandt":
        rays = np.stack([mx, my, np.ones_like(mx)], axis=1)
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)
    k = _coefficients(camera)
    theta_d = np.hypot(mx, my)
    theta = theta_d.copy()
    if np.any(k):
        for _ in range(8):
            t2 = theta * theta
            derivative = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
            theta = theta - (_theta_d(theta, k) - theta_d) / np.where(np.abs(derivative) > 1e-9, derivative, 1e-9)
    scale = np.where(theta_d > 1e-12, np.sin(theta) / np.maximum(theta_d, 1e-12), 1.0)
    return np.stack([mx * scale, my * scale, np.cos(theta)], axis=1)


def project(camera: Camera, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) camera-frame points -> ((N, 2) pixels, (N,) bool: lands inside the image in front of the lens)."""
    p = np.asarray(points_cam, np.float64).reshape(-1, 3)
    r = np.hypot(p[:, 0], p[:, 1])
    if camera.model == "kannala_brandt":
        theta = np.arctan2(r, p[:, 2])
        scale = np.where(r > 1e-12, _theta_d(theta, _coefficients(camera)) / np.maximum(r, 1e-12), 0.0)
        valid = theta < np.radians(150.0)  # within the range where the image radius still grows with the angle
    else:
        z = np.where(p[:, 2] > 1e-9, p[:, 2], 1e-9)
        scale = 1.0 / z
        valid = p[:, 2] > 1e-9
    uv = np.stack([camera.fx * scale * p[:, 0] + camera.cx, camera.fy * scale * p[:, 1] + camera.cy], axis=1)
    inside = valid & (uv[:, 0] > -0.5) & (uv[:, 0] < camera.width - 0.5) & (uv[:, 1] > -0.5) \
        & (uv[:, 1] < camera.height - 0.5)
    return uv, inside


def spread(count: int, keep: int) -> list[int]:
    """``keep`` indices evenly spread over ``range(count)`` (all of them when there are fewer)."""
    if count <= keep:
        return list(range(count))
    return sorted({int(round(x)) for x in np.linspace(0, count - 1, keep)})


def extent(points: np.ndarray) -> float:
    """A submap's size: the diagonal of the box holding the central 90 % of its points on each axis
    (a few outlier points must not double it)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    if len(points) < 2:
        return 0.0
    lo, hi = np.percentile(points, [5, 95], axis=0)
    return float(np.linalg.norm(hi - lo))


def umeyama(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
            ) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity (scale, R, t) with target ~ scale * R @ source + t (Umeyama 1991)."""
    w = np.ones(len(source)) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum()
    mu_s, mu_t = w @ source, w @ target
    xs, xt = source - mu_s, target - mu_t
    cov = (xt * w[:, None]).T @ xs
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1
    rotation = u @ sign @ vt
    var_s = float(w @ np.sum(xs * xs, axis=1))
    scale = float(np.trace(np.diag(d) @ sign) / var_s) if var_s > 0 else 1.0
    return scale, rotation, mu_t - scale * rotation @ mu_s


def sim3_ransac(source: np.ndarray, target: np.ndarray, tolerance: np.ndarray, rng: np.random.Generator,
                iterations: int = 400) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Robust Sim(3) from 3D-3D correspondences: (scale, R, t, inlier mask).

    ``tolerance`` is per correspondence (in target units): a correspondence is an inlier when the
    mapped source lies within it. Minimal samples of three, the best consensus refitted on its
    inliers until the set stops changing. Raises ValueError with fewer than three correspondences.
    """
    n = len(source)
    if n < 3:
        raise ValueError("a similarity needs at least three correspondences")
    best_mask, best_score = np.zeros(n, bool), -1.0
    for _ in range(iterations):
        sample = rng.choice(n, 3, replace=False)
        s_src, s_tgt = source[sample], target[sample]
        if np.linalg.norm(np.cross(s_src[1] - s_src[0], s_src[2] - s_src[0])) < 1e-12:
            continue
        scale, rotation, translation = umeyama(s_src, s_tgt)
        if not np.isfinite(scale) or scale <= 0:
            continue
        error = np.linalg.norm(scale * source @ rotation.T + translation - target, axis=1)
        mask = error < tolerance
        score = float(np.sum(1.0 - (error[mask] / tolerance[mask]) ** 2))  # MSAC-like: closer inliers count more
        if score > best_score:
            best_mask, best_score = mask, score
    if best_mask.sum() < 3:
        return 1.0, np.eye(3), np.zeros(3), np.zeros(n, bool)
    mask = best_mask
    for _ in range(5):
        scale, rotation, translation = umeyama(source[mask], target[mask])
        error = np.linalg.norm(scale * source @ rotation.T + translation - target, axis=1)
        new = error < tolerance
        if new.sum() < 3 or np.array_equal(new, mask):
            break
        mask = new
    scale, rotation, translation = umeyama(source[mask], target[mask])
    return scale, rotation, translation, mask


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle of the rotation taking ``b`` to ``a``, in degrees."""
    cos = (np.trace(a @ b.T) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
