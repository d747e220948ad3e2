"""``colonslam explore`` and ``colonslam export`` from the command line."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from conftest import http_status

from colonslam.cli import main
from colonslam.io.ply import read_points_ply
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer.access import is_loopback
from colonslam_explorer.command import safety_notice
from colonslam_explorer.export import export_filename

REPO = Path(__file__).resolve().parents[1]
COLONSLAM = [sys.executable, "-m", "colonslam.cli"]


@pytest.fixture(scope="module")
def tiny_map(tmp_path_factory):
    return write_synthetic_dataset(tmp_path_factory.mktemp("explorer_cli"), 8, seed=21, points=40)


def test_explore_with_moved_sequence_exits_2_naming_the_folder(tmp_path, capsys):
    map_dir = write_synthetic_dataset(tmp_path, 3, seed=22, points=5)
    (tmp_path / "sequence").rename(tmp_path / "moved")
    assert main(["explore", str(map_dir), "--port", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert str(tmp_path / "sequence") in err and "does not exist" in err


def test_explore_rejects_bad_host_port_and_labels(tiny_map, tmp_path, capsys):
    assert main(["explore", str(tiny_map), "--host", "203.0.113.7", "--port", "0"]) == 2
    assert "cannot listen on host" in capsys.readouterr().err
    assert main(["explore", str(tiny_map), "--port", "70000"]) == 2
    assert "--port must be" in capsys.readouterr().err
    assert main(["explore", str(tiny_map), "--labels", str(tmp_path / "none.txt")]) == 2
    assert "labels file does not exist" in capsys.readouterr().err


def test_safety_notice():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")
    text, warning = safety_notice("127.0.0.1", 8080)
    assert not warning and "only" in text
    text, warning = safety_notice("localhost", 8080)
    assert not warning and "localhost:8080 only" in text
    text, warning = safety_notice("0.0.0.0", 8080)
    assert warning and "patient" in text and "WARNING" in text
    text, warning = safety_notice("::", 8080)
    assert warning and "[::]:8080 (every IPv6 interface" in text and ":::" not in text


def _serve(args: list[str], timeout: float = 60.0, env: dict | None = None,
           preexec_fn=None) -> tuple[subprocess.Popen, str, int, str]:
    proc = subprocess.Popen([*COLONSLAM, "explore", *args], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, preexec_fn=preexec_fn,
                            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
    out, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        out.append(line)
        match = re.search(r"open http://(?:127\.0\.0\.1|localhost|\[::1\]):(\d+)/\?token=(\S+)", line)
        if match:
            out.append(proc.stdout.readline() if "0.0.0.0" in args else "")
            return proc, "".join(out), int(match.group(1)), match.group(2)
    proc.kill()
    raise AssertionError(f"explorer did not print its URL: {''.join(out)} {proc.stderr.read()}")


def _raw_get(port: int, path: str) -> bytes:
    """An HTTP GET with the path sent as is (urllib would normalise the dots away)."""
    with socket.create_connection(("127.0.0.1", port), timeout=10) as sock:
        sock.sendall(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n".encode())
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=20)


def test_explore_serves_with_a_token_and_says_where_and_to_whom(tiny_map):
    proc, out, port, token = _serve([str(tiny_map), "--port", "0"])
    try:
        assert port > 0 and "127.0.0.1:" in out and "only" in out and "correctness from" in out
        assert len(token) >= 24
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/?token={token}", timeout=10) as response:
            assert response.status == 200 and b"<html" in response.read().lower()
        assert http_status(f"http://127.0.0.1:{port}/") == 403
        assert http_status(f"http://127.0.0.1:{port}/?token=x{token}") == 403
        for path in ("/../../../../etc/passwd", "/%2e%2e/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
                     f"/../../../../etc/passwd?token={token}", f"/%2e%2e/%2e%2e/%2e%2e/etc/passwd?token={token}"):
            assert b"root:" not in _raw_get(port, path)  # the page serves its own files only
    finally:
        _stop(proc)
    assert proc.returncode == 130


def test_explore_started_as_a_background_job_still_stops_on_interrupt(tiny_map):
    """A script's `colonslam explore MAP &` starts it with SIGINT ignored; Ctrl+C must still stop it."""
    proc, _, _, _ = _serve([str(tiny_map), "--port", "0"],
                           preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        _stop(proc)
    finally:
        proc.kill()
    assert proc.returncode == 130


def test_explore_token_from_option_or_environment_and_localhost_is_local(tiny_map):
    proc, out, port, token = _serve([str(tiny_map), "--port", "0", "--host", "localhost"],
                                    env={"COLONSLAM_EXPLORER_TOKEN": "from-the-environment-42"})
    try:
        assert token == "from-the-environment-42" and "WARNING" not in out
        assert f"open http://localhost:{port}/?token=" in out
        assert http_status(f"http://127.0.0.1:{port}/?token={token}") == 200
    finally:
        _stop(proc)
    assert "WARNING" not in proc.stderr.read()


def test_explore_rejects_a_bad_token(tiny_map, capsys):
    assert main(["explore", str(tiny_map), "--port", "0", "--token", "short"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--token must be" in err and "Traceback" not in err


def test_explore_on_all_interfaces_warns(tiny_map):
    proc, out, port, token = _serve([str(tiny_map), "--host", "0.0.0.0", "--port", "0"])
    try:
        assert f"from another computer: http://{socket.gethostname()}:{port}/?token={token}" in out
        assert http_status(f"http://127.0.0.1:{port}/?token={token}") == 200
        assert http_status(f"http://127.0.0.1:{port}/") == 403
    finally:
        _stop(proc)
    err = proc.stderr.read()
    assert "WARNING" in err and "patient" in err and f"0.0.0.0:{port} (every IPv4 interface" in err


def test_export_one_node_and_all_nodes(tiny_map, tmp_path, capsys):
    from colonslam.topo.map import load_map

    tmap = load_map(tiny_map)
    node = max(range(len(tmap.nodes)), key=lambda n: len(tmap.nodes[n]))
    out = tmp_path / "node.ply"
    assert main(["export", str(tiny_map), "--node", str(node), "--out", str(out)]) == 0
    points, colors, extra = read_points_ply(out)
    assert len(points) == 40 * len(tmap.nodes[node]) and colors is not None
    assert sorted(set(extra["submap"].tolist())) == sorted(tmap.nodes[node])
    assert f"{len(points)} points" in capsys.readouterr().out

    folder = tmp_path / "all"
    assert main(["export", str(tiny_map), "--all", str(folder), "--colors", "submap"]) == 0
    assert sorted(p.name for p in folder.iterdir()) == [export_filename(n) for n in range(len(tmap.nodes))]
    total = sum(len(read_points_ply(p)[0]) for p in folder.iterdir())
    assert total == 40 * tmap.num_submaps


def test_export_errors_exit_2(tiny_map, tmp_path, capsys):
    assert main(["export", str(tiny_map), "--node", "999", "--out", str(tmp_path / "x.ply")]) == 2
    assert "node 999 does not exist" in capsys.readouterr().err
    assert not (tmp_path / "x.ply").exists()
    assert main(["export", str(tiny_map)]) == 2
    assert "--node N --out FILE.ply or --all DIR" in capsys.readouterr().err
    assert main(["export", str(tiny_map), "--node", "0"]) == 2
    assert "--node needs --out" in capsys.readouterr().err


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


def test_second_round_bad_input_is_one_line_exit_2(tiny_map, tmp_path, capsys):
    from colonslam.topo.map import Decision
    from colonslam.topo.reuse import ReuseResult, save_localization

    labels = tmp_path / "labels.txt"
    labels.write_text("0-3\n1-99\n")  # submap 99: not in this map's 8-submap sequence
    for extra in ([], ["--annotate"]):
        assert main(["explore", str(tiny_map), "--labels", str(labels), "--port", "0", *extra]) == 2
        err = _one_line_error(capsys)
        assert str(labels) in err and "submap 99 is not in the sequence" in err
    assert main(["explore", str(tiny_map), "--annotate", "--port", "0"]) == 2
    assert "--annotate needs --labels" in _one_line_error(capsys)
    assert main(["explore", str(tiny_map), "--annotate", "--labels", str(tmp_path / "no" / "l.txt")]) == 2
    assert "does not exist" in _one_line_error(capsys)

    other = write_synthetic_dataset(tmp_path / "other", 4, seed=23, points=5)
    save_localization(ReuseResult([Decision(0, 0, False, "lightglue", lg_matches=90)]), tmp_path / "loc", other,
                      tmp_path / "other" / "sequence")
    assert main(["explore", str(tiny_map), "--localization", str(tmp_path / "loc"), "--port", "0"]) == 2
    err = _one_line_error(capsys)
    assert "localization in another map" in err and str(tmp_path / "loc") in err
    assert main(["explore", str(tiny_map), "--localization", str(tmp_path / "nothing"), "--port", "0"]) == 2
    assert "localization file does not exist" in _one_line_error(capsys)
    (tmp_path / "notjson").mkdir()
    (tmp_path / "notjson" / "localization.json").write_text("{")
    assert main(["explore", str(tiny_map), "--localization", str(tmp_path / "notjson"), "--port", "0"]) == 2
    assert "not valid JSON for a localization" in _one_line_error(capsys)

    assert main(["explore", str(tiny_map), "--correct", "--corrections-out", str(tiny_map), "--port", "0"]) == 2
    assert "never modify" in _one_line_error(capsys)
    assert main(["explore", str(tiny_map), "--correct", "--corrections-out", str(other), "--port", "0"]) == 2
    assert "already holds a map" in _one_line_error(capsys)
    assert main(["explore", str(tiny_map), "--corrections-out", str(tmp_path / "x"), "--port", "0"]) == 2
    assert "goes with --correct" in _one_line_error(capsys)

    assert main(["snapshot", str(tiny_map), "--out", str(tmp_path)]) == 2
    assert "is a folder" in _one_line_error(capsys)
    assert main(["snapshot", str(tiny_map), "--out", str(tmp_path / "x.html"), "--max-mb", "0.001"]) == 2
    assert "over the --max-mb budget" in _one_line_error(capsys)
    assert not (tmp_path / "x.html").exists()
