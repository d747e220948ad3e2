"""registration.json: the data model's transform, a faithful round trip, and one clear line for a bad file."""

import json

import numpy as np
import pytest
from conftest import random_rigid

from colonslam.errors import MapError
from colonslam.register import NodeRegistration, SubmapPlacement, read_registration, write_registration
from colonslam.register.model import compose
from colonslam.register.store import read_registration_file


def _placement(submap: int, rng, registered: bool = True) -> SubmapPlacement:
    pose = random_rigid(rng)
    return SubmapPlacement(submap=submap, registered=registered, scale=float(rng.uniform(0.1, 5)),
                           rotation=pose[:3, :3], translation=pose[:3, 3], inliers=int(rng.integers(0, 300)),
                           residual=float(rng.uniform(0, 0.1)), note="pnp+umeyama", via=None)


def _regs() -> dict[int, NodeRegistration]:
    rng = np.random.default_rng(3)
    first = NodeRegistration(node=4, reference=3, members=[3, 8, 12], placements={
        3: SubmapPlacement.identity(3, "reference", registered=True),
        8: _placement(8, rng),
        12: SubmapPlacement.identity(12, "too few matches with any registered member (31 < 60)")})
    second = NodeRegistration(node=7, reference=9, members=[9], placements={
        9: SubmapPlacement.identity(9, "reference", registered=True)})
    return {4: first, 7: second}


def test_apply_is_scale_rotate_translate():
    rng = np.random.default_rng(0)
    p = _placement(1, rng)
    points = rng.normal(size=(20, 3))
    expected = np.array([p.scale * p.rotation @ x + p.translation for x in points])
    assert np.allclose(p.apply(points), expected)
    homogeneous = (p.matrix() @ np.c_[points, np.ones(20)].T).T[:, :3]
    assert np.allclose(homogeneous, expected)
    assert np.allclose(SubmapPlacement.identity(2, "x").apply(points), points)


def test_compose_chains_two_placements():
    rng = np.random.default_rng(1)
    outer, inner = _placement(1, rng), _placement(2, rng)
    s, r, t = compose(outer, inner)
    points = rng.normal(size=(5, 3))
    assert np.allclose(s * points @ r.T + t, outer.apply(inner.apply(points)))


def test_round_trip(tmp_path):
    regs = _regs()
    write_registration(tmp_path, regs, settings={"matcher": "xfeat+lighterglue"})
    back = read_registration(tmp_path)
    assert sorted(back) == [4, 7]
    for node, reg in regs.items():
        got = back[node]
        assert (got.node, got.reference, got.members) == (reg.node, reg.reference, reg.members)
        for s in reg.members:
            a, b = reg.placements[s], got.placements[s]
            assert (a.registered, a.inliers, a.note, a.via) == (b.registered, b.inliers, b.note, b.via)
            assert a.scale == b.scale and a.residual == b.residual
            assert np.array_equal(a.rotation, b.rotation) and np.array_equal(a.translation, b.translation)
    assert read_registration_file(tmp_path).settings == {"matcher": "xfeat+lighterglue"}
    assert back[4].registered == [3, 8]
    assert not back[4].placement(12).registered


def test_missing_file_is_empty(tmp_path):
    assert read_registration(tmp_path) == {}


def _bad(tmp_path, mutate) -> str:
    write_registration(tmp_path, _regs())
    path = tmp_path / "registration.json"
    data = json.loads(path.read_text())
    mutate(data)
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    with pytest.raises(MapError) as info:
        read_registration(tmp_path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message
    return message


def test_bad_files_name_the_file_and_the_problem(tmp_path):
    assert "not a ColonSLAM registration" in _bad(tmp_path, lambda d: d.update(format="colonslam-map"))
    assert "version 9" in _bad(tmp_path, lambda d: d.update(version=9))
    assert "rotation matrix" in _bad(tmp_path, lambda d: d["nodes"][0]["submaps"][1].update(
        rotation=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]))
    assert "'scale' must be a positive" in _bad(tmp_path, lambda d: d["nodes"][0]["submaps"][1].update(scale=-1))
    assert "3 x 3" in _bad(tmp_path, lambda d: d["nodes"][0]["submaps"][1].update(rotation=[1, 2]))
    assert "not one of its members" in _bad(tmp_path, lambda d: d["nodes"][0].update(reference=99))
    assert "no placement for member" in _bad(tmp_path, lambda d: d["nodes"][0]["submaps"].pop())
    assert "registered twice" in _bad(tmp_path, lambda d: d["nodes"].append(d["nodes"][0]))
    (tmp_path / "registration.json").write_text("{not json")
    with pytest.raises(MapError, match="not valid JSON"):
        read_registration(tmp_path)


def test_write_replaces_whole(tmp_path):
    write_registration(tmp_path, _regs())
    write_registration(tmp_path, {})
    assert read_registration(tmp_path) == {}
    assert [p.name for p in tmp_path.iterdir()] == ["registration.json"]
