"""``colonslam live``'s mapping side: a sequence replayed live decides as ``run`` does, saves a valid map
after every decision, stops and resumes to the same final map, holds back instead of queueing, and
reports a crash of the loop in its status while the last saved map stays whole."""

from __future__ import annotations

import json
import threading
import time

import pytest
from live_fakes import PLACES, place_models, write_keyed_sequence

from colonslam.errors import OutputError
from colonslam.io.sequence import read_sequence
from colonslam.live import LiveOptions, run_live
from colonslam.live.clock import Stopped, VideoClock
from colonslam.live.mapper import MAX_PENDING
from colonslam.live.status import DecisionTiming, lag_summary, quantile
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import load_map
from colonslam.topo.slam import map_sequence

CONFIG = SLAMConfig(mode="full")


def decisions_of(tmap) -> list[dict]:
    return [{k: v for k, v in d.to_dict().items() if k not in ("elapsed_ms", "cpu_ms")} for d in tmap.decisions]


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    return write_keyed_sequence(tmp_path_factory.mktemp("live") / "seq")


@pytest.fixture(scope="module")
def offline(sequence):
    scorer, matcher = place_models()
    return map_sequence(read_sequence(sequence), CONFIG, scorer, matcher)


def live(sequence, out, options: LiveOptions | None = None, **kwargs):
    scorer, matcher = place_models()
    return run_live(sequence, out, CONFIG, options or LiveOptions(paced=False), scorer=scorer, matcher=matcher,
                    **kwargs)


def test_a_replayed_sequence_decides_as_run_and_saves_after_every_decision(sequence, offline, tmp_path):
    assert len(offline.nodes) < len(PLACES)  # the fakes make revisits: something to get right
    seen = []

    def check(decision, timing):  # the map on disk after each decision is that of the decisions so far
        saved = load_map(tmp_path / "live" / "map")
        seen.append((len(saved.decisions), decision.submap, json.loads((tmp_path / "live" / "live.json")
                                                                        .read_text())["decided"]))

    result = live(sequence, tmp_path / "live", on_decision=check)
    assert result.finished and decisions_of(result.tmap) == decisions_of(offline)
    assert seen == [(s + 1, s, s + 1) for s in range(len(PLACES))]
    saved = load_map(tmp_path / "live" / "map")
    assert decisions_of(saved) == decisions_of(offline) and saved.nodes == offline.nodes
    published = read_sequence(tmp_path / "live" / "sequence")
    assert [s.name for s in published.submaps] == [s.name for s in read_sequence(sequence).submaps]
    assert published.camera is not None and published.labels is None
    status = json.loads((tmp_path / "live" / "live.json").read_text())
    assert status["state"] == "finished" and status["decided"] == status["published"] == len(PLACES)
    assert [d["submap"] for d in status["decisions"]] == list(range(len(PLACES)))


def test_submaps_arrive_at_their_recorded_times_and_the_lag_is_measured(sequence, tmp_path):
    start = time.monotonic()
    arrivals = []
    result = live(sequence, tmp_path / "live", LiveOptions(paced=True, speed=8.0),
                  on_decision=lambda d, t: arrivals.append((time.monotonic() - start, t)))
    ends = [t.t_end for _, t in arrivals]
    assert ends == [float(s + 1) for s in range(len(PLACES))]  # a submap's video ends with its last keyframe
    for wall, timing in arrivals:  # never decided before its video ended; the fakes decide at once
        assert wall >= timing.t_end / 8.0 - 0.05 and 0 <= timing.lag_s < 2.0
    lag = lag_summary(result.status.timings)
    assert lag["decisions"] == len(PLACES) and 0 <= lag["median_s"] <= lag["p95_s"] <= lag["max_s"]


def test_interrupted_after_k_decisions_then_resumed_gives_the_same_map(sequence, offline, tmp_path):
    stop = threading.Event()
    out = tmp_path / "live"
    first = live(sequence, out, LiveOptions(paced=True, speed=20.0), stop=stop,
                 on_decision=lambda d, t: stop.set() if d.submap == 3 else None)
    assert not first.finished and len(first.tmap.decisions) == 4
    assert decisions_of(load_map(out / "map")) == decisions_of(offline)[:4]  # valid, and the first 4
    assert len(read_sequence(out / "sequence")) >= 4
    assert json.loads((out / "live.json").read_text())["state"] == "interrupted"
    with pytest.raises(OutputError, match="already holds a live run"):
        live(sequence, out)
    with pytest.raises(OutputError, match="another input or other settings"):
        run_live(sequence, out, SLAMConfig(mode="full", m=3), LiveOptions(resume=True),
                 scorer=place_models()[0], matcher=place_models()[1])
    resumed = live(sequence, out, LiveOptions(paced=True, speed=20.0, resume=True))
    assert resumed.finished and decisions_of(resumed.tmap) == decisions_of(offline)
    assert decisions_of(load_map(out / "map")) == decisions_of(offline)
    status = json.loads((out / "live.json").read_text())
    assert status["resumed"] == 1 and [d["submap"] for d in status["decisions"]] == list(range(len(PLACES)))
    again = live(sequence, out, LiveOptions(paced=False, overwrite=True))  # --overwrite starts over
    assert decisions_of(again.tmap) == decisions_of(offline)


