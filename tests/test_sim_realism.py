"""The properties that make the simulator worth evaluating on: determinism, change between passes,
submaps that know nothing of the world, consistent geometry, and the CT colon."""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from colonslam.io import read_sequence
from colonslam.sim.appearance import Appearance
from colonslam.sim.geometry import FisheyeCamera, angle_between_rotations, look_rotation, make_pose
from colonslam.sim.groundtruth import read_ground_truth
from colonslam.sim.mesh import Deformation
from colonslam.sim.profiles import profile_config
from colonslam.sim.render import ChunkScene, Renderer
from colonslam.sim.sequences import simulate_profile
from colonslam.sim.simulate import procedural_world, stream
from colonslam.sim.texture import TextureAtlas


def test_same_seed_same_bytes_whatever_the_thread_count(tiny_sequence, tmp_path):
    config = profile_config("tiny")
    config = dataclasses.replace(config, render=dataclasses.replace(config.render, threads=1))
    again = tmp_path / "again"
    simulate_profile(again, config=config, seed=0)
    files = sorted(p.relative_to(tiny_sequence) for p in tiny_sequence.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    assert any(f.suffix == ".png" for f in files) and any(f.name == "labels.txt" for f in files)
    for f in files:
        if f.name in ("sequence.json", "simulation.json"):  # the folder name; the config (thread count)
            continue
        assert (tiny_sequence / f).read_bytes() == (again / f).read_bytes(), f


def test_submaps_do_not_leak_the_world_frame(tiny_sequence):
    sequence = read_sequence(tiny_sequence)
    gt = read_ground_truth(tiny_sequence)
    rotations, scales = [], []
    for submap in sequence.submaps:
        world = gt.world_poses(submap.id)
        local = np.array([kf.pose for kf in submap.keyframes])
        offset = local[0, :3, :3] @ world[0, :3, :3].T
        rotations.append(offset)
        assert angle_between_rotations(offset, np.eye(3)) > 5.0
        assert np.linalg.norm(local[:, :3, 3].mean(0) - world[:, :3, 3].mean(0)) > 1.0
        step_local = np.linalg.norm(np.diff(local[:, :3, 3], axis=0), axis=1).sum()
        step_world = np.linalg.norm(np.diff(world[:, :3, 3], axis=0), axis=1).sum()
        scales.append(step_local / step_world)
        # but inside the submap the geometry is coherent: its points project into its keyframes
        camera = FisheyeCamera(sequence.camera.width, sequence.camera.height, sequence.camera.fx,
                               sequence.camera.cx, sequence.camera.cy)
        inside = []
        for kf in submap.keyframes:
            p = (submap.points - kf.pose[:3, 3]) @ kf.pose[:3, :3]
            uv = camera.project(p)
            inside.append(np.mean((p[:, 2] > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width)
                                  & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)))
        assert max(inside) > 0.6
    assert np.ptp(np.log(scales)) > 1.0  # monocular scale differs from submap to submap
    angles = [angle_between_rotations(a, b) for a, b in zip(rotations[:-1], rotations[1:])]
    assert min(angles) > 5.0


def test_long_term_revisit_overlaps_in_geometry(tiny_sequence):
    gt = read_ground_truth(tiny_sequence)
    covis = json.loads((tiny_sequence / "ground_truth" / "covisibility.json").read_text())
    long_term = [r for r in covis["revisits"] if r["kind"] == "long_term"]
    assert long_term
    r = long_term[0]
    place = next(p for p in covis["places"] if r["submap"] in p)
    earlier = [m for m in place if m < r["submap"]]
    assert max(gt.covisibility[r["submap"], m] for m in earlier) >= covis["place_threshold"]
    a = {k["frame"]: k for k in gt.keyframes if k["submap"] == r["previous"]}
    b = {k["frame"]: k for k in gt.keyframes if k["submap"] == r["submap"]}
    gap = min(abs(ka["centerline_s"] - kb["centerline_s"]) for ka in a.values() for kb in b.values())
    assert gap < 25.0
    assert min(kb["t"] for kb in b.values()) - max(ka["t"] for ka in a.values()) > 10.0


