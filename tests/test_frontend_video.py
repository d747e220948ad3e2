"""A tiny simulated video through the whole front end: boundaries near the simulated tracking losses,
poses that load, points in front of the cameras; interruption, resume and refusal."""

from __future__ import annotations

import dataclasses
import json
from itertools import pairwise

import numpy as np
import pytest
from tiny_video import FPS, frontend_config

from colonslam.cli import main
from colonslam.errors import SequenceError
from colonslam.evaluation.oracle import CeilingVariant, ceiling
from colonslam.frontend.evaluation import (
    boundary_score,
    predicted_gaps,
    submap_accuracy,
    umeyama,
)
from colonslam.frontend.groundtruth import frontend_truth
from colonslam.frontend.pipeline import build_matcher, run_frontend
from colonslam.frontend.workdir import work_dir_for
from colonslam.io import read_sequence
from colonslam.sim.video import read_video_truth


@pytest.fixture(scope="module")
def video(tiny_video):
    return tiny_video


@pytest.fixture(scope="module")
def matcher(one_torch_thread):
    return build_matcher(frontend_config())


@pytest.fixture(scope="module")
def frontend(video, matcher, tmp_path_factory):
    out = tmp_path_factory.mktemp("frontend") / "seq"
    result = run_frontend(video / "frames", out, frontend_config(), camera=video / "camera.json", matcher=matcher)
    return out, result


def test_video_ground_truth_is_consistent(video):
    truth = read_video_truth(video)
    frames = truth["frames"]
    assert len(list((video / "frames").iterdir())) == truth["num_frames"] == len(frames["trackable"])
    assert truth["boundaries"] and truth["losses"]
    t = np.asarray(frames["t"])
    for loss in truth["losses"]:
        inside = (t >= loss["t_start"]) & (t <= loss["t_end"])
        assert not np.asarray(frames["trackable"])[inside].any()
    poses = np.asarray(frames["T_world_cam"]).reshape(-1, 4, 4)
    assert np.allclose(poses[:, :3, :3] @ poses[:, :3, :3].transpose(0, 2, 1), np.eye(3), atol=1e-3)


def test_boundaries_are_found_near_the_simulated_losses(frontend, video):
    _, result = frontend
    truth = read_video_truth(video)
    spans = [(s["t_start"], s["t_end"]) for s in result.report["submaps"]]
    score = boundary_score(predicted_gaps(spans), [(b["t_start"], b["t_end"]) for b in truth["boundaries"]])
    assert score.recall == 1.0, (spans, truth["boundaries"])
    assert score.precision >= 0.5, (spans, truth["boundaries"])
    skipped = result.report["frames"]["skipped"]
    assert sum(skipped.values()) > 0 and set(skipped) >= {"motion_blur", "lens_contact"}


def test_the_sequence_loads_with_poses_and_points_in_front_of_the_cameras(frontend, video):
    out, _ = frontend
    sequence = read_sequence(out, check_images=True)
    assert sequence.camera is not None and sequence.camera.model == "kannala_brandt"
    posed = [s for s in sequence.submaps if s.has_poses]
    assert len(posed) >= 2
    for submap in posed:
        assert submap.has_points and len(submap.points) >= 50
        in_front = np.zeros(len(submap.points), bool)
        for kf in submap.keyframes:
            camera_from_submap = np.linalg.inv(kf.pose)
            z = submap.points @ camera_from_submap[2, :3] + camera_from_submap[2, 3]
            in_front |= z > 0
        assert in_front.mean() > 0.98
    accuracy = submap_accuracy(sequence, read_video_truth(video))
    assert accuracy and np.median([a.ate_relative for a in accuracy]) < 0.1
    assert main(["info", str(out)]) == 0


