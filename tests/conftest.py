"""Shared fixtures: the real sample data (when COLONSLAM_SHARED names it) and tiny generated sequences."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("COLONSLAM_SHARED", REPO.parent / "shared"))
ENDOMAPPER = SHARED / "data" / "endomapper_keyframes"
GCA_COLON = SHARED / "data" / "gca_colon" / "EdinGCA_3D_00020"
ARTIFACTS = REPO / "test-artifacts"


@pytest.fixture(scope="session")
def endomapper() -> Path:
    if not ENDOMAPPER.is_dir():
        pytest.skip(f"real Endomapper sample not found at {ENDOMAPPER} (set COLONSLAM_SHARED)")
    return ENDOMAPPER


@pytest.fixture(scope="session")
def gca_colon() -> Path:
    if not GCA_COLON.is_dir():
        pytest.skip(f"CT colon mesh not found at {GCA_COLON} (set COLONSLAM_SHARED)")
    return GCA_COLON


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="session")
def tiny_sequence(tmp_path_factory) -> Path:
    """The simulator's ``tiny`` profile (seed 0: 10 submaps, labels, ground truth), built once per session."""
    from colonslam.sim.sequences import simulate_profile

    out = tmp_path_factory.mktemp("simulated") / "tiny"
    simulate_profile(out, "tiny", seed=0)
    return out


# A demo-profile seed outside the shipped checkpoint's training (1000-1999) and calibration (2000-2999) seeds.
HELD_OUT_DEMO_SEED = 3000


@pytest.fixture(scope="session")
def demo_colon(tmp_path_factory) -> Path:
    """A whole demo-profile colon (35 submaps, ~540 keyframes; a minute to simulate on 2 cores), built
    once per session and read only by its users: the shipped network's held-out tests and the
    ground-truth ceiling both need a whole colon, not a particular one."""
    from colonslam.sim.sequences import simulate_profile

    out = tmp_path_factory.mktemp("demo_colon") / f"demo_{HELD_OUT_DEMO_SEED}"
    simulate_profile(out, "demo", seed=HELD_OUT_DEMO_SEED)
    return out


# The full method as the end-to-end tests run it: the shipped L, XFeat + LighterGlue, at most 6 LightGlue
# pairs per submap (the CPU profile's budget would take minutes on 2 cores).
TINY_FULL = ["--mode", "full", "--set", "matcher=xfeat+lighterglue", "--set", "lg_max_pairs=6"]


@pytest.fixture(scope="session")
def tiny_full_map(tiny_sequence, tmp_path_factory) -> Path:
    """``colonslam run`` of the tiny colon with ``TINY_FULL`` (one torch thread), built once and read
    only: the end-to-end tests check it, and the live replay and the online API must decide as it did."""
    from colonslam.cli import main

    out = tmp_path_factory.mktemp("tiny_full_map") / "full"
    assert main(["--threads", "1", "run", str(tiny_sequence), "--out", str(out), *TINY_FULL, "--no-register"]) == 0
    return out


def random_rigid(rng: np.random.Generator) -> np.ndarray:
    """A random rotation (the simulator's) and a unit-scale translation, as a 4x4 pose."""
    from colonslam.sim.geometry import random_rotation

    pose = np.eye(4)
    pose[:3, :3] = random_rotation(rng)
    pose[:3, 3] = rng.normal(size=3)
    return pose


@pytest.fixture(scope="session")
def tiny_video(tmp_path_factory) -> Path:
    """Simulated once per run (read only by its users): the front end's and the live run's tests share it."""
    import torch
    from tiny_video import simulate_tiny_video

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return simulate_tiny_video(tmp_path_factory.mktemp("tiny_video") / "sim")
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="module")
def one_torch_thread():
    """On a shared 2-core machine two torch threads spin against other processes (10x slower)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def http_status(url: str) -> int:
    """The HTTP status a GET of ``url`` answers (an error status too, not an exception)."""
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=10) as response:
            return response.status
    except urllib.error.HTTPError as exc:
        return exc.code
