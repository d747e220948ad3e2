"""Benchmark of the explorer on synthetic maps of 40, 120 and 400 submaps (seeds 100-102).

Prints, per map, on this machine:
1. server side: loading the map + sequence, and building the shared state (Explorer(...)); each
   tab's panel and scene are built when it connects, and counted in the initial bytes;
2. bytes on the websocket (counted where viser hands them to the socket): the initial scene a
   browser receives on connecting, and one node selection (a median node and the largest one),
   with the server's time for that selection, cold (images decoded) and warm (thumbnails cached);
3. headless Chromium (SwiftShader, no GPU): time from navigation until connected, until the
   initial scene has arrived, and until a screenshot first shows the node spheres.
Ratios against the 40-submap map show how each figure scales.

With ``--map DIR`` it measures a real map instead, the way a person uses it: in headless Chromium,
pick a node in the *Node* list and time until its facts table ("Node N —") is on the page, for
each of the largest nodes in turn (switching from one to the next), and count the console
warnings the page logs about scene nodes that do not exist.

    .venv/bin/python bench/explorer.py            # 40, 120, 400 submaps
    .venv/bin/python bench/explorer.py --sizes 40 --no-browser
    .venv/bin/python bench/explorer.py --map demo_data/map --selections 8
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import viser  # noqa: E402
from websockets.asyncio.server import ServerConnection  # noqa: E402

from colonslam.topo.synthetic import write_synthetic_dataset  # noqa: E402
from colonslam_explorer.app import Explorer  # noqa: E402
from colonslam_explorer.data import load_explorer_data  # noqa: E402
from colonslam_explorer.state import STATUS_COLORS  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1400, "height": 900}
# Counts WebGL draw calls per animation frame, stamped with performance.now() (ms since navigation).
DRAW_PROBE = """
window.__frames = [];
(() => {
  const patch = (proto) => {
    for (const name of ['drawElements', 'drawArrays', 'drawElementsInstanced', 'drawArraysInstanced']) {
      const orig = proto[name];
      if (!orig) continue;
      proto[name] = function (...args) { window.__draws = (window.__draws || 0) + 1; return orig.apply(this, args); };
    }
  };
  if (window.WebGL2RenderingContext) patch(WebGL2RenderingContext.prototype);
  if (window.WebGLRenderingContext) patch(WebGLRenderingContext.prototype);
  const tick = () => {
    if (window.__draws) { window.__frames.push([performance.now(), window.__draws]); window.__draws = 0; }
    if (window.__frames.length < 20000) requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
})();
"""


class WireCounter:
    """Counts every byte viser's server writes to a websocket (the counting hook)."""

    def __init__(self) -> None:
        self.bytes = 0
        self.last = time.monotonic()
        self._lock = threading.Lock()
        original = ServerConnection.send
        counter = self

        async def send(connection, message, *args, **kwargs):
            with counter._lock:
                counter.bytes += len(message)
                counter.last = time.monotonic()
            return await original(connection, message, *args, **kwargs)

        ServerConnection.send = send

    def quiet(self, seconds: float = 0.6, timeout: float = 120.0, since: int | None = None) -> int:
        """Wait until nothing was sent for ``seconds``; returns the byte count then.

        With ``since``, first wait (up to 3 s) for sending to start beyond that count: viser
        sends from its own event loop, after the call that queued the messages has returned.
        """
        deadline = time.monotonic() + timeout
        start_by = time.monotonic() + 3.0
        while since is not None and self.bytes == since and time.monotonic() < start_by:
            time.sleep(0.01)
        while time.monotonic() < deadline:
            with self._lock:
                if time.monotonic() - self.last > seconds:
                    return self.bytes
            time.sleep(0.05)
        raise TimeoutError("the server kept sending")


def graph_visible(png: bytes) -> bool:
    """True when the screenshot shows node-sphere colours on the canvas (left of the panel)."""
    import cv2

    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
    canvas = image[:, : int(image.shape[1] * 0.68)].reshape(-1, 3).astype(int)
    hits = 0
    for color in STATUS_COLORS.values():
        hits += int((np.abs(canvas - np.array(color)).sum(axis=1) < 90).sum())
    return hits > 200


def wait_client(server: viser.ViserServer, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        clients = list(server.get_clients().values())
        if clients:
            return clients[0]
        time.sleep(0.05)
    raise TimeoutError("no browser connected")


def measure(map_dir: Path, counter: WireCounter, browser) -> dict:
    row: dict = {}
    t = time.perf_counter()
    data = load_explorer_data(map_dir)
    row["load_s"] = time.perf_counter() - t
    row["submaps"], row["nodes"], row["edges"] = data.tmap.num_submaps, len(data.tmap.nodes), len(data.tmap.edges)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        t = time.perf_counter()
        ex = Explorer(server, data)
        row["build_ms"] = (time.perf_counter() - t) * 1000
        if browser is None:
            return row
        page = browser.new_page(viewport=VIEWPORT)
        page.add_init_script(DRAW_PROBE)
        try:
            before = counter.quiet(0.2)
            t0 = time.monotonic()
            page.goto(f"http://127.0.0.1:{server.get_port()}/")
            page.wait_for_function("() => !document.body.innerText.includes('Connecting')", timeout=120000)
            row["connected_s"] = time.monotonic() - t0
            client = wait_client(server)
            deadline = time.monotonic() + 60
            while ex.session_of(client) is None and time.monotonic() < deadline:
                time.sleep(0.05)
            view = ex.session_of(client)  # the page's own view (its panel and scene)
            first_frame, shot = None, []
            while time.monotonic() - t0 < 120:
                t = time.monotonic()
                png = page.screenshot()
                shot.append(time.monotonic() - t)
                if graph_visible(png):
                    first_frame = time.monotonic() - t0
                    break
            row["first_shot_s"] = first_frame
            row["screenshot_s"] = statistics.median(shot)
            frames = page.evaluate("() => window.__frames")
            drawn = [t for t, draws in frames if draws >= row["nodes"]]  # one draw call per sphere at least
            row["first_frame_s"] = drawn[0] / 1000 if drawn else None
            row["initial_bytes"] = counter.quiet(since=before) - before
            row["scene_received_s"] = counter.last - t0
            sizes = [len(m) for m in data.tmap.nodes]
            median_node = int(np.argsort(sizes)[len(sizes) // 2])
            largest = int(np.argmax(sizes))
            for label, node in (("median", median_node), ("largest", largest)):
                for temperature in ("cold", "warm"):
                    view.select(None)
                    counter.quiet(0.3)
                    if temperature == "cold":
                        ex.thumbs = type(ex.thumbs)()
                    start = counter.bytes
                    t = time.perf_counter()
                    view.select(node)
                    row[f"select_{label}_{temperature}_ms"] = (time.perf_counter() - t) * 1000
                    row[f"select_{label}_{temperature}_bytes"] = counter.quiet(since=start) - start
                row[f"select_{label}_submaps"] = sizes[node]
        finally:
            page.close()
    finally:
        server.stop()
    return row


def measure_selection(map_dir: Path, browser, selections: int) -> dict:
    """Seconds from picking a node in the list until its table shows, for the largest nodes."""
    data = load_explorer_data(map_dir)
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    warnings: list[str] = []
    try:
        Explorer(server, data)
        page = browser.new_page(viewport=VIEWPORT)
        page.on("console", lambda m: warnings.append(m.text) if "non-existent" in m.text else None)
        page.goto(f"http://127.0.0.1:{server.get_port()}/")
        page.wait_for_function("() => !document.body.innerText.includes('Connecting')", timeout=120000)
        wait_client(server)
        close = page.locator(".mantine-Notification-closeButton")
        if close.count():
            close.first.click()
        sizes = [len(m) for m in data.tmap.nodes]
        order = sorted(range(len(sizes)), key=lambda n: (-sizes[n], n))[:selections]
        times, per_switch = [], []
        for node in order:
            before = len(warnings)
            page.get_by_role("combobox", name="Node", exact=True).click()
            option = page.get_by_role("option", name=f"Node {node} ·").first
            option.wait_for()
            t = time.monotonic()
            option.click()
            page.wait_for_function("(t) => document.body.innerText.includes(t)", arg=f"Node {node} —",
                                   timeout=120000, polling=50)
            times.append(time.monotonic() - t)
            page.wait_for_timeout(1500)  # the clouds and frustums arrive; their warnings with them
            per_switch.append(len(warnings) - before)
        page.close()
    finally:
        server.stop()
    return {"nodes": len(sizes), "submaps": sum(sizes), "selected": order, "sizes": [sizes[n] for n in order],
            "times": times, "warnings": per_switch}


def report_selection(map_dir: Path, r: dict) -> None:
    print(f"\n{map_dir}: {r['nodes']} nodes, {r['submaps']} submaps; picking a node in the list until its table shows")
    print("| node | submaps | to table | 'non-existent' warnings |\n|---|---|---|---|")
    for node, size, t, w in zip(r["selected"], r["sizes"], r["times"], r["warnings"]):
        print(f"| {node} | {size} | {t:.2f} s | {w} |")
    print(f"median {statistics.median(r['times']):.2f} s, max {max(r['times']):.2f} s; "
          f"warnings in all: {sum(r['warnings'])}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[40, 120, 400])
    parser.add_argument("--map", type=Path, help="a map folder: time node selection in Chromium instead")
    parser.add_argument("--selections", type=int, default=8, help="with --map: how many nodes to pick in turn")
    parser.add_argument("--keyframes", type=int, default=10)
    parser.add_argument("--points", type=int, default=1500, help="points per submap")
    parser.add_argument("--no-browser", action="store_true")
    args = parser.parse_args()
    print(f"explorer bench on {platform.machine()}, {__import__('os').cpu_count()} CPU cores, "
          f"Python {platform.python_version()}, viser {viser.__version__}; synthetic maps with "
          f"{args.keyframes} keyframes (128x96) and {args.points} points per submap")
    if args.map is not None:
        if not Path(CHROMIUM).exists():
            print(f"  {CHROMIUM} missing: nothing to measure")
            return 1
        from playwright.sync_api import sync_playwright

        with sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            try:
                report_selection(args.map, measure_selection(args.map, browser, args.selections))
            finally:
                browser.close()
        return 0
    counter = WireCounter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="colonslam-bench-explorer-") as tmp:
        maps = {}
        for i, n in enumerate(args.sizes):
            t = time.perf_counter()
            maps[n] = write_synthetic_dataset(Path(tmp) / str(n), n, seed=100 + i, keyframes=args.keyframes,
                                              points=args.points)
            print(f"  wrote the {n}-submap map in {time.perf_counter() - t:.1f} s")
        browser = playwright = None
        if not args.no_browser and Path(CHROMIUM).exists():
            from playwright.sync_api import sync_playwright

            playwright = sync_playwright().start()
            browser = playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        elif not args.no_browser:
            print(f"  {CHROMIUM} missing: browser figures skipped")
        try:
            for n in args.sizes:
                rows.append(measure(maps[n], counter, browser))
        finally:
            if browser is not None:
                browser.close()
                playwright.stop()
    report(rows)
    return 0


def report(rows: list[dict]) -> None:
    def fmt(value, unit=""):
        if value is None:
            return "–"
        if unit == "B":
            return f"{value / 1024:.0f} KiB" if value < 1024 ** 2 else f"{value / 1024 ** 2:.2f} MiB"
        return f"{value:.2f}{unit}" if isinstance(value, float) else f"{value}{unit}"

    columns = [("submaps", "submaps", ""), ("nodes", "nodes", ""), ("load_s", "load", " s"),
               ("build_ms", "scene build", " ms"), ("initial_bytes", "initial scene", "B"),
               ("select_median_submaps", "median node (submaps)", ""),
               ("select_median_cold_bytes", "selection bytes", "B"), ("select_median_cold_ms", "cold", " ms"),
               ("select_median_warm_ms", "warm", " ms"), ("select_largest_submaps", "largest (submaps)", ""),
               ("select_largest_cold_bytes", "selection bytes", "B"), ("select_largest_cold_ms", "cold", " ms"),
               ("select_largest_warm_ms", "warm", " ms"),
               ("connected_s", "connected", " s"), ("scene_received_s", "scene in", " s"),
               ("first_frame_s", "first frame", " s"), ("first_shot_s", "first screenshot", " s")]
    present = [c for c in columns if any(c[0] in r for r in rows)]
    print()
    print("| " + " | ".join(c[1] for c in present) + " |")
    print("|" + "---|" * len(present))
    for r in rows:
        print("| " + " | ".join(fmt(r.get(key), unit) for key, _, unit in present) + " |")
    if len(rows) > 1:
        base = rows[0]
        print(f"\nratios to the {base['submaps']}-submap map:")
        for r in rows[1:]:
            parts = [f"submaps x{r['submaps'] / base['submaps']:.1f}"]
            for key, label in (("build_ms", "build"), ("initial_bytes", "initial bytes"),
                               ("select_largest_cold_bytes", "largest-node selection bytes"), ("first_frame_s", "first frame")):
                if base.get(key) and r.get(key):
                    parts.append(f"{label} x{r[key] / base[key]:.2f}")
            print(f"  {r['submaps']}: " + ", ".join(parts))
    if any("first_frame_s" in r for r in rows):
        print("\nfirst frame: first animation frame with at least one WebGL draw call per node, in seconds "
              "since navigation started (performance.now()); first screenshot: first polled screenshot "
              "showing the sphere colours (coarse: a SwiftShader screenshot takes ~1 s). Selection bytes "
              "are the cold ones; warm selections send the same bytes (the thumbnail cache saves decoding, "
              "not transfer).")


if __name__ == "__main__":
    sys.exit(main())