def test_interrupted_run_writes_nothing_then_resumes_to_the_same_result(frontend, video, matcher, tmp_path):
    fresh = frontend[1].report["submaps"]
    out = tmp_path / "seq"

    def interrupt(done, total, facts):
        if facts["submaps"] >= 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_frontend(video / "frames", out, frontend_config(), camera=video / "camera.json", matcher=matcher,
                     progress=interrupt)
    assert not out.exists() and work_dir_for(out).is_dir()
    with pytest.raises(SequenceError, match="different input or different settings"):
        run_frontend(video / "frames", out, frontend_config(max_frames=50), camera=video / "camera.json",
                     matcher=matcher)
    result = run_frontend(video / "frames", out, frontend_config(), camera=video / "camera.json", matcher=matcher)
    assert result.resumed and not work_dir_for(out).exists()
    keys = ("first_frame", "last_frame", "keyframes", "posed")
    assert [{k: s[k] for k in keys} for s in result.report["submaps"]] == [{k: s[k] for k in keys} for s in fresh]
    assert result.report["frames"] == frontend[1].report["frames"]
    with pytest.raises(SequenceError, match="already exists"):
        run_frontend(video / "frames", out, frontend_config(), camera=video / "camera.json", matcher=matcher)
    json.loads((out / "frontend.json").read_text())


def test_submaps_built_beside_the_tracker_are_those_built_inside_it(frontend, video, matcher, tmp_path):
    """The default builds each submap in a thread of its own while tracking goes on, its extra keyframe
    pairs matched ahead; built in the tracker's thread instead, every file of the sequence is the same."""
    inline = run_frontend(video / "frames", tmp_path / "seq", frontend_config(), camera=video / "camera.json",
                          matcher=matcher, builder_queue=0)
    keys = ("first_frame", "last_frame", "keyframes", "posed", "points", "pairs", "dropped_keyframes")
    assert [{k: s[k] for k in keys} for s in inline.report["submaps"]] \
        == [{k: s[k] for k in keys} for s in frontend[1].report["submaps"]]
    assert inline.report["frames"] == frontend[1].report["frames"] and inline.report["log"] == frontend[1].report["log"]
    files = sorted(p.relative_to(frontend[0]) for p in frontend[0].rglob("*") if p.is_file() and p.name != "frontend.json")
    assert files == sorted(p.relative_to(inline.out) for p in inline.out.rglob("*")
                           if p.is_file() and p.name != "frontend.json")
    assert any(f.name == "points.ply" for f in files)
    for f in files:
        assert (frontend[0] / f).read_bytes() == (inline.out / f).read_bytes(), f


def test_restart_discards_an_unfinished_run(video, matcher, tmp_path):
    out = tmp_path / "seq"
    work = work_dir_for(out)
    (work / "submaps").mkdir(parents=True)
    (work / "state.json").write_text("{broken")
    with pytest.raises(SequenceError, match="pass --restart"):
        run_frontend(video / "frames", out, frontend_config(max_frames=12), camera=video / "camera.json",
                     matcher=matcher)


def test_boundary_matching_is_one_to_one_within_a_second():
    true = [(10.0, 12.0), (30.0, 31.0)]
    assert boundary_score([(9.5, 10.2), (12.5, 12.8)], true).matched == 1  # two gaps in one loss: one counts
    score = boundary_score([(10.5, 11.0), (29.2, 29.4), (50.0, 51.0)], true)
    assert (score.matched, score.precision, score.recall) == (2, 2 / 3, 1.0)
    assert boundary_score([(13.5, 14.0)], true).matched == 0  # 1.5 s after the loss ended


