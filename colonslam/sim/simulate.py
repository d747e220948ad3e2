"""The whole simulation: colon -> trajectory -> simulated SLAM -> rendered keyframes -> sequence folder.

Every random choice draws from a named stream of the seed, so the same seed gives byte-identical
images and labels, and changing one stage (say, the texture) does not reshuffle the others.
"""

from __future__ import annotations

import json
import time
import zlib
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonslam import __version__
from colonslam.config import to_dict
from colonslam.errors import SequenceError
from colonslam.io.atomic import atomic_directory, atomic_write_text
from colonslam.io.images import write_image
from colonslam.io.model import Camera, Keyframe, Sequence, Submap
from colonslam.io.sequence import KEYFRAME_DIR, write_sequence_metadata
from colonslam.sim.anatomy import Centreline, Landmark, build_procedural_colon
from colonslam.sim.appearance import Appearance
from colonslam.sim.config import RenderConfig, SimulationConfig
from colonslam.sim.geometry import FisheyeCamera
from colonslam.sim.groundtruth import (
    GROUND_TRUTH_DIR,
    LabelStatistics,
    derive_places,
    observed_cells,
    write_places,
)
from colonslam.sim.mesh import Deformation, TubeSurface
from colonslam.sim.multimap import (
    cut_submaps,
    detect_tracking_losses,
    random_submap_frame,
    submap_points,
    submap_poses,
)
from colonslam.sim.render import ChunkScene, Renderer
from colonslam.sim.texture import TextureAtlas
from colonslam.sim.trajectory import build_trajectory

Log = Callable[[str], None]


