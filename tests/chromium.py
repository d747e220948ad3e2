"""The browser helpers of ``tools/browser.py`` for pytest: where chromium or playwright is missing a
browser test skips, with the reason, instead of failing."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import browser  # noqa: E402
from browser import CHROMIUM, DEADLINE_MS, FLAGS, VIEWPORT, choose, launch, open_explorer, wait_for, wait_text  # noqa: E402

__all__ = ["CHROMIUM", "DEADLINE_MS", "FLAGS", "VIEWPORT", "choose", "launch", "open_explorer", "sync_playwright",
           "wait_for", "wait_text"]


def sync_playwright():
    absent = browser.missing()
    if absent is not None:
        pytest.skip(absent[1])
    return browser.sync_playwright()
