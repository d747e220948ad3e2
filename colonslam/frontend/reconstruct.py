"""Metric reconstruction of one submap with pycolmap, from our own keypoints and verified matches.

The tracker already holds XFeat keypoints and essential-matrix inliers between consecutive
keyframes; each keyframe is also matched with the next few (``window``) for longer tracks. These
go straight into a COLMAP database (keypoints, matches and two-view geometries), so COLMAP's
incremental mapper only initialises from a pair, registers, triangulates and bundle-adjusts:
nothing is re-extracted or re-matched. The intrinsics stay fixed (a known camera) unless asked.

The result is in the submap's own frame: the first registered keyframe at the origin, COLMAP's
arbitrary monocular scale. A submap COLMAP cannot start keeps its keyframes without poses.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import cv2  # noqa: F401  -- before pycolmap
import numpy as np

from colonslam.frontend.camera import colmap_camera
from colonslam.frontend.config import ReconstructionConfig
from colonslam.frontend.tracking import SubmapTrack, Verified, Verifier
from colonslam.io.model import Camera


@dataclass
class Reconstruction:
    poses: dict[int, np.ndarray]  # keyframe position -> T_submap_cam (4x4)
    points: np.ndarray  # (N, 3) float32 in the submap frame
    colors: np.ndarray  # (N, 3) uint8
    status: str  # "reconstructed" | a short reason it was not
    reprojection_px: float | None = None
    pairs: int = 0
    seconds: float = 0.0  # all of it
    matching_seconds: float = 0.0  # the extra keyframe pairs (the rest is COLMAP)
    observations: dict[int, int] = field(default_factory=dict)  # keyframe position -> observed points

    @property
    def ok(self) -> bool:
        return self.status == "reconstructed"


def extra_pairs(track: SubmapTrack, verify: Verifier, window: int,
                known: Mapping[tuple[int, int], Verified] | None = None) -> dict[tuple[int, int], Verified]:
    """Verified matches of each keyframe with the ``window`` keyframes after it (tracking gave i, i+1).

    ``known``: pairs matched already, by the two keyframes' input frame indices (the same result)."""
    pairs = dict(track.pairs)
    known = known or {}
    kfs = track.keyframes
    for i in range(len(kfs)):
        for j in range(i + 1, min(len(kfs), i + 1 + window)):
            if (i, j) not in pairs:
                found = known.get((kfs[i].index, kfs[j].index))
                pairs[(i, j)] = found if found is not None else verify(kfs[i].features, kfs[j].features)
    return pairs


def mapper_options(config: ReconstructionConfig):
    import pycolmap

    options = pycolmap.IncrementalPipelineOptions()
    options.min_num_matches = config.min_inliers
    options.min_model_size = 3
    options.multiple_models = True
    options.extract_colors = True
    options.num_threads = config.threads
    options.random_seed = config.seed
    options.ba_refine_focal_length = config.refine_focal
    options.ba_refine_principal_point = False
    options.ba_refine_extra_params = False
    mapper = options.mapper
    mapper.init_min_num_inliers = config.init_min_inliers
    mapper.init_min_tri_angle = config.init_min_tri_angle_deg
    mapper.init_max_forward_motion = config.init_max_forward_motion
    mapper.abs_pose_min_num_inliers = max(12, config.min_inliers)
    mapper.filter_min_tri_angle = config.min_tri_angle_deg
    mapper.filter_max_reproj_error = config.max_reprojection_px
    mapper.num_threads = config.threads
    mapper.random_seed = config.seed
    options.triangulation.min_angle = config.min_tri_angle_deg
    options.triangulation.random_seed = config.seed
    return options


def reconstruct_submap(track: SubmapTrack, names: list[str], image_dir: Path, camera: Camera, verify: Verifier,
                       config: ReconstructionConfig,
                       known: Mapping[tuple[int, int], Verified] | None = None) -> Reconstruction:
    """Poses and points of one submap; ``names[i]`` is keyframe i's image file inside ``image_dir``
    (``known``: keyframe pairs matched ahead, as for ``extra_pairs``)."""
    import pycolmap

    start = time.perf_counter()
    pairs = {k: v for k, v in extra_pairs(track, verify, config.window, known).items()
             if v.inliers >= config.min_inliers}
    matching = time.perf_counter() - start
    empty = np.zeros((0, 3), np.float32)
    if not pairs:
        return Reconstruction({}, empty, empty.astype(np.uint8), "no keyframe pair with enough matches",
                              seconds=time.perf_counter() - start)
    with tempfile.TemporaryDirectory(prefix="colonslam-colmap-") as tmp:
        database_path = Path(tmp) / "database.db"
        db = pycolmap.Database.open(str(database_path))
        try:
            camera_id = db.write_camera(colmap_camera(camera))
            ids = []
            for kf, name in zip(track.keyframes, names):
                image_id = db.write_image(pycolmap.Image(name=name, camera_id=camera_id))
                db.write_keypoints(image_id, (kf.features.keypoints + 0.5).astype(np.float32))  # COLMAP: centres at +0.5
                ids.append(image_id)
            for (i, j), v in pairs.items():
                matches = v.matches.astype(np.uint32)
                db.write_matches(ids[i], ids[j], matches)
                geometry = pycolmap.TwoViewGeometry()
                geometry.config = pycolmap.TwoViewGeometryConfiguration.CALIBRATED
                geometry.inlier_matches = matches
                db.write_two_view_geometry(ids[i], ids[j], geometry)
        finally:
            db.close()
        out = Path(tmp) / "sparse"
        out.mkdir()
        models = pycolmap.incremental_mapping(str(database_path), str(image_dir), str(out), mapper_options(config))
    seconds = time.perf_counter() - start
    if not models:
        return Reconstruction({}, empty, empty.astype(np.uint8), "COLMAP found no initial pair", pairs=len(pairs),
                              seconds=seconds)
    model = max(models.values(), key=lambda r: (r.num_reg_images(), r.num_points3D()))
    result = _convert(model, names, config, len(pairs), seconds)
    result.matching_seconds = matching
    return result


def _convert(model, names: list[str], config: ReconstructionConfig, pairs: int, seconds: float) -> Reconstruction:
    position = {name: i for i, name in enumerate(names)}
    world_from_cam: dict[int, np.ndarray] = {}
    for image in model.images.values():
        if image.has_pose:
            pose = np.eye(4)
            pose[:3, :4] = image.cam_from_world().matrix()
            world_from_cam[position[image.name]] = np.linalg.inv(pose)
    keep = [p for p in model.points3D.values()
            if p.track.length() >= config.min_track_length and p.error <= config.max_reprojection_px]
    xyz = np.array([p.xyz for p in keep], np.float64).reshape(-1, 3)
    rgb = np.array([p.color for p in keep], np.uint8).reshape(-1, 3)
    observations: dict[int, int] = {}
    image_position = {image_id: position[image.name] for image_id, image in model.images.items()}
    for p in keep:
        for element in p.track.elements:
            k = image_position[element.image_id]
            observations[k] = observations.get(k, 0) + 1
    origin = np.linalg.inv(world_from_cam[min(world_from_cam)])  # first registered keyframe at the origin
    poses = {k: origin @ v for k, v in sorted(world_from_cam.items())}
    points = (xyz @ origin[:3, :3].T + origin[:3, 3]).astype(np.float32)
    errors = [p.error for p in keep]
    status = "reconstructed" if len(poses) >= 2 and len(points) else "too few registered keyframes"
    return Reconstruction(poses, points, rgb, status, float(np.mean(errors)) if errors else None, pairs, seconds,
                          observations)
