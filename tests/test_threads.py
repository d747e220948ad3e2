"""The CPU thread defaults: half the usable cores, the user's own variables respected."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from colonslam.threads import configure_threads, default_threads


@pytest.mark.parametrize("cores, threads", [(1, 1), (2, 1), (3, 1), (4, 2), (16, 8)])
def test_default_leaves_half_the_cores_free(cores, threads):
    assert default_threads(cores) == threads


def _threads_in_fresh_process(env: dict[str, str], argv: list[str]) -> list[str]:
    """(threads chosen, torch's pool size, wait policy) in a process where torch starts after the CLI."""
    code = (f"import os; from colonslam.cli import main; main({argv!r}); import torch; "
            "print('THREADS', os.environ['OMP_NUM_THREADS'], torch.get_num_threads(), os.environ['OMP_WAIT_POLICY'])")
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    out = run.stdout.split()
    return out[out.index("THREADS") + 1:]


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("OMP_") and k != "OPENCV_FOR_THREADS_NUM"}
    return {**env, **extra}


def test_cli_applies_the_default_before_torch_starts(tmp_path):
    threads, pool, policy = _threads_in_fresh_process(_clean_env(), ["info", str(tmp_path / "missing")])
    assert threads == pool == str(default_threads()) and policy == "PASSIVE"


def test_flag_beats_the_environment_and_the_environment_beats_the_default(tmp_path):
    threads, _, policy = _threads_in_fresh_process(_clean_env(OMP_NUM_THREADS="3", OMP_WAIT_POLICY="ACTIVE"),
                                                   ["info", str(tmp_path / "missing")])
    assert (threads, policy) == ("3", "ACTIVE")
    threads, pool, _ = _threads_in_fresh_process(_clean_env(OMP_NUM_THREADS="3"), ["--threads", "1", "info", "-"])
    assert threads == pool == "1"


def test_configure_tells_libraries_already_loaded():
    import torch

    before = torch.get_num_threads()
    saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENCV_FOR_THREADS_NUM")}
    try:
        assert configure_threads(2) == 2
        assert torch.get_num_threads() == 2
        assert os.environ["OMP_NUM_THREADS"] == "2"
        import cv2

        assert configure_threads(1) == 1 and cv2.getNumThreads() == 1 and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
