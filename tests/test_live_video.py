"""``colonslam live`` on a video: a tiny simulated video through the front end and the loop at once.

Interrupted after its first decision and resumed, as fast as possible, it ends with the submaps
``colonslam video`` cuts from the same video and the map ``colonslam run`` makes of them; played
faster than the machine can follow, the front end skips frames as ``late`` and the run still ends
with a valid sequence and map.
"""

from __future__ import annotations

import dataclasses
import json
import threading

import pytest
from tiny_video import frontend_config

from colonslam.frontend.pipeline import build_matcher, run_frontend
from colonslam.io.sequence import read_sequence
from colonslam.live import LiveOptions, run_live
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import load_map
from colonslam.topo.models import Models
from colonslam.topo.slam import map_sequence

pytestmark = pytest.mark.slow
CONFIG = SLAMConfig(mode="retrieval")


@pytest.fixture(scope="module")
def video(tiny_video):
    return tiny_video


@pytest.fixture(scope="module")
def models():
    return Models(CONFIG).for_config(CONFIG)


@pytest.fixture(scope="module")
def matcher(one_torch_thread):
    return build_matcher(frontend_config())


def summaries(report: dict) -> list[dict]:
    return [{k: s[k] for k in ("first_frame", "last_frame", "keyframes", "posed")} for s in report["submaps"]]


def test_interrupted_and_resumed_it_gives_the_submaps_of_video_and_the_map_of_run(video, models, matcher,
                                                                                  tmp_path):
    scorer, _ = models
    options = LiveOptions(paced=False, camera=video / "camera.json", frontend=frontend_config())
    stop = threading.Event()
    out = tmp_path / "live"
    first = run_live(video / "frames", out, CONFIG, options, scorer=scorer, matcher=None, frontend_matcher=matcher,
                     stop=stop, on_decision=lambda d, t: stop.set())
    assert not first.finished and len(load_map(out / "map").decisions) == 1
    assert len(read_sequence(out / "sequence")) >= 1 and (out / ".sequence.video-work").is_dir()
    resumed = run_live(video / "frames", out, CONFIG, dataclasses.replace(options, resume=True), scorer=scorer,
                       matcher=None, frontend_matcher=matcher)
    assert resumed.finished and not (out / ".sequence.video-work").exists()
    offline = run_frontend(video / "frames", tmp_path / "video", frontend_config(), camera=video / "camera.json",
                           matcher=matcher)
    live_report = json.loads((out / "sequence" / "frontend.json").read_text())
    assert summaries(live_report) == summaries(offline.report) and len(offline.report["submaps"]) >= 2
    decisions = load_map(out / "map").decisions
    expected = map_sequence(read_sequence(out / "sequence"), CONFIG, scorer, None).decisions
    assert [(d.node, d.trigger, d.score_l) for d in decisions] == [(d.node, d.trigger, d.score_l) for d in expected]
    status = json.loads((out / "live.json").read_text())
    assert status["state"] == "finished" and status["decided"] == len(decisions) == len(offline.report["submaps"])
    assert "late" not in status["frames"]["skipped"]  # as fast as possible: nothing is late


def test_played_faster_than_the_machine_can_follow_frames_are_skipped_not_queued(video, models, matcher, tmp_path):
    scorer, _ = models
    options = LiveOptions(paced=True, speed=8.0, camera=video / "camera.json", frontend=frontend_config())
    result = run_live(video / "frames", tmp_path / "live", CONFIG, options, scorer=scorer, matcher=None,
                      frontend_matcher=matcher)
    status = json.loads((tmp_path / "live" / "live.json").read_text())
    skipped = status["frames"]["skipped"]
    assert skipped.get("late", 0) > 0, status["frames"]
    assert status["frames"]["read"] == status["frames"]["total"]  # the whole video was read, at its pace
    assert status["state"] == "finished" and result.finished
    assert len(load_map(tmp_path / "live" / "map").decisions) == status["decided"] >= 1
    assert len(read_sequence(tmp_path / "live" / "sequence")) == status["decided"]
