"""Free heap pages go back to the system after a decision, so a long live run's memory follows the map."""

from __future__ import annotations

import os
import sys

import pytest

from colonslam.memory import release_free_memory


def _resident_mib() -> float:
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc_trim")
def test_freed_heap_pages_are_returned():
    blocks = [bytearray(64 * 1024) for _ in range(3000)]  # 190 MiB in heap-sized pieces
    kept = blocks[::100]  # a few survivors pin the heap's top, as a decision's leftovers do
    del blocks
    before = _resident_mib()
    assert release_free_memory()
    assert before - _resident_mib() > 100
    assert len(kept) == 30


def test_the_loop_returns_free_memory_after_each_decision(monkeypatch):
    from topo_fakes import TableScorer, make_submap

    from colonslam.topo import slam

    calls = []
    monkeypatch.setattr(slam, "release_free_memory", lambda: calls.append(1) or True)
    loop = slam.ColonSLAM(slam.SLAMConfig(mode="network"), TableScorer(lambda q, r: 0.1))
    for k in range(4):
        loop.process(make_submap(k))
    assert len(calls) == 4
