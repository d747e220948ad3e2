"""A map save killed at any step leaves the previous map or the new one, never a mix.

A forked child replaces map A by map B and is killed (SIGKILL, no cleanup) just before or just
after its k-th file-system step; k runs over every step of the save. After each kill the folder
must load and be exactly A or exactly B in all three files.
"""

from __future__ import annotations

import os
import shutil
import signal
import tempfile
from pathlib import Path

import networkx as nx
import pytest

from colonslam.errors import MapError
from colonslam.io import atomic
from colonslam.topo.map import Decision, load_map, replay, save_map

STEPS = [(tempfile, "mkdtemp"), (tempfile, "mkstemp"), (os, "replace"), (os, "rename"), (shutil, "rmtree"), (Path, "write_bytes"),
         (nx, "write_graphml"), (atomic, "exchange")]


def _maps():
    a = replay([Decision(0, 0, True, "first"), Decision(1, 1, True, "none"), Decision(2, 0, False, "network")])
    b = replay([Decision(0, 0, True, "first"), Decision(1, 0, False, "lightglue", lg_matches=300),
                Decision(2, 1, True, "none")])
    return a, b


def _state(map_dir: Path) -> tuple:
    tmap = load_map(map_dir)
    graph = nx.read_graphml(map_dir / "map.graphml")
    return (tmap.nodes, tmap.edges, (map_dir / "results.txt").read_text(),
            sorted(graph.nodes[n]["submaps"] for n in graph.nodes), sorted(p.name for p in map_dir.iterdir()))


def _killed_save(map_dir: Path, tmap, kill_at: int, after: bool, swap: bool) -> bool:
    """Save in a forked child killed at step ``kill_at``; True when the kill happened before the save ended."""
    pid = os.fork()
    if pid == 0:  # the child: count steps, die at the chosen one
        count = [0]

        def wrap(owner, name):
            real = getattr(owner, name)

            def step(*args, **kwargs):
                count[0] += 1
                if count[0] == kill_at and not after:
                    os.kill(os.getpid(), signal.SIGKILL)
                result = real(*args, **kwargs)
                if count[0] == kill_at and after:
                    os.kill(os.getpid(), signal.SIGKILL)
                return result
            setattr(owner, name, step)

        code = 3
        try:
            if not swap:
                atomic.exchange = lambda a, b: False
            for owner, name in STEPS:
                wrap(owner, name)
            save_map(tmap, map_dir)
            code = 0
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status) or os.WEXITSTATUS(status) == 0, "the save failed in the child"
    return os.WIFSIGNALED(status)


@pytest.mark.parametrize("swap", [True, False], ids=["atomic swap", "two renames"])
def test_killed_save_leaves_old_or_new_map(tmp_path, swap):
    a, b = _maps()
    save_map(b, tmp_path / "expected_b")
    new = _state(tmp_path / "expected_b")
    kills, finished = 0, False
    for kill_at in range(1, 100):
        for after in (False, True):
            map_dir = tmp_path / f"map_{kill_at}_{after}"
            save_map(a, map_dir)
            old = _state(map_dir)
            if not _killed_save(map_dir, b, kill_at, after, swap):
                assert _state(map_dir) == new
                finished = finished or not after
                continue
            kills += 1
            if not map_dir.exists():  # only between the two renames, without an atomic swap
                assert not swap
                with pytest.raises(MapError, match="interrupted save left the previous map"):
                    load_map(map_dir)
                previous = next(p for p in tmp_path.iterdir() if p.name.startswith(f".{map_dir.name}.previous-"))
                os.rename(previous, map_dir)
                assert _state(map_dir) == old
                continue
            assert _state(map_dir) in (old, new), (kill_at, after)
        if finished:
            break  # the save has fewer than kill_at steps: every step has been killed, before and after
    assert finished and kills >= 10


