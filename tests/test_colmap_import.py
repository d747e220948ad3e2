"""COLMAP import: two sparse models written with pycolmap become two submaps, poses and points kept."""

from __future__ import annotations

import cv2  # noqa: F401
import numpy as np
import pycolmap
import pytest
from conftest import random_rigid

from colonslam.cli import main
from colonslam.errors import SequenceError
from colonslam.io import read_sequence
from colonslam.io.colmap import import_colmap
from colonslam.io.images import write_image


def _write_model(folder, names, num_points, rng, binary):
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera.create_from_model_name(1, "PINHOLE", 30.0, 32, 24))
    poses = {}
    for image_id, name in enumerate(names, start=1):
        cam_from_world = random_rigid(rng)
        rotation = pycolmap.Rotation3d(cam_from_world[:3, :3])
        image = pycolmap.Image(name=name, keypoints=np.zeros((0, 2)), camera_id=1, image_id=image_id)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(rotation, cam_from_world[:3, 3]))
        poses[name] = np.linalg.inv(cam_from_world)
    xyz = rng.normal(size=(num_points, 3))
    for p in xyz:
        rec.add_point3D(p, pycolmap.Track(), np.array([200, 100, 50], np.uint8))
    folder.mkdir(parents=True)
    (rec.write_binary if binary else rec.write_text)(str(folder))
    return poses, xyz


@pytest.fixture()
def colmap_project(tmp_path):
    rng = np.random.default_rng(3)
    images = tmp_path / "images"
    names0 = ["frame_0012.png", "frame_0003.png", "frame_0007.png"]
    names1 = ["frame_0040.png", "frame_0031.png"]
    for name in names0 + names1 + ["frame_0099.png"]:  # one image no model registers
        write_image(images / name, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    poses0, xyz0 = _write_model(tmp_path / "sparse" / "0", names0, 17, rng, binary=True)
    poses1, xyz1 = _write_model(tmp_path / "sparse" / "1", names1, 9, rng, binary=False)
    return tmp_path, {**poses0, **poses1}, (xyz0, xyz1)


def test_two_models_become_two_submaps(colmap_project):
    root, poses, (xyz0, xyz1) = colmap_project
    import_colmap(root / "sparse", root / "images", root / "seq")
    sequence = read_sequence(root / "seq", check_images=True)
    assert [s.name for s in sequence.submaps] == ["0", "1"]
    assert [[kf.frame for kf in s.keyframes] for s in sequence.submaps] == [[3, 7, 12], [31, 40]]
    assert [len(s.points) for s in sequence.submaps] == [17, 9]
    np.testing.assert_allclose(np.sort(sequence.submaps[0].points, axis=0), np.sort(xyz0, axis=0), atol=1e-5)
    assert (sequence.submaps[1].colors == [200, 100, 50]).all()
    for submap in sequence.submaps:
        for kf in submap.keyframes:
            np.testing.assert_allclose(kf.pose, poses[kf.name], atol=1e-6)
    assert sequence.camera.model == "pinhole" and sequence.camera.fx == 30.0 and sequence.camera.width == 32


def test_cli_import_and_missing_image(colmap_project, capsys):
    root, _, _ = colmap_project
    assert main(["import-colmap", str(root / "sparse"), str(root / "images"), str(root / "out")]) == 0
    assert "submaps    2" in capsys.readouterr().out
    (root / "images" / "frame_0031.png").unlink()
    assert main(["import-colmap", str(root / "sparse"), str(root / "images"), str(root / "out2")]) == 2
    err = capsys.readouterr().err
    assert "frame_0031.png" in err and "missing" in err and len(err.strip().splitlines()) == 1
    assert not (root / "out2").exists()


def test_corrupt_model_is_a_clear_error(colmap_project):
    root, _, _ = colmap_project
    (root / "sparse" / "1" / "images.txt").write_text("1 garbage\n")
    with pytest.raises(SequenceError, match="cannot read COLMAP model"):
        import_colmap(root / "sparse", root / "images", root / "seq")