def stream(seed: int, name: str) -> np.random.Generator:
    """An independent generator per (seed, stage name)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


@dataclass
class World:
    """The colon a sequence is simulated in: a surface to render and its centreline."""

    surface: object  # TubeSurface | TriangleSurface: has .chunk(s_lo, s_hi, t, deformation)
    centreline: Centreline
    landmarks: list[Landmark]
    deepest_mm: float  # deepest camera position (inside the cecum)
    source: str
    pole: tuple[float, float] | None = None  # closed end (s, radius) whose texture needs a decal


@dataclass
class SimulationResult:
    root: Path
    num_submaps: int
    num_keyframes: int
    statistics: LabelStatistics
    seconds: float
    render_seconds: float
    timings: dict = field(default_factory=dict)


def procedural_world(config: SimulationConfig, seed: int) -> World:
    colon = build_procedural_colon(config.anatomy, stream(seed, "anatomy"))
    return World(surface=TubeSurface(colon), centreline=colon.centreline, landmarks=colon.landmarks,
                 deepest_mm=colon.centreline.length - 0.9 * colon.cap_mm, source="procedural colon",
                 pole=(colon.centreline.length, colon.cap_mm))


def plan_exploration(config: SimulationConfig, world: World, seed: int, attempts: int = 12):
    """Trajectory, tracking losses and submaps, with exactly the configured number of submaps.

    A plan whose gentle stretches happen to break tracking (a sharp flexure taken too fast) cuts
    more submaps than planned; such plans are redrawn (deterministically), so that profiles
    such as ``paper`` get their exact sizes. After ``attempts`` the closest plan is kept.
    """
    rng = stream(seed, "trajectory")
    best = None
    for _ in range(attempts):
        trajectory = build_trajectory(config.trajectory, world.centreline, rng, world.deepest_mm)
        lost, losses = detect_tracking_losses(trajectory, world.centreline, config.slam)
        plans, dropped = cut_submaps(trajectory, lost, config.slam, stream(seed, "keyframes"))
        miss = abs(len(plans) - config.trajectory.num_submaps)
        if best is None or miss < best[0]:
            best = (miss, trajectory, losses, plans, dropped)
        if miss == 0:
            break
    return best[1:]


def simulate_sequence(out: str | Path, config: SimulationConfig, seed: int, world: World | None = None,
                      overwrite: bool = False, log: Log | None = None) -> SimulationResult:
    """Simulate one sequence into ``out`` (atomically: a failed run leaves nothing behind)."""
    out = Path(out)
    try:
        with atomic_directory(out, overwrite=overwrite) as tmp:
            result = _simulate_into(tmp, config, seed, world, log or (lambda _: None), sequence_name=out.name)
    except FileExistsError:
        raise SequenceError(out, "output folder already exists (choose another or pass --overwrite)") from None
    result.root = out
    return result


@dataclass
class _Studio:
    """Everything needed to film the planned keyframes of one sequence."""

    config: SimulationConfig
    seed: int
    world: World
    trajectory: object
    atlas: TextureAtlas
    appearance: Appearance
    deformation: Deformation
    camera: FisheyeCamera
    renderer: Renderer
    pool: ThreadPoolExecutor | None

    def film(self, frames: np.ndarray) -> list:
        """Render a submap's keyframes in a chunk of wall deformed as at the submap's mid-time."""
        traj = self.trajectory
        scene, (lo, hi) = submap_scene(self.world, traj, frames, self.config.render, self.deformation)
        self.atlas.ensure(lo, hi)

        def one(f: int):
            motion = _image_motion(traj.poses, f, traj.fps, self.camera.f)
            return self.renderer.render(scene, traj.poses[f], self.atlas, self.appearance.state(float(traj.t[f])),
                                        stream(self.seed, f"sensor/{f}"), motion)

        return list(self.pool.map(one, frames)) if self.pool else [one(f) for f in frames]


def submap_scene(world: World, trajectory, frames: np.ndarray, render: RenderConfig, deformation: Deformation
                 ) -> tuple[ChunkScene, tuple[float, float]]:
    """The chunk of wall a submap is filmed in (deformed as at its mid-time) and its arc-length span."""
    s_cam = trajectory.s[frames]
    lo = max(float(s_cam.min()) - render.look_behind_mm, 0.0)
    hi = min(float(s_cam.max()) + render.look_ahead_mm, world.centreline.length)
    return ChunkScene(world.surface.chunk(lo, hi, float(trajectory.t[frames].mean()), deformation)), (lo, hi)


def _simulate_into(root: Path, config: SimulationConfig, seed: int, world: World | None, log: Log,
                   sequence_name: str | None = None) -> SimulationResult:
    start = time.perf_counter()
    timings: dict[str, float] = {}

    def lap(key: str, since: float) -> float:
        now = time.perf_counter()
        timings[key] = timings.get(key, 0.0) + now - since
        return now

    world = world or procedural_world(config, seed)
    line = world.centreline
    mark = lap("anatomy", start)
    trajectory, losses, plans, dropped = plan_exploration(config, world, seed)
    mark = lap("trajectory", mark)
    if not plans:
        raise SequenceError(root, "the simulated exploration produced no submap (check the trajectory settings)")
    log(f"trajectory: {trajectory.num_frames / trajectory.fps:.0f} s of video, {len(losses)} tracking losses, "
        f"{len(plans)} submaps")

    threads = max(1, config.render.threads)
    atlas = TextureAtlas(line.length, config.appearance, stream(seed, "texture"), world.landmarks, pole=world.pole)
    every = np.concatenate([trajectory.s[p.frames] for p in plans])
    atlas.ensure(max(every.min() - config.render.look_behind_mm, 0.0), every.max() + config.render.look_ahead_mm, threads)
    if world.pole and every.max() + config.render.look_ahead_mm > world.pole[0] - world.pole[1]:
        atlas.ensure(atlas.decal_s - 1.6 * world.pole[1], atlas.decal_s + 1.6 * world.pole[1], threads)
    mark = lap("texture", mark)
    camera = FisheyeCamera.from_fov(config.render.width, config.render.height, config.render.fov_deg)
    studio = _Studio(config=config, seed=seed, world=world, trajectory=trajectory, atlas=atlas,
                     appearance=Appearance(line, config.appearance, stream(seed, "fluids")),
                     deformation=Deformation.random(stream(seed, "deformation"), config.appearance.deformation_mm,
                                                    config.appearance.insufflation),
                     camera=camera, renderer=Renderer(camera, config.render),
                     pool=ThreadPoolExecutor(threads) if threads > 1 else None)
    width = max(3, len(str(len(plans) - 1)))
    submaps, gt_keyframes, gt_submaps, cells, spans, camera_s = [], [], [], [], [], []
    slam_rng, point_rng = stream(seed, "submap_frames"), stream(seed, "points")
    try:
        for sid, plan in enumerate(plans):
            name, frames = f"{sid:0{width}d}", plan.frames
            mark = time.perf_counter()
            rendered = studio.film(frames)
            mark = lap("render", mark)
            world_poses = trajectory.poses[frames]
            frame = random_submap_frame(slam_rng, config.slam)
            local = submap_poses(world_poses, frame, config.slam, slam_rng)
            points, colors = submap_points([r.range_mm for r in rendered], [r.rgb for r in rendered], world_poses,
                                           local, frame, camera, config.slam, point_rng)
            mark = lap("points", mark)
            keyframes = _write_keyframes(root / name / KEYFRAME_DIR, frames, rendered, local, trajectory)
            if config.ground_truth.write_depth:
                _write_depth(root / GROUND_TRUTH_DIR / "depth" / name, keyframes, rendered)
            mark = lap("write", mark)
            submaps.append(Submap(id=sid, name=name, keyframes=keyframes, points=points, colors=colors))
            gt_keyframes += [_keyframe_truth(sid, name, kf, r, trajectory, line, camera)
                             for kf, r in zip(keyframes, rendered)]
            seen = [observed_cells(r.s, r.theta, r.range_mm, config.ground_truth) for r in rendered]
            cells += seen
            spans.append((float(trajectory.t[frames[0]]), float(trajectory.t[frames[-1]])))
            s_cam = trajectory.s[frames]
            camera_s.append((float(s_cam.min()), float(s_cam.max())))
            gt_submaps.append({"id": sid, "name": name, "submap_from_world": frame.to_dict(),
                               "phase": trajectory.phase[frames[len(frames) // 2]],
                               "first_frame": int(plan.run[0]), "last_frame": int(plan.run[1]),
                               "t_start": spans[-1][0], "t_end": spans[-1][1],
                               "centerline_s": [round(float(s_cam.min()), 3), round(float(s_cam.max()), 3)],
                               "segments": sorted({line.segment_at(float(x)) for x in s_cam}),
                               "observed_cells": len(np.unique(np.concatenate([ids for ids, _ in seen]))),
                               "num_points": len(points)})
            lap("ground_truth", mark)
            log(f"submap {sid + 1}/{len(plans)}: {len(frames)} keyframes, {len(points)} points")
    finally:
        if studio.pool:
            studio.pool.shutdown()

    places = derive_places(cells, np.array([k["submap"] for k in gt_keyframes]), spans, camera_s,
                           config.ground_truth)
    sequence = Sequence(name=sequence_name or root.name, root=root, submaps=submaps, camera=Camera(**camera.to_dict()),
                        fps=trajectory.fps, labels=places.labels,
                        source=f"colonslam {__version__} simulate: profile {config.profile}, seed {seed}, {world.source}")
    write_sequence_metadata(sequence, root)
    _write_ground_truth(root / GROUND_TRUTH_DIR, config, seed, world, trajectory, losses, dropped, gt_keyframes,
                        gt_submaps)
    write_places(root / GROUND_TRUTH_DIR, places, config.ground_truth)
    seconds = time.perf_counter() - start
    timings["total"] = seconds
    return SimulationResult(root=root, num_submaps=len(submaps), num_keyframes=len(gt_keyframes),
                            statistics=places.statistics, seconds=seconds, render_seconds=timings["render"], timings=timings)


def _write_keyframes(folder: Path, frames: np.ndarray, rendered: list, local: np.ndarray, trajectory) -> list[Keyframe]:
    folder.mkdir(parents=True)
    keyframes = []
    for f, r, pose in zip(frames, rendered, local):
        path = folder / f"f_{int(f):07d}.png"
        write_image(path, r.rgb)
        keyframes.append(Keyframe(image_path=path, frame=int(f), timestamp=round(float(trajectory.t[f]), 4), pose=pose))
    return keyframes


def _keyframe_truth(sid: int, name: str, kf: Keyframe, rendered, trajectory, line: Centreline,
                    camera: FisheyeCamera) -> dict:
    f = kf.frame
    seen = rendered.segment[camera.height // 2, camera.width // 2]
    s = float(trajectory.s[f])
    return {"submap": sid, "submap_name": name, "image": kf.name, "frame": f, "t": kf.timestamp,
            "T_world_cam": np.round(trajectory.poses[f], 6).tolist(), "segment": line.segment_at(s),
            "segment_seen": line.segments[seen][0] if seen >= 0 else None, "centerline_s": round(s, 3),
            "centerline_point": np.round(line.point(s), 3).tolist(), "phase": trajectory.phase[f]}


def _image_motion(poses: np.ndarray, f: int, fps: float, focal: float, exposure: float = 1 / 50) -> np.ndarray:
    """Pixel displacement at the image centre during the exposure (rotation dominates in an endoscope)."""
    g = min(f + 1, len(poses) - 1)
    a, b = poses[max(g - 1, 0)], poses[g]
    rel = a[:3, :3].T @ b[:3, :3]
    omega = np.array([rel[2, 1] - rel[1, 2], rel[0, 2] - rel[2, 0], rel[1, 0] - rel[0, 1]]) / 2 * fps
    velocity = a[:3, :3].T @ (b[:3, 3] - a[:3, 3]) * fps
    du = focal * exposure * (omega[1] + velocity[0] / 20.0)
    dv = focal * exposure * (-omega[0] + velocity[1] / 20.0)
    return np.array([du, dv])


def _write_depth(folder: Path, keyframes: list[Keyframe], rendered: list) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for kf, r in zip(keyframes, rendered):
        depth = np.where(np.isfinite(r.range_mm), np.clip(r.range_mm * 100.0, 0, 65535), 0).astype(np.uint16)
        write_image(folder / kf.image_path.name, depth)  # not cv2.imwrite: it crashes on non-UTF-8 paths


def _json(path: Path, data) -> None:
    atomic_write_text(path, json.dumps(data, separators=(",", ":")) + "\n")


def _write_ground_truth(folder: Path, config: SimulationConfig, seed: int, world: World, trajectory, losses, dropped,
                        keyframes, submaps) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    centre = world.centreline.to_dict()
    centre["landmarks"] = [lm.to_dict() for lm in world.landmarks]
    centre["source"] = world.source
    _json(folder / "centerline.json", centre)
    _json(folder / "keyframes.json", keyframes)
    _json(folder / "submaps.json", submaps)
    _json(folder / "tracking.json", {
        "fps": trajectory.fps, "num_frames": trajectory.num_frames,
        "losses": [loss.to_dict() for loss in losses],
        "dropped_short_runs": [{"first_frame": a, "last_frame": b} for a, b in dropped],
        "camera_s": np.round(trajectory.s, 2).tolist(),
        "camera_position": np.round(trajectory.poses[:, :3, 3], 2).tolist()})
    _json(folder / "simulation.json", {"seed": seed, "profile": config.profile, "colonslam_version": __version__,
                                       "world": world.source, "config": to_dict(config)})
