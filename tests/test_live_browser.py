"""A live run watched in two real browsers (Debian's chromium, headless): nodes appear while a sequence
is replayed, the position highlight moves with each decision, and both browsers (each its own view)
end on the same map."""

from __future__ import annotations

import re
import threading

import numpy as np
import pytest
from chromium import CHROMIUM, DEADLINE_MS, FLAGS, VIEWPORT, open_explorer, wait_text
from chromium import sync_playwright as chromium_playwright
from live_fakes import PLACES, place_models, write_keyed_sequence

from colonslam.live import LiveOptions, run_live
from colonslam.live.folder import LiveFolder
from colonslam.topo.config import SLAMConfig
from colonslam_explorer.access import AccessPolicy, new_token
from colonslam_explorer.live import LiveFollower
from colonslam_explorer.server import open_server

pytestmark = pytest.mark.browser
FACTS = re.compile(r"(\d+) nodes? · (\d+) submaps?")


# Records every change of the map facts the page shows, as the page applies it (a loaded machine may
# starve the page's rendering for seconds; the record still holds every step it went through).
RECORD = """(pattern) => { window.__facts = []; const re = new RegExp(pattern);
    const look = () => { const m = document.body.innerText.match(re);
        if (m && m[0] !== window.__facts[window.__facts.length - 1]) window.__facts.push(m[0]); };
    new MutationObserver(look).observe(document.body, {subtree: true, childList: true, characterData: true});
    look(); }"""


def recorded(page) -> list[tuple[int, int]]:
    return [tuple(int(v) for v in FACTS.search(text).groups()) for text in page.evaluate("window.__facts")]


def test_two_browsers_watch_the_map_grow(tmp_path, artifacts):
    sync_playwright = chromium_playwright()
    sequence = write_keyed_sequence(tmp_path / "seq", seconds=3.0)  # a submap every 3 s of video
    token = new_token()
    server = open_server("127.0.0.1", 0, AccessPolicy(token=token))
    follower = LiveFollower(server, LiveFolder(tmp_path / "live"), poll_s=0.25).start()
    scorer, matcher = place_models()
    mapping = threading.Thread(target=run_live, args=(sequence, tmp_path / "live", SLAMConfig(mode="full"),
                                                      LiveOptions(paced=True)),
                               kwargs={"scorer": scorer, "matcher": matcher}, daemon=True)
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=FLAGS)
            try:
                url = f"http://127.0.0.1:{server.get_port()}/?token={token}"
                # two browsers (contexts: own windows, own cookies), each in the foreground
                pages = []
                for _ in range(2):
                    context = browser.new_context(viewport=VIEWPORT)
                    context.set_default_timeout(DEADLINE_MS)
                    pages.append(open_explorer(context, url))
                for page in pages:
                    wait_text(page, "waiting for the mapping side")
                    page.evaluate(RECORD, FACTS.pattern)
                mapping.start()
                markers = []  # where the first browser's position highlight is, as its tab draws it
                while mapping.is_alive():
                    tabs = list(follower.explorer.sessions.values()) if follower.explorer is not None else []
                    if tabs and tabs[0].graph.position_marker.visible:
                        markers.append(tuple(np.round(tabs[0].graph.position_marker.position, 3)))
                    mapping.join(0.3)
                final = follower.explorer.replay_at(None)
                nodes = len(final.nodes)
                for page in pages:
                    wait_text(page, f"{nodes} node{'s' if nodes != 1 else ''} · {len(PLACES)} submaps")
                    wait_text(page, "finished")
                steps = [recorded(page) for page in pages]
                assert len(steps[0]) >= 3 and steps[0] == sorted(steps[0]), steps  # the map grew in view ...
                assert steps[0][-1] == steps[1][-1] == (nodes, len(PLACES))  # ... to the same map in both
                assert all(b <= len(PLACES) for _, b in steps[1]) and steps[1] == sorted(steps[1])
                assert len(set(markers)) >= 3  # the current position moved with the decisions
                assert f"submap {len(PLACES) - 1} →" in pages[1].inner_text("body")
                assert len(follower.explorer.sessions) == 2  # one view per browser
                for tab in follower.explorer.sessions.values():
                    assert sum(look.visible for look in tab.graph.looks.values()) == nodes
                    assert follower.panel_of(tab).following
                pages[0].screenshot(path=str(artifacts / "live_browser.png"))
            finally:
                browser.close()
    finally:
        mapping.join(timeout=60)
        follower.stop()
        server.stop()