def test_exchange_swaps_two_folders(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    (tmp_path / "a" / "from_a").touch()
    if not atomic.exchange(tmp_path / "a", tmp_path / "b"):
        pytest.skip("no atomic exchange on this system (the two-rename path is tested above)")
    assert [p.name for p in (tmp_path / "b").iterdir()] == ["from_a"] and not any((tmp_path / "a").iterdir())


def test_save_through_a_link_writes_where_it_points(tmp_path):
    """A map folder reached by a symlink (another disk) is replaced at its target; the link stays."""
    a, b = _maps()
    save_map(a, tmp_path / "disk" / "map")
    os.symlink(tmp_path / "disk" / "map", tmp_path / "map")
    save_map(b, tmp_path / "map")
    assert (tmp_path / "map").is_symlink()
    assert load_map(tmp_path / "disk" / "map").nodes == b.nodes
    assert sorted(p.name for p in tmp_path.iterdir()) == ["disk", "map"]
    assert sorted(p.name for p in (tmp_path / "disk").iterdir()) == ["map"]


def _partials(map_dir: Path) -> list[Path]:
    return sorted(p for p in map_dir.parent.iterdir() if p.name.startswith(f".{map_dir.name}.")
                  and p.name.endswith(".partial"))


def _leftovers(map_dir: Path) -> list[Path]:
    """Everything a save of ``map_dir`` puts beside it: partial folders, a previous folder."""
    return sorted(p for p in map_dir.parent.iterdir() if p.name.startswith(f".{map_dir.name}."))


@pytest.mark.parametrize("swap", [True, False], ids=["atomic swap", "two renames"])
def test_the_next_save_removes_what_killed_saves_left(tmp_path, swap):
    """Every kill point, including the one after the swap where the partial folder holds the whole old
    map and, without an atomic swap, the ones between and after the two renames (a previous folder)."""
    a, b = _maps()
    held_old_map = previous_left = False
    for kill_at in range(1, 100):
        map_dir = tmp_path / f"map_{kill_at}"
        save_map(a, map_dir)
        if not _killed_save(map_dir, b, kill_at, after=True, swap=swap):
            break
        left = _leftovers(map_dir)
        held_old_map = held_old_map or any((p / "map.json").is_file() for p in left)
        previous_left = previous_left or any(".previous-" in p.name for p in left)
        save_map(b, map_dir)
        assert _leftovers(map_dir) == [], kill_at
        assert load_map(map_dir).nodes == b.nodes
    else:
        pytest.fail("the save never ended")
    assert held_old_map and previous_left == (not swap)


def _killed_write(path: Path, text: str) -> None:
    """A forked child writes ``path`` through ``atomic_path`` and is killed (SIGKILL) halfway."""
    pid = os.fork()
    if pid == 0:
        try:
            with atomic.atomic_path(path) as tmp:
                tmp.write_text(text[: len(text) // 2])
                os.kill(os.getpid(), signal.SIGKILL)
        finally:
            os._exit(3)
    _, status = os.waitpid(pid, 0)
    assert os.WIFSIGNALED(status)


def _temporaries(folder: Path, stem: str) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.name.startswith(f".{stem}.") and ".tmp" in p.name)


@pytest.mark.skipif(atomic.fcntl is None, reason="no flock on this system: nothing is cleaned")
def test_the_next_write_of_a_file_removes_the_temporaries_killed_writes_left(tmp_path):
    """A killed file write leaves its ``.STEM.XXXXXXXX.HOST.tmpSUFFIX``; the next write of the same file
    removes it, and leaves alone a live writer's temporary and those of other files."""
    target = tmp_path / "labels.txt"
    atomic.atomic_write_text(target, "0-2\n1\n")
    _killed_write(target, "0-1-2\n" * 100)
    _killed_write(tmp_path / "notes.txt", "kept\n")
    old_format = tmp_path / ".labels.abcd1234.tmp.txt"  # written before temporaries named their machine
    old_format.write_text("half")
    stale, others = _temporaries(tmp_path, "labels"), _temporaries(tmp_path, "notes")
    assert target.read_text() == "0-2\n1\n" and len(stale) == 2 and len(others) == 1
    with atomic.atomic_path(target) as busy:  # a live writer of the same file, mid-write
        busy.write_text("0\n1-2\n")
        atomic.atomic_write_text(target, "0-1\n2\n")
        assert _temporaries(tmp_path, "labels") == [busy] and busy.read_text() == "0\n1-2\n"
    assert target.read_text() == "0\n1-2\n" and _temporaries(tmp_path, "labels") == []
    assert _temporaries(tmp_path, "notes") == others  # another file's: its own next write removes it
    atomic.atomic_write_text(tmp_path / "notes.txt", "new\n")
    assert _temporaries(tmp_path, "notes") == []


@pytest.mark.skipif(atomic.fcntl is None, reason="no flock on this system: nothing is cleaned")
def test_the_feature_cache_sweeps_its_folder_once(tmp_path):
    """The cache writes thousands of entries into one folder: its killed writes are swept on its first
    write, not by listing the folder at every write; a FIFO named like an entry is refused, not opened."""
    import numpy as np
    from hostile import deadline, fifo

    from colonslam.errors import OutputError
    from colonslam.features.cache import ArrayCache

    cache = ArrayCache("trunk", disk_dir=tmp_path)
    _killed_write(tmp_path / "trunk" / "k1.npz", "x" * 100)
    assert len(_temporaries(tmp_path / "trunk", "k1")) == 1
    cache.put("k2", {"a": np.arange(3)})
    assert _temporaries(tmp_path / "trunk", "k1") == []
    assert sorted(p.name for p in (tmp_path / "trunk").iterdir()) == ["k2.npz"]
    fifo(tmp_path / "trunk" / "k3.npz")
    with deadline(20), pytest.raises(OutputError, match="k3.npz: is a FIFO, not a regular feature cache entry"):
        ArrayCache("trunk", disk_dir=tmp_path).get("k3")
    assert ArrayCache("trunk", disk_dir=tmp_path).get("k2")["a"].tolist() == [0, 1, 2]


@pytest.mark.skipif(atomic.fcntl is None, reason="no flock on this system: nothing is cleaned")
def test_a_partial_folder_a_live_writer_holds_is_left_alone(tmp_path):
    import fcntl

    a, b = _maps()
    map_dir = save_map(a, tmp_path / "map")
    host = atomic._host()
    busy, stale = tmp_path / f".map.abcd1234.{host}.partial", tmp_path / ".map.efgh5678.partial"  # (an older name)
    previous = tmp_path / ".map.previous-123"  # a save killed between its two renames (no atomic swap)
    others = [tmp_path / ".map2.abcd1234.partial", tmp_path / ".map.x.partial", tmp_path / ".map.previous-x",
              tmp_path / ".map.abcd1234.another-machine.partial"]  # its lock may only be held over there
    for folder in [busy, stale, previous, *others]:
        folder.mkdir()
        (folder / "map.json").write_text("{}")
    busy_previous = tmp_path / f".map.previous-{os.getpid()}.{host}"  # a live two-rename swap's old folder
    busy_previous.mkdir()
    holders = [os.open(folder, os.O_RDONLY) for folder in (busy, busy_previous)]  # flock is per open file:
    for holder in holders:  # this is what another process's writer holds
        fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        save_map(b, map_dir)
        assert busy.is_dir() and busy_previous.is_dir() and not stale.exists() and not previous.exists()
        assert all(p.is_dir() for p in others)
    finally:
        for holder in holders:
            os.close(holder)  # the writer ends (or dies): its folder is stale from now on
    save_map(a, map_dir)
    assert not busy.exists() and not busy_previous.exists() and all(p.is_dir() for p in others)
    assert load_map(map_dir).nodes == a.nodes


def test_extra_files_are_saved_in_the_same_folder_and_replaced_with_it(tmp_path):
    a, b = _maps()
    map_dir = tmp_path / "map"
    save_map(a, map_dir, extra={"batch.json": "{}\n", "evaluation.json": "{\"s\": 1}\n"})
    assert sorted(p.name for p in map_dir.iterdir()) == ["batch.json", "evaluation.json", "map.graphml", "map.json",
                                                         "results.txt"]
    assert (map_dir / "evaluation.json").read_text() == "{\"s\": 1}\n" and load_map(map_dir).nodes == a.nodes
    save_map(b, map_dir)  # the whole folder is replaced: no record of the earlier map survives beside the new one
    assert sorted(p.name for p in map_dir.iterdir()) == ["map.graphml", "map.json", "results.txt"]


def test_a_scratch_folder_is_removed_after_use_and_a_killed_ones_by_the_next(tmp_path):
    import fcntl

    host = atomic._host()
    stale, busy = tmp_path / f".trunk.abcd1234.{host}.scratch", tmp_path / f".trunk.efgh5678.{host}.scratch"
    other = tmp_path / f".trunk2.abcd1234.{host}.scratch"
    for folder in (stale, busy, other):
        folder.mkdir()
        (folder / "a.npy").write_bytes(b"x")
    holder = os.open(busy, os.O_RDONLY)  # a concurrent training run's
    fcntl.flock(holder, fcntl.LOCK_EX | fcntl.LOCK_NB)
    try:
        with atomic.scratch_folder(tmp_path, "trunk") as scratch:
            (scratch / "b.npy").write_bytes(b"y")
            assert scratch.name.startswith(".trunk.") and scratch.name.endswith(f".{host}.scratch")
            assert not stale.exists() and busy.is_dir() and other.is_dir()
            assert atomic._lock(scratch)[1] == "busy"  # held while in use: the next run leaves it alone
        assert not scratch.exists()
    finally:
        os.close(holder)
