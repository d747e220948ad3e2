"""The simulator's ground truth for the front end's own submaps: the wall each keyframe saw, places, an oracle.

The simulated SLAM's labels (``sequence/labels.txt`` of a simulated video) are about *its* submaps.
The front end cuts the same video elsewhere, so carrying those labels over by time is only an
approximation, and a poor one: two front-end submaps inside one simulated submap need not image
the same wall (a fast pass covers far more than either of them), and front-end submaps
tracked through a stretch the simulated SLAM lost have no simulated submap at all. A metric that
a perfect localizer cannot pass measures the labels, not the map.

So the front end's submaps are labelled exactly as the simulator labels its own: each keyframe's
view of the wall is ray-cast from the video's true camera pose (the frame the keyframe came from)
in the colon deformed as at the submap's mid-time, cut into wall cells (``observed_cells``), and
the covisible pairs follow from the submaps' walls (``derive_places``). The same cells give the ``Knowledge`` a perfect localizer uses
(``colonslam.evaluation.oracle``), so the map's figures can be set beside their ceiling.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from colonslam.errors import SequenceError
from colonslam.evaluation.oracle import Knowledge
from colonslam.io.model import CovisibilityLabels, Sequence
from colonslam.sim.config import GroundTruthConfig
from colonslam.sim.groundtruth import Places, derive_places, keyframe_covisibility, observed_cells


@dataclass
class FrontendTruth:
    """Ground truth of a front-end sequence cut from a simulated video."""

    places: Places  # the submaps' walls, overlap and places, as the simulator derives them
    labels: CovisibilityLabels  # what labels.txt would say for these submaps
    knowledge: Knowledge  # what a perfect localizer knows about these keyframes


def frontend_truth(truth: dict, sequence: Sequence, ground_truth: GroundTruthConfig | None = None) -> FrontendTruth:
    """Label ``sequence`` (the front end's output on the video whose ``ground_truth/video.json`` is
    ``truth``) from the wall its keyframes saw. Keyframe frames are the video's frame numbers."""
    from colonslam.sim.geometry import FisheyeCamera
    from colonslam.sim.render import Renderer
    from colonslam.sim.simulate import submap_scene
    from colonslam.sim.video import video_world

    config, world, deformation = video_world(truth)
    gt = ground_truth or config.ground_truth
    frames = truth["frames"]
    poses = np.asarray(frames["T_world_cam"], float).reshape(-1, 4, 4)
    along = SimpleNamespace(s=np.asarray(frames["centerline_s"], float), t=np.asarray(frames["t"], float))
    camera = FisheyeCamera.from_fov(config.render.width, config.render.height, config.render.fov_deg)
    renderer = Renderer(camera, config.render)
    if [s.id for s in sequence.submaps] != list(range(len(sequence.submaps))):
        raise SequenceError(sequence.root, "submap ids are not 0..n-1 in order")
    observed, owner, spans, camera_s, index = [], [], [], [], {}
    for position, submap in enumerate(sequence.submaps):
        video_frames = np.array([kf.frame for kf in submap.keyframes], int)
        if len(video_frames) == 0 or video_frames.min() < 0 or video_frames.max() >= len(poses):
            raise SequenceError(sequence.root / submap.name, "keyframe frame numbers outside the simulated video")
        scene, _ = submap_scene(world, along, video_frames, config.render, deformation)
        for kf in submap.keyframes:
            s, theta, range_mm = renderer.geometry(scene, poses[kf.frame])
            index[(kf.image_path.parent.parent.name, kf.image_path.name)] = len(observed)
            observed.append(observed_cells(s, theta, range_mm, gt))
            owner.append(position)
        spans.append((float(along.t[video_frames].min()), float(along.t[video_frames].max())))
        camera_s.append((float(along.s[video_frames].min()), float(along.s[video_frames].max())))
    owner = np.array(owner, int)
    places = derive_places(observed, owner, spans, camera_s, gt)
    knowledge = Knowledge(index, owner, places.overlap, keyframe_covisibility(places.cells), gt.place_threshold,
                          gt.keyframe_threshold)
    return FrontendTruth(places, places.labels, knowledge)

