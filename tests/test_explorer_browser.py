"""The explorer in a real browser: Debian's chromium, headless, driven by playwright.

One page session: open the tokened URL, click a node's sphere, pick another node in the dropdown,
check the panel lists that node's submaps, press Export and parse the PLY the browser downloaded.
Then, in the same browser (which now holds the explorer's cookie), pages of other origins try to
open the explorer's websocket, and a DNS-rebinding name tries to load the page: all refused.
A second test opens two tabs: what one selects, filters or replays never moves the other.
"""

from __future__ import annotations

import contextlib
import http.server
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest
import viser
import viser.transforms as vtf
from chromium import VIEWPORT, choose, launch, open_explorer, wait_for, wait_text
from chromium import sync_playwright as chromium_playwright

from colonslam.io.ply import decode_points_ply
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer.access import AccessPolicy, new_token
from colonslam_explorer.app import Explorer
from colonslam_explorer.data import load_explorer_data
from colonslam_explorer.server import open_server

POINTS = 120

pytestmark = pytest.mark.browser


# A page's script opens the explorer's websocket and reports whether it got in.
PROBE = """async ([url, protocol]) => await new Promise((resolve) => {
    const ws = new WebSocket(url, [protocol]);
    ws.onopen = () => { ws.close(); resolve("open"); };
    ws.onerror = () => resolve("refused");
    setTimeout(() => resolve("timeout"), 120000);
})"""


@contextlib.contextmanager
def other_web_page():
    """Another web site on this machine (a real server: pages fulfilled by playwright cannot open
    websockets), on its own port: the port of the page the attacker's script runs in."""

    class Page(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(b"<html><body>some other web page</body></html>")

        def log_message(self, *args):
            pass

    site = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Page)
    thread = threading.Thread(target=site.serve_forever, daemon=True)
    thread.start()
    try:
        yield site.server_address[1]
    finally:
        site.shutdown()
        site.server_close()


def project(camera: viser.CameraHandle, point: np.ndarray) -> tuple[float, float] | None:
    """Pixel of a world point in the page, from the camera state the browser reported."""
    rotation = vtf.SO3(camera.wxyz).as_matrix()
    x, y, z = rotation.T @ (np.asarray(point) - camera.position)  # OpenCV: +z forward, +y down
    if z <= 0:
        return None
    focal = camera.image_height / 2 / np.tan(camera.fov / 2)
    u, v = focal * x / z + camera.image_width / 2, focal * y / z + camera.image_height / 2
    return u * VIEWPORT["width"] / camera.image_width, v * VIEWPORT["height"] / camera.image_height


def test_explorer_in_chromium(tmp_path, artifacts):
    sync_playwright = chromium_playwright()
    data = load_explorer_data(write_synthetic_dataset(tmp_path / "data", 12, seed=31, points=POINTS))
    token = new_token()
    server = open_server("127.0.0.1", 0, AccessPolicy(token=token))
    try:
        explorer = Explorer(server, data)
        port = server.get_port()
        with sync_playwright() as p:
            context = launch(p, tmp_path / "chromium-profile")
            try:
                page = open_explorer(context, f"http://127.0.0.1:{port}/?token={token}")
                client = wait_for(lambda: next(iter(server.get_clients().values()), None), what="client")
                ex = wait_for(lambda: explorer.session_of(client), what="the tab's own view")
                camera = client.camera
                wait_for(lambda: camera.update_timestamp > 0 and camera.image_width > 0, what="camera state")

                # 1. click a sphere: the node nearest the middle of the free part of the canvas
                free = (VIEWPORT["width"] * 0.35, VIEWPORT["height"] * 0.5)
                pixels = {n: project(camera, ex.positions[n]) for n in range(len(ex.positions))}
                clicked = min((n for n, px in pixels.items() if px and px[0] < VIEWPORT["width"] * 0.6),
                              key=lambda n: np.hypot(pixels[n][0] - free[0], pixels[n][1] - free[1]))
                page.mouse.click(*pixels[clicked])
                wait_for(lambda: ex.selected == clicked, what=f"node {clicked} selected by a click")
                wait_text(page, f"Node {clicked} —")

                # 2. pick the largest other node in the dropdown
                node = max((n for n in range(len(data.tmap.nodes)) if n != clicked),
                           key=lambda n: len(data.tmap.nodes[n]))
                members = data.tmap.nodes[node]
                choose(page, "Node", f"Node {node} ·")
                wait_text(page, f"Node {node} —")
                text = page.inner_text("body")
                for s in members:  # the facts table lists every submap of the node
                    assert f"{s} ({data.sequence[s].name})" in text
                    assert f"submap {s} · frames" in text  # and the gallery a strip for each
                assert ex.selected == node

                # 3. export: the browser receives the merged PLY
                with page.expect_download() as download_info:
                    page.get_by_role("button", name="Export point cloud").click()
                download = download_info.value
                assert download.suggested_filename == f"colonslam_node_{node:03d}.ply"
                points, colors, extra = decode_points_ply(Path(download.path()).read_bytes())
                assert len(points) == POINTS * len(members)
                assert sorted(np.unique(extra["submap"]).tolist()) == sorted(members)

                page.wait_for_timeout(1500)  # let the frustum thumbnails decode before the shot
                page.screenshot(path=str(artifacts / "explorer_browser.png"))

                # 4. access: the explorer's own page may open its websocket (the probe works) ...
                socket_url, protocol = f"ws://127.0.0.1:{port}/", f"viser-v{viser.__version__}"
                assert page.evaluate(PROBE, [socket_url, protocol]) == "open"
                # ... other pages in the same browser may not, even on this machine (same site: the
                # cookie is sent, the Origin check refuses), nor may a rebinding name load the page
                with other_web_page() as other_port:
                    for origin in (f"http://127.0.0.1:{other_port}", f"http://rebind.example:{other_port}"):
                        probe_page = context.new_page()
                        probe_page.goto(f"{origin}/")
                        assert probe_page.evaluate(PROBE, [socket_url, protocol]) == "refused", origin
                        probe_page.close()
                rebound = context.new_page()
                response = rebound.goto(f"http://rebind.example:{port}/?token={token}")
                assert response.status == 403 and "access refused" in rebound.inner_text("body")
                rebound.close()
                # a reload without the token in the URL still works (the cookie carries it)
                assert page.goto(f"http://127.0.0.1:{port}/").status == 200
            finally:
                context.close()
    finally:
        server.stop()
    shutil.rmtree(tmp_path / "chromium-profile", ignore_errors=True)