def test_a_folder_that_is_not_a_live_run_is_never_written(sequence, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(OutputError, match="holds no live run"):
        live(sequence, other)
    with pytest.raises(OutputError, match="overlaps the input"):
        live(sequence, sequence / "live")
    with pytest.raises(OutputError, match="no live run to resume"):
        live(sequence, tmp_path / "none", LiveOptions(resume=True))
    assert [p.name for p in other.iterdir()] == ["notes.txt"]


def test_a_slow_loop_holds_the_source_back_instead_of_queueing(sequence, tmp_path):
    scorer, matcher = place_models()
    slow = scorer.similarity
    scorer.similarity = lambda q, r: (time.sleep(0.3), slow(q, r))[1]
    waiting = []

    def watch(decision, timing):
        status = json.loads((tmp_path / "live" / "live.json").read_text())
        waiting.append(status["published"] - status["decided"])

    result = run_live(sequence, tmp_path / "live", CONFIG, LiveOptions(paced=True, speed=50.0), scorer=scorer,
                      matcher=matcher, on_decision=watch)
    assert result.finished
    assert max(waiting) <= MAX_PENDING + 1  # the queue, and the submap waiting to join it
    lags = [t.lag_s for t in result.status.timings]
    assert lags[-1] > lags[0] + 5  # the video went on: the lag grew, visibly


def test_a_crash_of_the_loop_leaves_the_saved_map_and_says_why(sequence, tmp_path):
    scorer, matcher = place_models()
    describe = scorer.describe

    def failing(keyframes):
        if any("s5_" in kf.image_path.name for kf in keyframes):
            raise RuntimeError("descriptor extraction failed")
        return describe(keyframes)

    scorer.describe = failing
    with pytest.raises(RuntimeError, match="descriptor extraction failed"):
        run_live(sequence, tmp_path / "live", CONFIG, LiveOptions(paced=True, speed=20.0), scorer=scorer,
                 matcher=matcher)
    assert len(load_map(tmp_path / "live" / "map").decisions) == 5
    status = json.loads((tmp_path / "live" / "live.json").read_text())
    assert status["state"] == "failed" and "descriptor extraction failed" in status["error"]


def test_the_clock_paces_skips_late_frames_and_stops_at_once():
    wall = [100.0]
    clock = VideoClock(paced=True, speed=2.0, now=lambda: wall[0], max_delay_s=0.5)
    clock.start(10.0)
    wall[0] += 1.0
    assert clock.now() == 12.0 and not clock.late(11.5) and clock.late(10.9)
    clock.stop.set()
    with pytest.raises(Stopped):
        clock.wait(100.0)  # would wait 44 s: stops at once
    fast = VideoClock(paced=False)
    fast.wait(5.0)
    assert fast.now() == 5.0 and not fast.late(0.0)


def test_lag_figures():
    timings = [DecisionTiming(s, 0, "none", t_end=float(s), t_decided=s + lag, elapsed_ms=1.0)
               for s, lag in enumerate([1.0, 2.0, 3.0, 10.0])]
    assert lag_summary(timings) == {"decisions": 4, "median_s": 2.5, "p95_s": quantile([1, 2, 3, 10], 0.95),
                                    "max_s": 10.0}
    assert quantile([1, 2, 3, 10], 0.95) == pytest.approx(8.95)


def test_a_live_run_keeps_its_caches_bounded():
    from types import SimpleNamespace

    from colonslam.features.cache import ArrayCache
    from colonslam.live.run import LIVE_CACHE_ITEMS, bound_caches

    matcher = SimpleNamespace(cache=ArrayCache("local", 4096))
    scorer = SimpleNamespace(extractor=SimpleNamespace(cache=ArrayCache("descriptors", 20_000)))
    bound_caches(scorer, matcher, None)
    assert matcher.cache.max_items == scorer.extractor.cache.max_items == LIVE_CACHE_ITEMS
    for i in range(LIVE_CACHE_ITEMS + 10):
        matcher.cache.put(str(i), {})
    assert len(matcher.cache) == LIVE_CACHE_ITEMS


def test_resuming_a_finished_run_does_nothing(sequence, offline, tmp_path):
    live(sequence, tmp_path / "live")
    before = (tmp_path / "live" / "map" / "map.json").stat().st_mtime_ns
    again = live(sequence, tmp_path / "live", LiveOptions(paced=False, resume=True))
    assert again.finished and decisions_of(again.tmap) == decisions_of(offline)
    assert (tmp_path / "live" / "map" / "map.json").stat().st_mtime_ns == before


def test_the_mapping_process_gets_the_same_options():
    from colonslam.cli import build_parser
    from colonslam.commands.live import worker_argv

    argv = ["--threads", "3", "live", "in.mp4", "--out", "o", "--camera", "c.json", "--crop", "0,0,192,192",
            "--fps", "30", "--stride", "3", "--max-frames", "500", "--speed", "2", "--resume",
            "--as-fast-as-possible", "--video-set", "tracking.max_keypoints=256", "--video-config", "v.toml",
            "--mode", "network", "--no-prior", "--config", "s.toml", "--set", "m=3", "--set", "th_sim=0.9",
            "--port", "9000", "--quiet"]
    args = build_parser().parse_args(argv)
    again = build_parser().parse_args(worker_argv(args))
    assert again.no_explorer and not args.no_explorer
    mapping_side = {k: v for k, v in vars(args).items() if k not in ("no_explorer", "port")}
    assert {k: v for k, v in vars(again).items() if k in mapping_side} == mapping_side
