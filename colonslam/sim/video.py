"""A continuous simulated colonoscopy video, with the events that break tracking and their ground truth.

The simulator's sequences hold only what a metric SLAM kept (keyframes of tracked stretches). To
measure a video front end we need the video itself: every frame of the same trajectory, rendered
at a chosen frame rate, with what makes a real tracker fail drawn into the frames where the
simulated SLAM loses track (strong motion blur for fast motion and scope twists, a defocused
red-out for wall contact, a water film with bubbles for fluid on the lens). Beside the video we
write when tracking is possible (per frame), the camera's world pose per frame, and the simulated
multi-map SLAM's own sequence of the same exploration (its submaps and covisibility labels), so
that a front end's submaps can be scored against both.

Output folder::

    video.mp4 | frames/f_000000.png ...   the video (mp4 or a frame folder)
    camera.json                           its calibration (equidistant fisheye), for ``colonslam video --camera``
    ground_truth/video.json               per frame: time, trackable, cause, pose; losses; boundaries
    sequence/                             the simulated SLAM's sequence (labels.txt, ground_truth/)
"""

from __future__ import annotations

import dataclasses
import json
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from colonslam import __version__
from colonslam.config import to_dict
from colonslam.errors import ConfigError, SequenceError
from colonslam.io.atomic import atomic_directory, atomic_write_text
from colonslam.io.images import write_image
from colonslam.io.jsonfile import read_json
from colonslam.sim.config import SimulationConfig
from colonslam.sim.geometry import FisheyeCamera
from colonslam.sim.mesh import Deformation
from colonslam.sim.multimap import detect_tracking_losses
from colonslam.sim.render import ChunkScene, Renderer
from colonslam.sim.texture import TextureAtlas

VIDEO_TRUTH = "video.json"
FRAME_DIR = "frames"
Log = Callable[[str], None]


@dataclass
class VideoConfig:
    fps: float = 25.0  # frames per second of the video (samples the simulated trajectory)
    format: Literal["frames", "mp4"] = "frames"
    exposure_s: float = 1 / 30  # motion blur follows the camera's motion during the exposure
    loss_blur: float = 0.12  # motion-blur length inside a fast-motion / twist loss, fraction of the width
    contact_blur: float = 0.05  # defocus sigma at wall contact, fraction of the width
    film_blur: float = 0.02  # water film on the lens, fraction of the width
    bubbles: int = 45  # bubbles on the lens at full strength
    ramp_s: float = 0.15  # events build up and fade over this long at the ends of a loss
    chunk_s: float = 1.0  # the wall mesh is rebuilt (deformed for the time) every this many seconds
    mp4_codec: str = "mp4v"
    sequence: bool = True  # also write the simulated SLAM's sequence of the same exploration


@dataclass
class VideoResult:
    root: Path
    num_frames: int
    seconds: float
    losses: int
    boundaries: int