TIME_CELLS_ON_ONE_LINE = """() => [...document.querySelectorAll('td')]
    .filter((td) => /\\d:\\d\\d\\.\\d/.test(td.innerText))
    .map((td) => { const r = document.createRange(); r.selectNodeContents(td);
                   return new Set([...r.getClientRects()].map((x) => Math.round(x.top))).size; })"""


def test_two_tabs_each_drive_their_own_view(tmp_path):
    sync_playwright = chromium_playwright()
    data = load_explorer_data(write_synthetic_dataset(tmp_path / "data", 12, seed=31, points=40))
    token = new_token()
    server = open_server("127.0.0.1", 0, AccessPolicy(token=token))
    try:
        explorer = Explorer(server, data)
        url = f"http://127.0.0.1:{server.get_port()}/?token={token}"
        total = len(data.tmap.decisions)
        by_size = sorted(range(len(data.tmap.nodes)), key=lambda n: -len(data.tmap.nodes[n]))
        first, second = by_size[0], by_size[1]
        with sync_playwright() as p:
            context = launch(p, tmp_path / "chromium-profile")
            try:
                one = open_explorer(context, url)
                a = wait_for(lambda: next(iter(explorer.sessions.values()), None), what="the first tab's view")
                two = open_explorer(context, url)
                b = wait_for(lambda: next((s for s in explorer.sessions.values() if s is not a), None),
                             what="the second tab's view")
                wait_for(lambda: b.client.camera.update_timestamp > 0, what="the second tab's camera")
                camera_b = np.array(b.client.camera.position)
                warnings: list[str] = []
                one.on("console", lambda m: warnings.append(m.text) if "non-existent" in m.text else None)

                # tab one selects a node, then another: tab two keeps its (empty) selection and its camera
                choose(one, "Node", f"Node {first} ·")
                wait_text(one, f"Node {first} —")
                choose(one, "Node", f"Node {second} ·")
                wait_text(one, f"Node {second} —")
                one.wait_for_timeout(1500)  # the first node's removal reaches the page
                assert a.selected == second and b.selected is None
                assert f"Node {second} —" not in two.inner_text("body")
                assert np.allclose(b.client.camera.position, camera_b)
                assert not warnings, warnings[:3]  # switching nodes updates no removed scene node
                assert set(one.evaluate(TIME_CELLS_ON_ONE_LINE)) == {1}  # a time span never wraps

                # tab two replays to the start and filters: it says why it is empty; tab one is unmoved
                thumb = two.get_by_role("slider").first
                thumb.focus()
                thumb.press("Home")
                wait_text(two, "the replay is at its start")
                two.get_by_role("checkbox", name="Only false loc.").check()
                wait_for(lambda: b.only_false and b.view.k == 0, what="the second tab's filter and replay")
                assert a.view.k == total and not a.only_false and a.selected == second
                assert "replay: after" not in one.inner_text("body")
            finally:
                context.close()
    finally:
        server.stop()
    shutil.rmtree(tmp_path / "chromium-profile", ignore_errors=True)
