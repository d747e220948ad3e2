"""Debian's chromium, headless, driven by playwright: what the explorer's browser tests
(``tests/chromium.py``) and the documentation tools (``explorer_screenshot.py``,
``explorer_tour.py``) share. A tool of the repository: not installed.
"""

from __future__ import annotations

import time
from pathlib import Path

from colonslam.errors import ColonSLAMError

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader", "--host-resolver-rules=MAP rebind.example 127.0.0.1"]
VIEWPORT = {"width": 1400, "height": 900}


def missing() -> tuple[Path | None, str] | None:
    """What is not installed for driving the browser, as (path, what to do); None when nothing is."""
    if not CHROMIUM.exists():
        return CHROMIUM, "Debian's chromium is not installed here (apt-get install -y chromium chromium-driver)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return None, "playwright is not installed (the test extra: pip install -e '.[test]')"
    return None


def sync_playwright():
    """playwright's ``sync_playwright``; a ``ColonSLAMError`` saying what to install when it cannot run."""
    absent = missing()
    if absent is not None:
        raise ColonSLAMError(*absent)
    from playwright.sync_api import sync_playwright as playwright

    return playwright


# Deadlines, not timings: SwiftShader renders on the CPU, and on a loaded 2-core machine the
# page's script can be starved for tens of seconds while a scene arrives.
DEADLINE_MS = 180_000


def launch(playwright, user_data_dir: Path):
    context = playwright.chromium.launch_persistent_context(
        str(user_data_dir), executable_path=str(CHROMIUM), headless=True, args=FLAGS,
        viewport=VIEWPORT, accept_downloads=True)
    context.set_default_timeout(DEADLINE_MS)
    return context


def wait_for(predicate, timeout: float = DEADLINE_MS / 1000, what: str = "condition"):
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
    page.wait_for_function("() => !document.body.innerText.includes('Connecting')", polling=250)
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():  # the "software WebGL" notice would cover the panel's bottom
        try:
            close.first.click(timeout=5000, no_wait_after=True)
        except Exception:  # a second tab may be throttled in the background: the notice does no harm there
            pass
    return page


def wait_text(page, text: str, timeout_ms: int = DEADLINE_MS) -> None:
    try:
        page.wait_for_function("(t) => document.body.innerText.includes(t)", arg=text, timeout=timeout_ms,
                               polling=250)
    except Exception as exc:
        if "Timeout" not in type(exc).__name__:
            raise
        body = page.inner_text("body")
        raise AssertionError(f"the page never showed {text!r}; it shows:\n{body[:4000]}") from None


def choose(page, combobox: str, option: str) -> None:
    """Pick the option starting with ``option`` in the dropdown labelled ``combobox``, in that tab brought to
    the front as a user would: a background tab's animation frames are throttled, and every click waits for
    two of them (seconds per click otherwise)."""
    page.bring_to_front()
    page.get_by_role("combobox", name=combobox, exact=True).click()
    page.get_by_role("option", name=option).first.click()