def stream(seed: int, name: str) -> np.random.Generator:
    """The simulator's named random streams (same derivation as ``colonslam.sim.simulate``)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def video_frames(trajectory_fps: float, num_trajectory_frames: int, fps: float) -> np.ndarray:
    """Trajectory frame shown by each video frame (nearest in time)."""
    duration = (num_trajectory_frames - 1) / trajectory_fps
    times = np.arange(int(np.floor(duration * fps)) + 1) / fps
    return np.minimum(np.rint(times * trajectory_fps).astype(int), num_trajectory_frames - 1)


def event_strength(lost: np.ndarray, ramp_frames: float) -> np.ndarray:
    """0 where tracking works, rising to 1 within ``ramp_frames`` of the inside of each loss."""
    n = len(lost)
    strength = np.zeros(n)
    i = 0
    while i < n:
        if not lost[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and lost[j + 1]:
            j += 1
        k = np.arange(i, j + 1)
        edge = np.minimum(k - i + 1, j - k + 1) / max(ramp_frames, 1.0)
        strength[i:j + 1] = np.clip(edge, 0.5, 1.0)  # even the first lost frame is visibly degraded
        i = j + 1
    return strength


def image_motion(poses: np.ndarray, i: int, fps: float, focal: float, exposure: float,
                 depth_mm: float = 20.0) -> np.ndarray:
    """Pixel displacement at the image centre during the exposure (rotation plus parallax of the wall)."""
    i = min(max(i, 1), len(poses) - 1)
    a, b = poses[max(i - 1, 0)], poses[i]
    rel = a[:3, :3].T @ b[:3, :3]
    omega = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]) / 2 * fps
    velocity = a[:3, :3].T @ (b[:3, 3] - a[:3, 3]) * fps
    return focal * exposure * np.array([omega[1] + velocity[0] / depth_mm, -omega[0] + velocity[1] / depth_mm])


@dataclass
class LensEvents:
    """Draws the event of a lost frame onto a rendered image (numpy + OpenCV only)."""

    config: VideoConfig
    mask: np.ndarray  # (H, W) field of view, 0..1
    border_grey: int
    seed: int
    _bubbles: dict = field(default_factory=dict)

    def apply(self, rgb: np.ndarray, cause: str | None, strength: float, loss_id: int, t: float) -> np.ndarray:
        if not cause or strength <= 0:
            return rgb
        w = rgb.shape[1]
        image = rgb.astype(np.float32)
        if cause == "wall_contact":  # the tip touches the mucosa: out of focus, flooded with red light
            image = cv2.GaussianBlur(image, (0, 0), max(0.5, strength * self.config.contact_blur * w))
            red = np.array([235.0, 95.0, 80.0], np.float32)
            image = image * (1 - 0.75 * strength) + red * (0.75 * strength) * (0.6 + 0.4 * image / 255.0)
        elif cause == "fluid_on_lens":
            image = cv2.GaussianBlur(image, (0, 0), max(0.5, strength * self.config.film_blur * w))
            image = self._draw_bubbles(image, strength, loss_id, t)
        return self._reframe(image)

    def _draw_bubbles(self, image: np.ndarray, strength: float, loss_id: int, t: float) -> np.ndarray:
        h, w = image.shape[:2]
        if loss_id not in self._bubbles:
            rng = stream(self.seed, f"video/bubbles/{loss_id}")
            n = self.config.bubbles
            self._bubbles[loss_id] = (rng.uniform(0, 1, (n, 2)), rng.uniform(0.02, 0.11, n), rng.normal(0, 0.05, (n, 2)))
        centres, radii, drift = self._bubbles[loss_id]
        count = round(strength * len(radii))
        ring = np.zeros((h, w), np.float32)
        body = np.zeros((h, w), np.float32)
        for (cx, cy), r, (dx, dy) in zip(centres[:count], radii[:count], drift[:count]):
            centre = (int(((cx + dx * t) % 1) * w * 16), int(((cy + dy * t) % 1) * h * 16))
            radius = int(r * w * 16)
            cv2.circle(body, centre, radius, 1.0, -1, cv2.LINE_AA, shift=4)
            cv2.circle(ring, centre, radius, 1.0, max(1, int(r * w * 0.18)), cv2.LINE_AA, shift=4)
            glint = (centre[0] - radius // 3, centre[1] - radius // 3)
            cv2.circle(ring, glint, max(16, radius // 6), 1.0, -1, cv2.LINE_AA, shift=4)
        body = np.clip(body, 0, 1)[..., None]
        ring = np.clip(ring, 0, 1)[..., None]
        image = image * (1 - 0.35 * body) + 0.35 * body * np.array([225.0, 205.0, 195.0], np.float32)
        return image * (1 - 0.9 * ring) + 0.9 * ring * 250.0

    def _reframe(self, image: np.ndarray) -> np.ndarray:
        mask = self.mask[..., None]
        return np.clip(image * mask + self.border_grey * (1 - mask) + 0.5, 0, 255).astype(np.uint8)


class VideoSink:
    """Frames to an mp4 file or to numbered PNGs; both inside the (temporary) output folder."""

    def __init__(self, root: Path, config: VideoConfig, size: tuple[int, int]):
        self.root, self.config, self.count = root, config, 0
        self.writer = None
        if config.format == "mp4":
            self.writer = cv2.VideoWriter(str(root / "video.mp4"), cv2.VideoWriter_fourcc(*config.mp4_codec),
                                          config.fps, size)
            if not self.writer.isOpened():
                raise SequenceError(root / "video.mp4", f"OpenCV cannot write mp4 with codec {config.mp4_codec!r}; "
                                                        f"use --format frames")
        else:
            (root / FRAME_DIR).mkdir()

    @property
    def relative_path(self) -> str:
        return "video.mp4" if self.writer is not None else FRAME_DIR

    def write(self, rgb: np.ndarray) -> None:
        if self.writer is not None:
            self.writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        else:
            write_image(self.root / FRAME_DIR / f"f_{self.count:06d}.png", rgb)
        self.count += 1

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()


def simulate_video(out: str | Path, config: SimulationConfig, seed: int, video: VideoConfig | None = None,
                   overwrite: bool = False, log: Log | None = None) -> VideoResult:
    """Render the whole trajectory of ``seed`` as a video into ``out`` (atomically)."""
    from colonslam.sim.simulate import (
        plan_exploration,
        procedural_world,
        simulate_sequence,
    )

    video = video or VideoConfig()
    log = log or (lambda _: None)
    out = Path(out)
    if not 0 < video.fps < float("inf"):
        raise ConfigError("fps", f"the video's frame rate must be a positive number, got {video.fps}")
    try:
        with atomic_directory(out, overwrite=overwrite) as tmp:
            world = procedural_world(config, seed)
            trajectory, losses, plans, _dropped = plan_exploration(config, world, seed)
            lost, _ = detect_tracking_losses(trajectory, world.centreline, config.slam)
            frames = video_frames(trajectory.fps, trajectory.num_frames, video.fps)
            log(f"video: {len(frames)} frames at {video.fps:g} fps ({len(frames) / video.fps:.0f} s), "
                f"{len(losses)} tracking losses")
            causes = frame_causes(trajectory.num_frames, losses)
            _render(tmp, config, seed, world, trajectory, lost, causes, frames, video, log)
            truth = video_truth(config, seed, trajectory, losses, plans, lost, causes, frames, video)
            atomic_write_text(tmp / "ground_truth" / VIDEO_TRUTH, json.dumps(truth, separators=(",", ":")) + "\n")
            atomic_write_text(tmp / "camera.json", json.dumps(truth["camera"], indent=1) + "\n")
            if video.sequence:
                log("the simulated SLAM's sequence of the same exploration")
                simulate_sequence(tmp / "sequence", config, seed, world=world)
    except FileExistsError:
        raise SequenceError(out, "output folder already exists (choose another or pass --overwrite)") from None
    return VideoResult(root=out, num_frames=len(frames), seconds=len(frames) / video.fps, losses=len(losses),
                       boundaries=len(truth["boundaries"]))


def _render(root: Path, config: SimulationConfig, seed: int, world, trajectory, lost: np.ndarray,
            causes: list[str | None], frames: np.ndarray, video: VideoConfig, log: Log) -> None:
    render_cfg = dataclasses.replace(config.render, max_motion_blur_px=video.loss_blur * config.render.width * 1.5)
    camera = FisheyeCamera.from_fov(render_cfg.width, render_cfg.height, render_cfg.fov_deg)
    renderer = Renderer(camera, render_cfg)
    from colonslam.sim.appearance import Appearance

    line = world.centreline
    atlas = TextureAtlas(line.length, config.appearance, stream(seed, "texture"), world.landmarks, pole=world.pole)
    appearance = Appearance(line, config.appearance, stream(seed, "fluids"))
    deformation = Deformation.random(stream(seed, "deformation"), config.appearance.deformation_mm,
                                     config.appearance.insufflation)
    events = LensEvents(video, renderer.mask, render_cfg.border_grey, seed)
    strength = event_strength(lost, video.ramp_s * trajectory.fps)
    loss_id = np.cumsum(np.concatenate([[lost[0]], lost[1:] & ~lost[:-1]])) * lost
    sink = VideoSink(root, video, (camera.width, camera.height))
    per_chunk = max(1, round(video.chunk_s * video.fps))
    pool = ThreadPoolExecutor(render_cfg.threads) if render_cfg.threads > 1 else None
    try:
        for start in range(0, len(frames), per_chunk):
            chunk_frames = frames[start:start + per_chunk]
            s_cam = trajectory.s[chunk_frames]
            lo = max(float(s_cam.min()) - render_cfg.look_behind_mm, 0.0)
            hi = min(float(s_cam.max()) + render_cfg.look_ahead_mm, line.length)
            scene = ChunkScene(world.surface.chunk(lo, hi, float(trajectory.t[chunk_frames].mean()), deformation))
            atlas.ensure(lo, hi, max(1, render_cfg.threads))
            if world.pole and hi > world.pole[0] - world.pole[1]:
                atlas.ensure(atlas.decal_s - 1.6 * world.pole[1], atlas.decal_s + 1.6 * world.pole[1])

            def one(f: int, scene=scene) -> np.ndarray:
                motion = image_motion(trajectory.poses, f, trajectory.fps, camera.f, video.exposure_s)
                if causes[f] in ("fast_motion", "scope_twist"):
                    norm = float(np.linalg.norm(motion))
                    direction = motion / norm if norm > 1e-6 else np.array([np.cos(f), np.sin(f)])
                    motion = direction * max(norm, strength[f] * video.loss_blur * camera.width)
                return renderer.render(scene, trajectory.poses[f], atlas, appearance.state(float(trajectory.t[f])),
                                       stream(seed, f"video/sensor/{f}"), motion).rgb

            rendered = list(pool.map(one, chunk_frames)) if pool else [one(f) for f in chunk_frames]
            for f, rgb in zip(chunk_frames, rendered):
                sink.write(events.apply(rgb, causes[f], float(strength[f]), int(loss_id[f]), float(trajectory.t[f])))
            log(f"rendered {min(start + per_chunk, len(frames))}/{len(frames)} frames")
    finally:
        sink.close()
        if pool:
            pool.shutdown()


def frame_causes(num_frames: int, losses) -> list[str | None]:
    """Per trajectory frame, the cause of the loss it lies in (None while tracking works)."""
    causes: list[str | None] = [None] * num_frames
    for loss in losses:
        causes[loss.first_frame:loss.last_frame + 1] = [loss.cause] * (loss.last_frame - loss.first_frame + 1)
    return causes


def video_truth(config: SimulationConfig, seed: int, trajectory, losses, plans, lost: np.ndarray,
                causes: list[str | None], frames: np.ndarray, video: VideoConfig) -> dict:
    """What a front end is scored against: per video frame, and the submap boundaries of the simulated SLAM."""
    fps = trajectory.fps
    runs = [(float(trajectory.t[p.run[0]]), float(trajectory.t[p.run[1]])) for p in plans]
    boundaries = [{"t_start": a[1], "t_end": b[0]} for a, b in pairwise(runs)]
    return {
        "format": "colonslam-video-truth", "version": 1, "colonslam_version": __version__,
        "seed": seed, "profile": config.profile, "config": to_dict(config), "video": to_dict(video),
        "fps": video.fps, "num_frames": len(frames), "trajectory_fps": fps,
        "camera": FisheyeCamera.from_fov(config.render.width, config.render.height, config.render.fov_deg).to_dict(),
        "frames": {"trajectory_frame": frames.tolist(), "t": np.round(frames / fps, 4).tolist(),
                   "trackable": [bool(not lost[f]) for f in frames],
                   "cause": [causes[f] for f in frames],
                   "T_world_cam": np.round(trajectory.poses[frames], 5).reshape(len(frames), 16).tolist(),
                   "centerline_s": np.round(trajectory.s[frames], 3).tolist()},
        "losses": [{"t_start": round(loss.first_frame / fps, 4), "t_end": round(loss.last_frame / fps, 4),
                    "cause": loss.cause} for loss in losses],
        "submaps": [{"t_start": a, "t_end": b} for a, b in runs],
        "boundaries": boundaries,
    }


def read_video_truth(root: str | Path) -> dict:
    path = Path(root) / "ground_truth" / VIDEO_TRUTH
    truth = read_json(path, SequenceError, what="ground-truth file",
                      missing="no video ground truth here (only `colonslam simulate-video` writes it)")
    if not isinstance(truth, dict) or truth.get("format") != "colonslam-video-truth":
        raise SequenceError(path, "not a colonslam video ground-truth file")
    return truth


def video_world(truth: dict):
    """The colon of a simulated video, rebuilt from its ground truth: (settings, world, deformation).

    The wall depends on the world and appearance settings only, so ground-truth settings of another
    version do not matter."""
    from colonslam.config import apply_overrides
    from colonslam.sim.simulate import procedural_world

    seed = int(truth["seed"])
    geometry = {k: v for k, v in truth["config"].items() if k != "ground_truth"}
    config = apply_overrides(SimulationConfig(), geometry, source=VIDEO_TRUTH)
    deformation = Deformation.random(stream(seed, "deformation"), config.appearance.deformation_mm,
                                     config.appearance.insufflation)
    return config, procedural_world(config, seed), deformation


def video_path(root: str | Path, truth: dict | None = None) -> Path:
    """The video file or frame folder inside a simulated-video folder."""
    root = Path(root)
    return root / "video.mp4" if (root / "video.mp4").exists() else root / FRAME_DIR
