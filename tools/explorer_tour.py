"""Use the explorer's second-round capabilities for real and photograph them (docs/explorer.md).

    python tools/explorer_tour.py MAP --prefix docs/images/demo \
        --annotate-to LABELS.txt --label 12=same:3 --label 14=new --label 20=unsure \
        --fix merge:14@3 --localization LOCDIR --snapshot map.html

Each step runs the real command (``colonslam explore ...`` / ``colonslam snapshot``) as a
subprocess on a free local port with a token, drives the page in headless Chromium like a user
(dropdowns, buttons, tick boxes) and saves ``<prefix>_<step>.png``. ``--label S=same:T|new|unsure``
labels submap S; ``--fix move:S+S2@T|move:S@new|merge:S@T|split:S+S2`` corrects (S, T: submaps;
merge joins the node of S into the node of T). A documentation tool: not installed.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from browser import choose, launch, open_explorer, wait_text
from browser import sync_playwright as chromium_playwright
from explorer_screenshot import compact_png

TOKEN = "explorer-tour-" + os.urandom(6).hex()


def serve(argv: list[str]) -> tuple[subprocess.Popen, str]:
    env = {**os.environ, "COLONSLAM_EXPLORER_TOKEN": TOKEN, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "colonslam.cli", "explore", *argv, "--port", "0", "--user", USER],
                            env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        print("   ", line.rstrip())
        match = re.search(r"open (http://\S+)", line)
        if match:
            return proc, match.group(1)
    proc.kill()
    raise SystemExit(f"explore did not start: {' '.join(argv)}")


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    proc.wait(timeout=30)


def settle(page, ms: int = 2500) -> None:
    page.wait_for_timeout(ms)
    close = page.locator(".mantine-Notification-closeButton")
    for i in range(close.count()):
        try:
            close.nth(i).click(timeout=2000, no_wait_after=True)
        except Exception:
            pass
    page.wait_for_timeout(500)


FULL_COLOUR = False  # real endoscopy images posterize in a 256-colour palette
USER = "reviewer"


def shoot(page, path: str) -> None:
    page.screenshot(path=path)
    if not FULL_COLOUR:
        compact_png(Path(path))
    print(f"    -> {path}")


def show_folder(page, title: str) -> None:
    page.get_by_text(title, exact=True).first.scroll_into_view_if_needed()


def annotate(page, acts: list[str]) -> None:
    for act in acts:
        submap, choice = act.split("=")
        choose(page, "Submap", f"submap {submap} ·")
        page.wait_for_timeout(800)
        if choice.startswith("same:"):
            target = choice.split(":")[1]
            choose(page, "Compare with", f"submap {target} (")
            page.wait_for_timeout(500)
            page.get_by_role("button", name=f"Same place as submap {target}").click()
        else:
            page.get_by_role("button", name={"new": "New place", "unsure": "Unsure"}[choice]).click()
        page.wait_for_timeout(1200)


def correct(page, fixes: list[str], map_nodes) -> None:
    for fix in fixes:
        kind, spec = fix.split(":", 1)
        nodes = map_nodes()
        node_of = {s: n for n, m in enumerate(nodes) for s in m}
        if kind == "split":
            submaps = [int(s) for s in spec.split("+")]
            target = None
        else:
            source, target = spec.split("@")
            submaps = [int(x) for x in source.split("+")]
        node = node_of[submaps[0]]
        choose(page, "Node", f"Node {node} ·")
        wait_text(page, f"Node {node} —")
        page.wait_for_timeout(800)
        if kind == "merge":
            choose(page, "Into node", f"Node {node_of[int(target)]} ·")
            page.get_by_role("button", name="Merge this node into").click()
        else:
            for s in submaps:
                page.get_by_role("checkbox", name=f"submap {s}").check()
            if kind == "split" or target == "new":
                choose(page, "Into node", "a new node")
            else:
                choose(page, "Into node", f"Node {node_of[int(target)]} ·")
            page.get_by_role("button", name="Split ticked off into a new node" if kind == "split"
                             else "Move ticked submaps").click()
        page.wait_for_timeout(2500)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("map")
    parser.add_argument("--prefix", required=True, help="screenshots go to PREFIX_<step>.png")
    parser.add_argument("--labels", help="ground truth to colour by (not with --annotate-to)")
    parser.add_argument("--annotate-to", help="labels.txt to write while annotating")
    parser.add_argument("--label", action="append", default=[], help="S=same:T | S=new | S=unsure")
    parser.add_argument("--fix", action="append", default=[], help="move:S+S2@T | move:S@new | merge:S@T | split:S+S2")
    parser.add_argument("--corrections-out", help="folder of the corrected map")
    parser.add_argument("--show-submap", type=int, help="after correcting, show the node holding this submap")
    parser.add_argument("--localization", help="a 'colonslam localize' output folder")
    parser.add_argument("--followup-node", type=int, help="node to select for the second-exploration shot")
    parser.add_argument("--snapshot", help="also write this snapshot file and photograph it from file://")
    parser.add_argument("--full-colour", action="store_true", help="keep Chromium's PNGs (real images)")
    parser.add_argument("--user", default="reviewer", help="name recorded with labels and corrections")
    args = parser.parse_args(argv)
    global FULL_COLOUR, USER
    FULL_COLOUR, USER = args.full_colour, args.user
    prefix = Path(args.prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    sync_playwright = chromium_playwright()
    from colonslam.topo.map import load_map

    with sync_playwright() as p, tempfile.TemporaryDirectory(prefix="colonslam-tour-") as profile:
        context = launch(p, Path(profile))
        try:
            if args.label:
                print(f"annotate: {' '.join(args.label)}")
                proc, url = serve([args.map, "--labels", args.annotate_to, "--annotate"])
                try:
                    page = open_explorer(context, url)
                    annotate(page, args.label)
                    show_folder(page, "Annotate")
                    settle(page)
                    shoot(page, f"{prefix}_annotate.png")
                    page.close()
                finally:
                    stop(proc)
            if args.fix:
                print(f"correct: {' '.join(args.fix)}")
                out = args.corrections_out or str(Path(args.map).with_name(Path(args.map).name + "-corrected"))
                extra = ["--labels", args.labels] if args.labels else []
                proc, url = serve([args.map, "--correct", "--corrections-out", out, *extra])
                try:
                    page = open_explorer(context, url)
                    state = {"map": args.map}

                    def nodes():
                        folder = Path(out) if (Path(out) / "map.json").exists() else Path(state["map"])
                        return load_map(folder).nodes

                    correct(page, args.fix, nodes)
                    if args.show_submap is not None:  # end on the node that received a correction
                        node = next(n for n, m in enumerate(nodes()) if args.show_submap in m)
                        choose(page, "Node", f"Node {node} ·")
                        wait_text(page, f"Node {node} —")
                        page.get_by_text(f"{args.show_submap} (", exact=False).first.scroll_into_view_if_needed()
                    else:
                        show_folder(page, "Correct the map")
                    settle(page)
                    shoot(page, f"{prefix}_correct.png")
                    page.close()
                finally:
                    stop(proc)
            if args.localization:
                print(f"second exploration: {args.localization}")
                extra = ["--labels", args.labels] if args.labels else []
                proc, url = serve([args.map, "--localization", args.localization, *extra])
                try:
                    page = open_explorer(context, url)
                    show_folder(page, "Second exploration")
                    settle(page, 4000)
                    shoot(page, f"{prefix}_followup.png")  # the walk over the whole graph
                    if args.followup_node is not None:  # a revisited node's keyframes: both explorations
                        choose(page, "Node", f"Node {args.followup_node} ·")
                        wait_text(page, f"Node {args.followup_node} —")
                        page.get_by_text("follow-up ", exact=False).last.scroll_into_view_if_needed()
                        settle(page, 1500)
                        shoot(page, f"{prefix}_followup_gallery.png")
                    page.close()
                finally:
                    stop(proc)
            if args.snapshot:
                command = [sys.executable, "-m", "colonslam.cli", "snapshot", args.map, "--out", args.snapshot]
                if args.labels:
                    command += ["--labels", args.labels]
                result = subprocess.run(command, capture_output=True, text=True, check=True)
                print("   ", result.stdout.strip().replace("\n", "\n    "))
                page = context.new_page()
                page.goto(Path(args.snapshot).resolve().as_uri())
                page.wait_for_selector("circle.node")
                page.wait_for_timeout(1000)
                shoot(page, f"{prefix}_snapshot.png")
                page.close()
        finally:
            context.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
