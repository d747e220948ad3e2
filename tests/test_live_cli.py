"""``colonslam live`` as a user runs it, with the shipped models: the same decisions as ``colonslam run``,
Ctrl-C then ``--resume`` to the same map, the explorer served on the growing map with its token, and a
mapping process killed under it while the explorer keeps serving the last map; bad input is one line."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import http_status

from colonslam.cli import main
from colonslam.io.sequence import read_sequence
from colonslam.live import LiveOptions, run_live
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import load_map
from colonslam.topo.synthetic import write_synthetic_sequence

REPO = Path(__file__).resolve().parents[1]
COLONSLAM = [sys.executable, "-m", "colonslam.cli", "--threads", "1"]
RETRIEVAL = ["--mode", "retrieval"]

pytestmark = pytest.mark.slow


def decisions_of(tmap) -> list[dict]:
    return [{k: v for k, v in d.to_dict().items() if k not in ("elapsed_ms", "cpu_ms")} for d in tmap.decisions]


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    """16 submaps of 5 keyframes, 1-1.5 s of video each, with revisits the retrieval baseline finds."""
    root = tmp_path_factory.mktemp("live_cli") / "sequence"
    write_synthetic_sequence(root, 16, seed=11, points=60)
    return root


@pytest.fixture(scope="module")
def offline(synthetic, tmp_path_factory):
    out = tmp_path_factory.mktemp("live_cli_run") / "map"
    assert subprocess.run([*COLONSLAM, "run", str(synthetic), "--out", str(out), *RETRIEVAL, "--no-register"], cwd=REPO,
                          capture_output=True).returncode == 0
    return load_map(out)


def test_the_tiny_colon_replayed_live_decides_as_run(tiny_sequence, tiny_full_map, tmp_path, one_torch_thread):
    """The full method with the shipped L and XFeat + LighterGlue (its pair budget capped, as in the loop's
    own end-to-end test) against the session's ``colonslam run`` map of the same settings (conftest's
    ``TINY_FULL``, one torch thread as here); the live run loads its own models."""
    config = SLAMConfig(mode="full", matcher="xfeat+lighterglue", lg_max_pairs=6)
    offline = load_map(tiny_full_map)
    assert {k: offline.config[k] for k in ("mode", "matcher", "lg_max_pairs")} == \
        {"mode": config.mode, "matcher": config.matcher, "lg_max_pairs": config.lg_max_pairs}
    result = run_live(tiny_sequence, tmp_path / "live", config, LiveOptions(paced=False))
    assert result.finished and decisions_of(load_map(tmp_path / "live" / "map")) == decisions_of(offline)
    assert any(not d.new_node for d in offline.decisions[1:])  # it localizes something: the match means something


def test_ctrl_c_then_resume_gives_the_map_of_run(synthetic, offline, tmp_path):
    out = tmp_path / "live"
    command = [*COLONSLAM, "live", str(synthetic), "--out", str(out), *RETRIEVAL, "--speed", "4", "--no-explorer"]
    proc = subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    decided = 0
    for line in proc.stdout:
        decided += line.startswith("colonslam live: submap ")
        if decided == 3:
            proc.send_signal(signal.SIGINT)
            break
    proc.communicate(timeout=120)
    assert proc.returncode == 130
    stopped = load_map(out / "map")  # a valid map, and a sequence that reads
    assert 3 <= len(stopped.decisions) < len(offline.decisions)
    assert decisions_of(stopped) == decisions_of(offline)[:len(stopped.decisions)]
    assert len(read_sequence(out / "sequence")) >= len(stopped.decisions)
    assert json.loads((out / "live.json").read_text())["state"] == "interrupted"
    done = subprocess.run([*command, "--resume"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert decisions_of(load_map(out / "map")) == decisions_of(offline)
    assert f"{len(offline.decisions)} submaps -> {len(offline.nodes)} nodes" in done.stdout


def _wait(predicate, timeout: float = 180.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := predicate():
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_the_explorer_serves_the_growing_map_and_outlives_a_killed_mapping_process(synthetic, tmp_path):
    out = tmp_path / "live"
    proc = subprocess.Popen([*COLONSLAM, "live", str(synthetic), "--out", str(out), *RETRIEVAL, "--speed", "1",
                             "--port", "0", "--quiet"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        lines = []
        match = _wait(lambda: (lines.append(proc.stdout.readline()) or
                               re.search(r"open http://127\.0\.0\.1:(\d+)/\?token=(\S+)", lines[-1])), what="the URL")
        port, token = int(match.group(1)), match.group(2)
        assert "only" in "".join(lines) and http_status(f"http://127.0.0.1:{port}/") == 403
        assert http_status(f"http://127.0.0.1:{port}/?token={token}") == 200
        _wait(lambda: (out / "map" / "map.json").is_file(), what="the first map")
        worker = int(Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()[0])
        _wait(lambda: len(load_map(out / "map").decisions) >= 2, what="two decisions")
        os.kill(worker, signal.SIGKILL)
        notice = _wait(lambda: (line := proc.stdout.readline()) and "killed" in line and line, what="the notice")
        assert "the mapping process was killed (signal 9)" in notice and "still serving" in notice
        assert http_status(f"http://127.0.0.1:{port}/?token={token}") == 200 and proc.poll() is None
        assert len(load_map(out / "map").decisions) >= 2  # whole
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    assert proc.returncode == 130


def test_bad_input_is_one_line_and_exit_2(synthetic, tmp_path, capsys):
    cases = [(["live", str(tmp_path / "none"), "--out", str(tmp_path / "o")], "input does not exist"),
             (["live", str(synthetic), "--out", str(tmp_path / "o"), "--speed", "0"], "--speed"),
             (["live", str(synthetic), "--out", str(tmp_path / "o"), "--crop", "0,0,8,8"], "not to a sequence"),
             (["live", str(synthetic), "--out", str(tmp_path / "o"), "--resume"], "no live run to resume"),
             (["live", str(synthetic), "--out", str(synthetic / "inside")], "overlaps the input"),
             (["live", str(synthetic), "--out", str(tmp_path / "o"), "--set", "m=-1"], "m")]
    for argv, expected in cases:
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err and expected in err, (argv, err)
    assert not (tmp_path / "o").exists()
