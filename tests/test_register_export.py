"""``colonslam export``: the node frame by default (transforms in the header), ``--frame submap`` as before."""

import numpy as np
import pytest
from conftest import random_rigid

from colonslam.cli import main
from colonslam.io.ply import decode_points_ply, encode_points_ply
from colonslam.io.sequence import read_sequence
from colonslam.register import NodeRegistration, SubmapPlacement, write_registration
from colonslam.topo.map import load_map
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer.export import node_ply_bytes


@pytest.fixture()
def dataset(tmp_path):
    map_dir = write_synthetic_dataset(tmp_path, 10, seed=21, points=40)
    tmap = load_map(map_dir)
    node = max(range(len(tmap.nodes)), key=lambda n: len(tmap.nodes[n]))
    members = tmap.nodes[node]
    assert len(members) >= 3
    return map_dir, tmap, node, members, read_sequence(tmap.sequence_root)


def _registration(node: int, members: list[int]) -> NodeRegistration:
    pose = random_rigid(np.random.default_rng(4))
    placements = {members[0]: SubmapPlacement.identity(members[0], "reference", registered=True),
                  members[1]: SubmapPlacement(members[1], True, 2.5, pose[:3, :3], pose[:3, 3], inliers=120,
                                              residual=0.012, note="test")}
    for s in members[2:]:
        placements[s] = SubmapPlacement.identity(s, "3 LightGlue matches with submap 0")
    return NodeRegistration(node, members[0], list(members), placements)


def _comments(data: bytes) -> list[str]:
    header = data[:data.index(b"end_header")].decode("ascii")
    return [line[len("comment "):] for line in header.splitlines() if line.startswith("comment ")]


def _own_frames(sequence, members) -> bytes:
    """What export wrote before registration: every submap's points as stored, tagged with its id."""
    points = np.concatenate([sequence[s].points for s in members])
    colors = np.concatenate([sequence[s].colors for s in members])
    ids = np.concatenate([np.full(len(sequence[s].points), s, np.int32) for s in members])
    return encode_points_ply(points, colors, {"submap": ids})


def test_node_frame_by_default_submap_frame_as_before(dataset, tmp_path, capsys):
    map_dir, _, node, members, sequence = dataset
    registration = _registration(node, members)
    write_registration(map_dir, {node: registration})
    out = tmp_path / "node.ply"
    assert main(["export", str(map_dir), "--node", str(node), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "in the node frame" in printed and f"2 of {len(members)}" in printed
    data = out.read_bytes()
    # the browser's bytes for the same node and registration are the CLI's
    assert data == node_ply_bytes(sequence, members, "image", registration)
    points, _, extra = decode_points_ply(data)
    assert sorted(set(extra["submap"].tolist())) == sorted(members[:2])
    moved = registration.placement(members[1])
    assert np.allclose(points[extra["submap"] == members[0]], sequence[members[0]].points)
    assert np.allclose(points[extra["submap"] == members[1]], moved.apply(sequence[members[1]].points), atol=1e-4)
    comments = _comments(data)
    assert comments[0] == "written by colonslam" and comments[1].startswith(f"frame node: the frame of submap {members[0]}")
    line = next(c for c in comments if c.startswith(f"submap {members[1]} registered"))
    numbers = line.split()
    scale = float(numbers[numbers.index("scale") + 1])
    rotation = np.array([float(v) for v in numbers[numbers.index("R") + 1:numbers.index("R") + 10]]).reshape(3, 3)
    shift = np.array([float(v) for v in numbers[numbers.index("t") + 1:numbers.index("t") + 4]])
    assert scale == pytest.approx(2.5) and np.allclose(rotation, moved.rotation) and np.allclose(shift, moved.translation)
    assert any(c.startswith(f"submap {members[2]} not registered, left out") and "3 LightGlue matches" in c
               for c in comments)

    plain = tmp_path / "plain.ply"
    assert main(["export", str(map_dir), "--node", str(node), "--out", str(plain), "--frame", "submap"]) == 0
    assert plain.read_bytes() == _own_frames(sequence, members) == node_ply_bytes(sequence, members, "image")


def test_without_a_matching_registration_each_submap_keeps_its_frame(dataset, tmp_path, capsys):
    map_dir, tmap, node, members, sequence = dataset
    out = tmp_path / "node.ply"
    assert main(["export", str(map_dir), "--node", str(node), "--out", str(out)]) == 0
    assert "has no registration.json" in capsys.readouterr().out
    assert out.read_bytes() == _own_frames(sequence, members)
    stale = _registration(node, members[:-1])  # made when the node had one submap fewer
    write_registration(map_dir, {node: stale})
    assert main(["export", str(map_dir), "--node", str(node), "--out", str(out)]) == 0
    assert "made for other members" in capsys.readouterr().out
    assert out.read_bytes() == _own_frames(sequence, members)
    folder = tmp_path / "all"
    write_registration(map_dir, {node: _registration(node, members)})
    assert main(["export", str(map_dir), "--all", str(folder)]) == 0
    others = [n for n, m in enumerate(tmap.nodes) if len(m) > 1 and n != node]
    printed = capsys.readouterr().out
    assert (f"{len(others)} node(s) of several submaps have no registration" in printed) == bool(others)
    exported = decode_points_ply((folder / f"colonslam_node_{node:03d}.ply").read_bytes())[2]["submap"]
    assert sorted(set(exported.tolist())) == sorted(members[:2])


def test_a_bad_registration_file_is_one_line_exit_2(dataset, tmp_path, capsys):
    map_dir, _, node, _, _ = dataset
    (map_dir / "registration.json").write_text('{"format": "colonslam-registration", "version": 1, "nodes": 3}')
    out = tmp_path / "node.ply"
    assert main(["export", str(map_dir), "--node", str(node), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "registration.json" in err and "'nodes' must be a list" in err
    assert not out.exists()
    assert main(["export", str(map_dir), "--node", str(node), "--out", str(out), "--frame", "submap"]) == 0