def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    source = rng.normal(size=(20, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    rotation = q * np.sign(np.linalg.det(q))
    target = 2.5 * source @ rotation.T + [1, 2, 3]
    scale, r, t = umeyama(source, target)
    assert scale == pytest.approx(2.5) and np.allclose(r, rotation) and np.allclose(t, [1, 2, 3])


def test_front_end_submaps_are_labelled_from_the_wall_their_keyframes_saw(frontend, video):
    """Labels of the front end's own submaps, derived as the simulator derives its own: every keyframe saw
    wall, tracked neighbours saw common wall, and a perfect localizer rebuilds exactly these places."""
    sequence = read_sequence(frontend[0])
    own = frontend_truth(read_video_truth(video), sequence)
    knowledge = own.knowledge
    assert len(knowledge.index) == sum(len(s.keyframes) for s in sequence.submaps) == len(own.places.cells)
    for submap in sequence.submaps:
        rows = [knowledge.keyframe_index(kf) for kf in submap.keyframes]
        assert all(len(own.places.cells.of(i)) > 0 for i in rows)
        assert all(knowledge.keyframe_overlap[a, b] >= knowledge.keyframe_threshold for a, b in pairwise(rows))
    assert np.allclose(np.diag(own.places.overlap), 1.0) and own.places.overlap.shape == (len(sequence),) * 2
    full = CeilingVariant("full", "full", True)
    row = ceiling(dataclasses.replace(sequence, labels=own.labels), variants=[full], knowledge=knowledge).rows[0]
    assert (row.evaluation.fp, row.evaluation.fn) == (0, 0)


def test_front_end_labelling_gives_the_simulators_own_labels_on_its_own_submaps(tiny_sequence):
    """The simulator's own submaps, labelled the front end's way (from per-frame poses), get exactly
    the simulator's labels and keyframe cells: the two labellings are one definition."""
    from colonslam.config import to_dict
    from colonslam.sim.groundtruth import read_ground_truth
    from colonslam.sim.relabel import recorded_simulation
    from colonslam.sim.simulate import plan_exploration, procedural_world

    config, seed, _ = recorded_simulation(tiny_sequence)
    trajectory = plan_exploration(config, procedural_world(config, seed), seed)[0]
    truth = {"seed": seed, "config": to_dict(config),
             "frames": {"T_world_cam": trajectory.poses.reshape(-1, 16).tolist(), "centerline_s": trajectory.s.tolist(),
                        "t": trajectory.t.tolist()}}
    sequence = read_sequence(tiny_sequence)  # keyframe frames are trajectory frames: one "video" frame each
    own = frontend_truth(truth, sequence)
    assert sequence.labels.places and own.labels.places == sequence.labels.places
    cells = read_ground_truth(tiny_sequence).keyframe_cells()
    assert len(cells) == len(own.places.cells)
    assert all(np.array_equal(np.sort(own.places.cells.of(i)), np.sort(cells.of(i))) for i in range(len(cells)))


def test_batch_cuts_a_video_then_maps_it_and_skips_it_the_second_time(video, tmp_path, capsys):
    """``colonslam batch`` on a frame folder: the front end, then the map, in one task; a rerun skips the
    task, and a rerun with another mode maps again from the kept front-end sequence."""
    out = tmp_path / "maps"
    argv = ["--threads", "1", "batch", str(video / "frames"), "--out", str(out), "--sequential", "--mode",
            "retrieval", "--camera", str(video / "camera.json"), "--fps", str(FPS), "--video-set", "source.stride=1",
            "--video-set", "source.max_frames=45", "--video-set", "tracking.max_keypoints=256"]
    assert main(argv) == 0
    sequence = read_sequence(out / "sequences" / "frames")
    assert len(sequence) >= 1 and any(s.has_poses for s in sequence.submaps)
    record = json.loads((out / "frames" / "batch.json").read_text())["result"]
    assert record["status"] == "done" and record["submaps"] == len(sequence)
    assert main(["--threads", "1", "run", str(out / "sequences" / "frames"), "--out", str(tmp_path / "run"),
                 "--mode", "retrieval", "--no-register"]) == 0
    assert (out / "frames" / "results.txt").read_bytes() == (tmp_path / "run" / "results.txt").read_bytes()
    capsys.readouterr()
    assert main(argv) == 0
    assert "1 skipped" in capsys.readouterr().out
    assert main([a if a != "retrieval" else "network" for a in argv]) == 0
    assert "front end: reusing" in (out / "logs" / "frames.log").read_text()
