"""Ray-cast colonoscopy frames on the CPU (open3d RaycastingScene) and shade them in numpy.

Light comes from the tip of the scope, so brightness falls with the square of the distance and
the far lumen goes dark by itself. The rest is what makes a frame look like an Olympus frame:
wet, bumpy mucosa (many small specular glints), inter-reflected red light in the shadows,
automatic gain, vignetting, the optics' octagonal black border, slight blur and sensor noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from colonslam.sim.appearance import AppearanceState, apply_fluids
from colonslam.sim.config import RenderConfig
from colonslam.sim.geometry import FisheyeCamera
from colonslam.sim.mesh import MeshChunk
from colonslam.sim.texture import TextureAtlas


@dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    range_mm: np.ndarray  # (H, W) float32 distance along the ray; inf where nothing is hit or outside the optics
    s: np.ndarray  # (H, W) float32 arc length of the wall seen at each pixel; nan where none
    theta: np.ndarray  # (H, W) float32
    segment: np.ndarray  # (H, W) int8, -1 where none


class ChunkScene:
    """A ray-casting scene over one mesh chunk (built once, cast for many poses)."""

    def __init__(self, chunk: MeshChunk):
        self.chunk = chunk
        # everything the shader interpolates, packed for one gather: s, sin, cos, normal, t_s, t_theta
        self.faces = chunk.faces.astype(np.int64)
        self.attributes = np.concatenate([chunk.s[:, None], np.sin(chunk.theta)[:, None], np.cos(chunk.theta)[:, None],
                                          chunk.normals, chunk.tangent_s, chunk.tangent_theta], axis=1).astype(np.float32)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(chunk.vertices)),
                                 o3d.core.Tensor(np.ascontiguousarray(chunk.faces)))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        out = self.scene.cast_rays(o3d.core.Tensor(rays))
        return out["t_hit"].numpy(), out["primitive_ids"].numpy(), out["primitive_uvs"].numpy()


def octagon_mask(width: int, height: int, cut: tuple[float, float], supersample: int = 4) -> np.ndarray:
    """Soft (0..1) field-of-view mask with the corners cut like the Olympus scopes' border."""
    w, h = width * supersample, height * supersample
    cx, cy = cut[0] * w, cut[1] * h
    poly = np.array([[cx, 0], [w - cx, 0], [w, cy], [w, h - cy], [w - cx, h], [cx, h], [0, h - cy], [0, cy]],
                    np.int32)
    big = np.zeros((h, w), np.uint8)
    cv2.fillPoly(big, [poly], 255)
    return cv2.resize(big, (width, height), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0


_LUT_SIZE, _LUT_MAX = 8192, 6.0
# soft shoulder (highlights saturate without hard clipping), then display gamma
_TONE = ((1.0 - np.exp(-1.4 * np.linspace(0, _LUT_MAX, _LUT_SIZE))) ** (1 / 1.9)).astype(np.float32)


class Renderer:
    def __init__(self, camera: FisheyeCamera, config: RenderConfig):
        self.camera = camera
        self.config = config
        self.rays = camera.ray_directions().reshape(-1, 3).astype(np.float32)
        self.mask = octagon_mask(camera.width, camera.height, config.octagon_cut)
        self.inside = (self.mask > 0).ravel()
        self.pixels = np.flatnonzero(self.inside)
        off_axis = np.arccos(np.clip(self.rays[:, 2], -1, 1))
        self.light_profile = (np.cos(np.minimum(off_axis, 1.45)) ** config.vignetting).astype(np.float32)

    def render(self, scene: ChunkScene, pose: np.ndarray, atlas: TextureAtlas, state: AppearanceState,
               rng: np.random.Generator, motion_px: np.ndarray | None = None) -> Frame:
        h, w = self.camera.height, self.camera.width
        hits = self._cast(scene, pose)
        linear, spec = self._shade(hits, atlas, state)
        image = self._expose(linear, spec, hits["pixel"], state.gain)
        image = self._optics(image.reshape(h, w, 3), rng, motion_px)
        idx = hits["pixel"]
        maps = {"range": (hits["t"], np.inf, np.float32), "s": (hits["s"], np.nan, np.float32),
                "theta": (np.mod(hits["theta"], 2 * np.pi), np.nan, np.float32),
                "segment": (hits["segment"], -1, np.int8)}
        out = {}
        for key, (values, empty, dtype) in maps.items():
            full = np.full(h * w, empty, dtype)
            full[idx] = values
            out[key] = full.reshape(h, w)
        return Frame(rgb=image, range_mm=out["range"], s=out["s"], theta=out["theta"], segment=out["segment"])

    def geometry(self, scene: ChunkScene, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Arc length, angle and distance of the wall behind every pixel that sees it (no shading)."""
        hits = self._cast(scene, pose)
        return hits["s"], np.mod(hits["theta"], 2 * np.pi), hits["t"]

    def _cast(self, scene: ChunkScene, pose: np.ndarray) -> dict:
        """Wall point behind every pixel: distance, surface parameters and tangent frame."""
        idx = self.pixels
        r = pose[:3, :3].astype(np.float32)
        cam = self.rays[idx]
        dirs = cam[:, :1] * r[:, 0] + cam[:, 1:2] * r[:, 1] + cam[:, 2:] * r[:, 2]  # no BLAS threads for 3x3
        t_hit, prim, uvs = scene.cast(np.broadcast_to(pose[:3, 3].astype(np.float32), dirs.shape), dirs)
        hit = np.isfinite(t_hit)
        idx, dirs, t_hit, prim, uvs = idx[hit], dirs[hit], t_hit[hit], prim[hit], uvs[hit]
        tri = np.take(scene.faces, prim, axis=0)
        u, v = uvs[:, :1], uvs[:, 1:]
        att = scene.attributes
        values = np.take(att, tri[:, 0], axis=0) * (1 - u - v)
        values += np.take(att, tri[:, 1], axis=0) * u
        values += np.take(att, tri[:, 2], axis=0) * v
        corner = np.where(u[:, 0] > 0.5, 1, np.where(v[:, 0] > 0.5, 2, 0))
        return {"pixel": idx, "dir": dirs, "t": t_hit, "s": values[:, 0],
                "theta": np.arctan2(values[:, 1], values[:, 2]), "normal": _unit(values[:, 3:6]),
                "t_s": values[:, 6:9], "t_theta": values[:, 9:12],
                "segment": scene.chunk.segment[tri[np.arange(len(tri)), corner]]}

    def _shade(self, hits: dict, atlas: TextureAtlas, state: AppearanceState) -> tuple[np.ndarray, np.ndarray]:
        """Linear radiance (N, 3) of diffuse + inter-reflected light, and the specular term (N,)."""
        cfg = self.config
        to_light = -hits["dir"]
        normal, t_hit = hits["normal"], hits["t"]
        facing = np.einsum("ij,ij->i", normal, to_light)
        normal = normal * np.sign(facing + 1e-9)[:, None]
        cos_i = np.abs(facing)
        footprint = t_hit / np.float32(self.camera.f) / np.maximum(cos_i, 0.25)
        albedo, surface = atlas.sample(hits["s"], hits["theta"], footprint)
        gloss = surface[:, 2].copy()
        bump = np.full(len(t_hit), cfg.bump, np.float32)
        albedo, gloss, bump, fluid_spec = apply_fluids(state, hits["s"], hits["theta"], albedo, gloss, bump)
        gx, gy = (surface[:, 0] - 0.5) * (4.0 * bump), (surface[:, 1] - 0.5) * (4.0 * bump)
        tilt = gx[:, None] * hits["t_s"] + gy[:, None] * hits["t_theta"]
        cos_b = np.clip(np.einsum("ij,ij->i", _unit(normal + tilt), to_light), 0, 1)
        # the mucus film: small mirror-like facets give the scattered white glints of real frames
        cos_m = np.clip(np.einsum("ij,ij->i", _unit(normal + np.float32(cfg.glint_bump) * tilt), to_light), 0, 1)
        falloff = self.light_profile[hits["pixel"]] * np.float32(cfg.light_power * 400.0) / (t_hit * t_hit + 4.0)
        diffuse = albedo * ((0.75 * cos_i + 0.25 * cos_b) * falloff)[:, None]
        bounce = albedo * albedo * (cfg.ambient * np.minimum(1.0, 35.0 / (t_hit + 5.0)))[:, None]
        wet = np.clip(gloss * 1.6 - 0.7, 0, 1)
        spec = cfg.specular * (gloss * cos_b ** cfg.shininess + wet * cfg.glint * cos_m ** (cfg.shininess * 6)
                               + fluid_spec * gloss * cos_b ** (cfg.shininess * 4)) * falloff
        return diffuse + bounce, spec

    def _expose(self, linear: np.ndarray, spec: np.ndarray, pixel: np.ndarray, gain: float) -> np.ndarray:
        """Automatic gain on the diffuse light, the scope's gain drift, then the sensor's tone curve."""
        image = np.zeros((self.camera.height * self.camera.width, 3), np.float32)
        if len(pixel) == 0:
            return image
        peak = linear.max(axis=1)
        k = int(0.97 * (len(peak) - 1))
        exposure = np.float32(np.clip(1.25 / max(float(np.partition(peak, k)[k]), 1e-3), 0.3, 8.0) * gain)
        radiance = linear * exposure + (spec * exposure)[:, None] * np.array([1.0, 0.97, 0.94], np.float32)
        code = np.minimum((radiance * (_LUT_SIZE / _LUT_MAX)).astype(np.int32), _LUT_SIZE - 1)
        image[pixel] = _TONE[code]
        return image

    def _optics(self, image: np.ndarray, rng: np.random.Generator, motion_px: np.ndarray | None) -> np.ndarray:
        cfg = self.config
        if motion_px is not None and np.linalg.norm(motion_px) > 0.8:
            image = _motion_blur(image, np.asarray(motion_px, float), cfg.max_motion_blur_px)
        if cfg.blur_sigma_px > 0:
            image = cv2.GaussianBlur(image, (0, 0), cfg.blur_sigma_px)
        sigma = np.float32(cfg.noise_sigma)
        image = image * np.float32(255.0) + (rng.standard_normal(image.shape[:2], np.float32) * sigma)[..., None] \
            * np.array([1.0, 0.8, 0.8], np.float32) + rng.standard_normal(image.shape, np.float32) * (0.5 * sigma)
        mask = self.mask[..., None]
        image = image * mask + cfg.border_grey * (1 - mask)
        return np.clip(image + 0.5, 0, 255).astype(np.uint8)


def _motion_blur(image: np.ndarray, motion: np.ndarray, limit: float) -> np.ndarray:
    length = min(float(np.linalg.norm(motion)), limit)
    size = int(np.ceil(length)) * 2 + 1
    kernel = np.zeros((size, size), np.float32)
    direction = motion / np.linalg.norm(motion)
    for u in np.linspace(-length / 2, length / 2, 4 * size):
        x, y = size // 2 + u * direction[0], size // 2 + u * direction[1]
        kernel[int(round(y)), int(round(x))] += 1
    return cv2.filter2D(image.astype(np.float32), -1, kernel / kernel.sum(), borderType=cv2.BORDER_REPLICATE)


def _unit(v: np.ndarray) -> np.ndarray:
    norm = np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2 + v[..., 2] ** 2)[..., None]
    return v / np.maximum(norm, np.float32(1e-9))
