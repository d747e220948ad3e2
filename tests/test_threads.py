"""CPU threads: torch at one thread per call, whole calls spread over workers, the user's count respected."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import numpy as np
import pytest

from colonslam import threads
from colonslam.threads import configure_threads, default_threads, intra_op, parallel_map, workers


@pytest.fixture
def two_workers():
    """Two workers for the test, the process's own count (and torch's) restored after it."""
    import torch

    before, torch_before = workers(), torch.get_num_threads()
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENCV_FOR_THREADS_NUM", threads.WORKERS_VARIABLE)}
    configure_threads(2)
    yield
    configure_threads(before)
    torch.set_num_threads(torch_before)
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.mark.parametrize("cores, count", [(1, 1), (2, 2), (3, 3), (4, 4), (16, 4)])
def test_default_uses_the_cores_up_to_four(cores, count):
    assert default_threads(cores) == count


def _threads_in_fresh_process(env: dict[str, str], argv: list[str]) -> list[str]:
    """(workers, OMP_NUM_THREADS, torch's pool size, wait policy) where torch starts after the CLI."""
    code = (f"import os; from colonslam.cli import main; main({argv!r}); import torch; "
            "from colonslam.threads import workers; "
            "print('THREADS', workers(), os.environ['OMP_NUM_THREADS'], torch.get_num_threads(), "
            "os.environ['OMP_WAIT_POLICY'])")
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    out = run.stdout.split()
    return out[out.index("THREADS") + 1:]


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("OMP_") and k not in ("OPENCV_FOR_THREADS_NUM", threads.WORKERS_VARIABLE)}
    return {**env, **extra}


def test_cli_applies_the_default_before_torch_starts(tmp_path):
    count, omp, pool, policy = _threads_in_fresh_process(_clean_env(), ["info", str(tmp_path / "missing")])
    assert count == str(default_threads()) and omp == pool == "1" and policy == "PASSIVE"


def test_flag_beats_the_environment_and_the_environment_beats_the_default(tmp_path):
    count, _, pool, policy = _threads_in_fresh_process(_clean_env(OMP_NUM_THREADS="3", OMP_WAIT_POLICY="ACTIVE"),
                                                       ["info", str(tmp_path / "missing")])
    assert (count, pool, policy) == ("3", "1", "ACTIVE")
    count, _, pool, _ = _threads_in_fresh_process(_clean_env(OMP_NUM_THREADS="3"), ["--threads", "1", "info", "-"])
    assert (count, pool) == ("1", "1")


def test_a_child_process_inherits_the_count_not_torchs_one_thread(tmp_path):
    """``colonslam live`` starts its mapping process as a child: it must get the parent's workers."""
    parent = _clean_env(**{threads.WORKERS_VARIABLE: "3", "OMP_NUM_THREADS": "1"})  # what a parent exports
    count, omp, pool, _ = _threads_in_fresh_process(parent, ["info", str(tmp_path / "missing")])
    assert (count, omp, pool) == ("3", "1", "1")


def test_configure_tells_libraries_already_loaded(two_workers):
    import cv2
    import torch

    assert workers() == 2 and torch.get_num_threads() == 1 and cv2.getNumThreads() == 1
    assert os.environ["OMP_NUM_THREADS"] == "1"
    configure_threads(4)  # OpenCV's pool, the front end's, takes half
    assert workers() == 4 and cv2.getNumThreads() == 2 and torch.get_num_threads() == 1


def test_parallel_map_runs_calls_side_by_side_and_keeps_the_order(two_workers):
    meeting = threading.Barrier(2, timeout=20)  # broken (an exception) unless two calls run at once

    def square(x: int) -> tuple[int, str]:
        if x < 2:
            meeting.wait()
        return x * x, threading.current_thread().name

    found = parallel_map(square, range(6))
    assert [v for v, _ in found] == [x * x for x in range(6)]
    assert {name for _, name in found[:2]} != {threading.current_thread().name}


def test_parallel_map_nested_runs_inline_and_raises_the_first_error(two_workers):
    outer = parallel_map(lambda x: parallel_map(lambda y: (x, y, threading.current_thread().name), range(3)), range(2))
    for rows in outer:  # each inner map ran in the worker that called it: no wait on a busy pool
        assert len({name for *_, name in rows}) == 1

    def fail(x: int) -> int:
        if x == 3:
            raise ValueError("three")
        return x

    with pytest.raises(ValueError, match="three"):
        parallel_map(fail, range(5))


def test_intra_op_gives_torch_the_threads_and_maps_sequentially(two_workers):
    import torch

    with intra_op() as count:
        assert count == 2 and torch.get_num_threads() == 2
        names = {name for name in parallel_map(lambda _: threading.current_thread().name, range(4))}
        assert names == {threading.current_thread().name}
    assert torch.get_num_threads() == 1


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_starts_with_one_worker_and_no_pool(two_workers):
    parallel_map(abs, [-1, -2])  # the parent's pool exists now
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: the parent's workers are not here, so a pool would hang
        os.close(read)
        os.write(write, json.dumps([workers(), threads._pool is None, parallel_map(abs, [-3, -4])]).encode())
        os._exit(0)
    os.close(write)
    with os.fdopen(read) as pipe:
        answer = json.loads(pipe.read() or "null")
    os.waitpid(pid, 0)
    assert answer == [1, True, [3, 4]]


def test_workers_match_pairs_exactly_as_one_thread(two_workers):
    """LightGlue on two workers: every pair's matches equal to the one-thread call, bit for bit."""
    import cv2

    from colonslam.features.local import ExtractorConfig
    from colonslam.features.matching import LightGlueMatcher, MatcherConfig

    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (5, 5), 0)
    images = [np.roll(base, (3 * k, 5 * k), axis=(0, 1)) for k in range(4)]
    matcher = LightGlueMatcher("xfeat+lighterglue", MatcherConfig(extractor=ExtractorConfig(max_keypoints=256)))
    feats = matcher.extractor.extract(images)
    pairs = [(feats[a], feats[b]) for a in range(4) for b in range(4) if a != b]
    assert matcher.pairs_at_once == 2
    together = matcher.match_batch(pairs)
    alone = [matcher.match_features(a, b) for a, b in pairs]
    assert all(np.array_equal(x, y) for x, y in zip(together, alone))
    assert sum(len(m) for m in alone) > 0


def test_the_map_is_the_same_on_any_number_of_workers(tiny_sequence, tiny_full_map, tmp_path):
    """The tiny colon's full map on two workers: the decisions of the one-thread map, score for score."""
    from conftest import TINY_FULL

    from colonslam.cli import main

    before = workers()
    try:
        assert main(["--threads", "2", "run", str(tiny_sequence), "--out", str(tmp_path / "map"), *TINY_FULL,
                     "--no-register"]) == 0
    finally:
        configure_threads(before)

    def decided(folder) -> list[tuple]:
        decisions = json.loads((folder / "map.json").read_text())["decisions"]
        return [(d["submap"], d["node"], d["trigger"], d["score_l"], d["lg_matches"], d["window"]) for d in decisions]

    assert decided(tmp_path / "map") == decided(tiny_full_map)
    assert (tmp_path / "map" / "results.txt").read_text() == (tiny_full_map / "results.txt").read_text()
