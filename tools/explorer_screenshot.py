"""A real screenshot of the explorer, taken with headless Chromium (how docs/images/explorer.png is made).

    .venv/bin/python tools/explorer_screenshot.py demo_data/map docs/images/explorer.png [--node N] [--chain]

The PNG is reduced to a 256-colour palette (no dithering), which keeps a 1400x900 page under
~150 kB for the README; ``--full-colour`` keeps Chromium's own PNG.

Serves the map on a free local port, opens it in Debian's chromium through playwright, selects a
node (by default the largest one holding a false localization, else the largest), waits for the
thumbnails to render and saves the page. Needs ``apt-get install chromium`` and the ``test``
extra (playwright); nothing is downloaded. A documentation tool: not part of the installed package.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from browser import CHROMIUM, FLAGS
from browser import sync_playwright as chromium_playwright

from colonslam.errors import ColonSLAMError
from colonslam_explorer import state
from colonslam_explorer.data import ExplorerData, load_explorer_data


def default_node(data: ExplorerData) -> int:
    nodes = data.tmap.nodes
    false = state.nodes_with_false_localizations(nodes, data.outcome)
    return max(false or range(len(nodes)), key=lambda n: (len(nodes[n]), -n))


def compact_png(path: Path) -> None:
    """Rewrite a screenshot as a 256-colour PNG (flat UI and shaded spheres survive it well)."""
    from PIL import Image

    with Image.open(path) as image:
        palette = image.convert("RGB").quantize(colors=256, method=Image.Quantize.FASTOCTREE,
                                                dither=Image.Dither.NONE)
    tmp = path.with_name(path.name + ".tmp.png")
    palette.save(tmp, optimize=True)
    tmp.replace(path)


def take_screenshot(data: ExplorerData, out: Path, node: int | None = None, chain: bool = False,
                    size: tuple[int, int] = (1400, 900), settle_s: float = 3.0, compact: bool = True) -> int:
    """Save a PNG of the page with ``node`` selected; returns the node shown."""
    from colonslam_explorer.access import AccessPolicy, new_token
    from colonslam_explorer.app import Explorer
    from colonslam_explorer.server import open_server

    sync_playwright = chromium_playwright()
    node = default_node(data) if node is None else node
    token = new_token()
    server = open_server("127.0.0.1", 0, AccessPolicy(token=token))
    try:
        explorer = Explorer(server, data)
        with sync_playwright() as p, tempfile.TemporaryDirectory(prefix="colonslam-chromium-") as profile:
            context = p.chromium.launch_persistent_context(
                profile, executable_path=str(CHROMIUM), headless=True, args=FLAGS,
                viewport={"width": size[0], "height": size[1]})
            try:
                page = context.new_page()
                page.goto(f"http://127.0.0.1:{server.get_port()}/?token={token}")
                page.wait_for_function("() => !document.body.innerText.includes('Connecting')", timeout=60000)
                deadline = time.monotonic() + 30
                while not explorer.sessions and time.monotonic() < deadline:
                    time.sleep(0.1)
                (view,) = explorer.sessions.values()  # the page's own view
                close = page.locator(".mantine-Notification-closeButton")
                if close.count():
                    close.first.click()
                if chain:
                    view.set_layer("chain", True)
                    view.panel.show_chain.value = True
                view.select(node)
                page.wait_for_function(f"() => document.body.innerText.includes('Node {node} —')", timeout=30000)
                page.wait_for_timeout(int(settle_s * 1000))
                out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out))
                if compact:
                    compact_png(out)
            finally:
                context.close()
    finally:
        server.stop()
    return node


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="screenshot of the explorer in headless Chromium")
    parser.add_argument("map")
    parser.add_argument("out")
    parser.add_argument("--node", type=int)
    parser.add_argument("--labels")
    parser.add_argument("--chain", action="store_true", help="show the metric SLAM's linear chain too")
    parser.add_argument("--full-colour", action="store_true", help="keep the PNG as Chromium wrote it")
    args = parser.parse_args(argv)
    try:
        data = load_explorer_data(args.map, args.labels)
        node = take_screenshot(data, Path(args.out), args.node, args.chain,
                               compact=not args.full_colour)
    except ColonSLAMError as exc:
        print(f"screenshot: error: {exc}", file=sys.stderr)
        return 2
    print(f"screenshot of node {node} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
