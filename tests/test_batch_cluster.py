"""``colonslam batch --address``: joining a Ray cluster started beforehand with ``ray start --head``."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    """A one-node cluster in its own session, so that its whole process group can be stopped."""
    ray_cli = shutil.which("ray", path=os.path.dirname(sys.executable)) or shutil.which("ray")
    if ray_cli is None:
        pytest.skip("the ray command is not installed")
    port = free_port()
    env = os.environ | {"RAY_USAGE_STATS_ENABLED": "0"}
    head = subprocess.Popen([ray_cli, "start", "--head", "--block", f"--port={port}", "--num-cpus=1",
                             "--node-ip-address=127.0.0.1", "--include-dashboard=false", "--disable-usage-stats"],
                            env=env, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    address = f"127.0.0.1:{port}"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                break
        if head.poll() is not None:
            pytest.fail("ray start --head exited")
        time.sleep(0.5)
    yield address
    os.killpg(head.pid, signal.SIGTERM)
    try:
        head.wait(timeout=5)
    except subprocess.TimeoutExpired:
        pass
    try:
        os.killpg(head.pid, signal.SIGKILL)  # whatever of the cluster is still there
    except ProcessLookupError:
        pass
    head.wait()
    # `ray start` names its cluster in a file a later plain ray.init() would try to join
    current = Path(os.environ.get("RAY_TMPDIR", "/tmp")) / "ray" / "ray_current_cluster"
    if current.is_file() and current.read_text().strip().endswith(f":{port}"):
        current.unlink()


def test_batch_joins_an_existing_cluster(cluster, tiny_sequence, tmp_path):
    out = tmp_path / "maps"
    done = subprocess.run([sys.executable, "-m", "colonslam.cli", "batch", str(tiny_sequence), "--out", str(out),
                           "--mode", "retrieval", "--address", cluster], capture_output=True, text=True, timeout=600, check=False,
                          env=os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert done.returncode == 0, done.stderr[-2000:]
    assert f"cluster at {cluster}" in done.stderr
    with open(out / "summary.csv", newline="") as f:
        [row] = list(csv.DictReader(f))
    assert row["status"] == "done" and row["submaps"] == "10"
    assert (out / tiny_sequence.name / "results.txt").read_text().count("\n") == int(row["nodes"])
