"""Debian's chromium, headless, driven by playwright: what the explorer's browser tests share."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader", "--host-resolver-rules=MAP rebind.example 127.0.0.1"]
VIEWPORT = {"width": 1400, "height": 900}


def sync_playwright():
    if not CHROMIUM.exists():
        pytest.skip(f"Debian's chromium is not installed at {CHROMIUM} "
                    "(apt-get install -y chromium chromium-driver)")
    return pytest.importorskip("playwright.sync_api").sync_playwright


def launch(playwright, user_data_dir: Path):
    return playwright.chromium.launch_persistent_context(
        str(user_data_dir), executable_path=str(CHROMIUM), headless=True, args=FLAGS,
        viewport=VIEWPORT, accept_downloads=True)


def wait_for(predicate, timeout: float = 20.0, what: str = "condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def open_explorer(context, url: str):
    """A page showing the explorer, connected, with the software-WebGL notice closed."""
    page = context.new_page()
    page.goto(url)
    page.wait_for_function("() => !document.body.innerText.includes('Connecting')", timeout=60000)
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():  # the "software WebGL" notice would cover the panel's bottom
        try:
            close.first.click(timeout=5000, no_wait_after=True)
        except Exception:  # a second tab may be throttled in the background: the notice does no harm there
            pass
    return page


def wait_text(page, text: str, timeout_ms: int = 60000) -> None:
    """A deadline, not a timing: software WebGL on a loaded 2-core machine can starve the page's
    script for many seconds while a scene arrives."""
    try:
        page.wait_for_function("(t) => document.body.innerText.includes(t)", arg=text, timeout=timeout_ms,
                               polling=250)
    except Exception as exc:
        if "Timeout" not in type(exc).__name__:
            raise
        body = page.inner_text("body")
        raise AssertionError(f"the page never showed {text!r}; it shows:\n{body[:4000]}") from None


def choose(page, combobox: str, option: str) -> None:
    """Pick the option starting with ``option`` in the dropdown labelled ``combobox``."""
    page.get_by_role("combobox", name=combobox, exact=True).click()
    page.get_by_role("option", name=option).first.click()