def _scene_at(s0: float, seed: int = 3):
    config = profile_config("tiny")
    world = procedural_world(config, seed)
    line = world.centreline
    atlas = TextureAtlas(line.length, config.appearance, stream(seed, "texture"), world.landmarks)
    appearance = Appearance(line, config.appearance, stream(seed, "fluids"))
    deformation = Deformation.random(stream(seed, "deformation"), config.appearance.deformation_mm,
                                     config.appearance.insufflation)
    atlas.ensure(s0 - 40, s0 + 200)
    camera = FisheyeCamera.from_fov(192, 160, config.render.fov_deg)
    renderer = Renderer(camera, config.render)
    p = line.point(s0)
    pose = make_pose(look_rotation(line.point(s0 + 30) - p, line.frame(s0)[2]), p)
    return world, atlas, appearance, deformation, renderer, pose


def test_a_place_revisited_later_looks_different_but_is_the_same_wall():
    world, atlas, appearance, deformation, renderer, pose = _scene_at(250.0)
    frames = []
    for t in (20.0, 300.0):  # insertion, then withdrawal minutes later
        scene = ChunkScene(world.surface.chunk(210.0, 450.0, t, deformation))
        frames.append(renderer.render(scene, pose, atlas, appearance.state(t), np.random.default_rng(0)))
    a, b = frames
    diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean()
    assert diff > 3.0  # deformation, light gain and fluid moved: never pixel-identical
    near = np.isfinite(a.s) & np.isfinite(b.s) & (a.range_mm < 40) & (b.range_mm < 40)
    assert near.mean() > 0.2
    assert np.median(np.abs(a.s[near] - b.s[near])) < 3.0  # yet the same material points of the wall
    # and the same instant rendered twice is identical (texture is attached to the wall, not to noise)
    scene = ChunkScene(world.surface.chunk(210.0, 450.0, 20.0, deformation))
    again = renderer.render(scene, pose, atlas, appearance.state(20.0), np.random.default_rng(0))
    assert np.array_equal(again.rgb, a.rgb)


def test_ct_colon_loads_and_the_camera_sees_down_the_lumen(gca_colon):
    from colonslam.sim.gca import load_ct_world

    config = profile_config("tiny")
    world = load_ct_world(sorted((gca_colon / "SegmentedSurfaces").glob("*.vtk")),
                          gca_colon / "Paths" / "large_intestine_path.jsn", config, seed=0)
    line = world.centreline
    assert 1800 < line.length < 2600  # mm: the atlas path runs anus -> appendix tip (voxel size applied)
    assert [name for name, _, _ in line.segments][0] == "rectum" and line.segments[-1][0] == "cecum"
    assert "CC BY 4.0" in world.source
    camera = FisheyeCamera.from_fov(160, 128, 140.0)
    renderer = Renderer(camera, config.render)
    atlas = TextureAtlas(line.length, config.appearance, np.random.default_rng(0), world.landmarks)
    appearance = Appearance(line, config.appearance, np.random.default_rng(1))
    hits = 0
    for s0 in (500.0, 1700.0):
        atlas.ensure(s0 - 45, s0 + 200)
        scene = ChunkScene(world.surface.chunk(s0 - 45, s0 + 200, 0.0, None))
        p = line.point(s0)
        pose = make_pose(look_rotation(line.point(s0 + 30) - p, line.frame(s0)[2]), p)
        frame = renderer.render(scene, pose, atlas, appearance.state(0.0), np.random.default_rng(0))
        centre = frame.range_mm[64, 80]
        assert np.isfinite(centre) and centre > 15.0  # the centre pixel looks into the lumen, not at a wall
        assert np.isfinite(frame.range_mm[camera.height // 2]).mean() > 0.7
        hits += 1
    assert hits == 2
