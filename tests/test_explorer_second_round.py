"""The explorer's second round in a real browser: annotate, correct, a second exploration, a snapshot.

Each test serves a map exactly as ``colonslam explore`` does (the same option parsing and checks,
the guarded server with its token) and drives the page in headless Chromium; what must hold on
disk (labels.txt, the corrected map, the snapshot file) is checked on disk, and what the user
reads (P/R, captions) in the page's text.
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from chromium import choose, launch, open_explorer, wait_for, wait_text
from chromium import sync_playwright as chromium_playwright

from colonslam.cli import build_parser, main
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.io.labels import format_labels, read_labels
from colonslam.topo.map import load_map
from colonslam.topo.synthetic import write_synthetic_dataset
from colonslam_explorer.access import AccessPolicy, new_token
from colonslam_explorer.annotate import NEW, SAME, UNSURE, Annotations
from colonslam_explorer.command import prepare, serve_session
from colonslam_explorer.server import open_server
from colonslam_explorer.state import evaluate_view

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    sync_playwright = chromium_playwright()
    profile = tmp_path_factory.mktemp("chromium-profile")
    with sync_playwright() as p:
        context = launch(p, profile)
        try:
            yield context
        finally:
            context.close()
    shutil.rmtree(profile, ignore_errors=True)


@contextlib.contextmanager
def serving(argv: list[str]):
    """``colonslam explore ARGV`` in this process: (url, explorer, annotator)."""
    session = prepare(build_parser().parse_args(["explore", *argv, "--user", "tester"]))
    token = new_token()
    server = open_server("127.0.0.1", 0, AccessPolicy(token=token))
    annotator = None
    try:
        explorer, annotator = serve_session(server, session)
        yield f"http://127.0.0.1:{server.get_port()}/?token={token}", explorer, annotator
    finally:
        if annotator is not None:
            annotator.stop()
        server.stop()


def counts_text(evaluation) -> str:
    return f"TP {evaluation.tp} · FP {evaluation.fp} · TN {evaluation.tn} · FN {evaluation.fn}"


def label_in_page(page, annotator, submap: int, choice: str, target: int | None = None) -> None:
    choose(page, "Submap", f"submap {submap} ·")
    wait_for(lambda: annotator.submap == submap, what=f"submap {submap} chosen")
    if choice == SAME:
        choose(page, "Compare with", f"submap {target} (")
        page.get_by_role("button", name=f"Same place as submap {target}").click()
    else:
        page.get_by_role("button", name={NEW: "New place", UNSURE: "Unsure"}[choice]).click()


def test_annotate_three_submaps_undo_two_tabs_and_reload(tmp_path, browser, artifacts):
    map_dir = write_synthetic_dataset(tmp_path / "data", 12, seed=41, points=30)
    truth = read_labels(tmp_path / "data" / "sequence" / "labels.txt")
    labels_file = tmp_path / "annotations" / "labels.txt"
    labels_file.parent.mkdir()
    nodes = load_map(map_dir).nodes
    # three submaps of the map's own nodes, labelled as the truth says
    later = [s for m in nodes for s in m[1:]]
    s1, s2 = later[0], later[1]
    t1 = next((t for t in truth.positives(s1) if t < s1), None)
    acts = [(s1, SAME, t1) if t1 is not None else (s1, NEW, None), (s2, UNSURE, None), (nodes[0][0], NEW, None)]

    with serving([str(map_dir), "--labels", str(labels_file), "--annotate"]) as (url, ex, annotator):
        page, other = open_explorer(browser, url), open_explorer(browser, url)
        other.set_viewport_size({"width": 1000, "height": 640})  # a second, smaller window: less to render
        expected, history = Annotations(), []
        for submap, choice, target in acts:
            label_in_page(page, annotator, submap, choice, target)
            history.append(expected)
            expected = expected.assign(submap, choice, target)
            wait_for(lambda: labels_file.exists() and labels_file.read_text() == format_labels(expected.labels()),
                     what=f"labels.txt after labelling submap {submap}")
            evaluation = evaluate_view(ex.replay_at(None).nodes, expected.labels(), expected.labelled)
            wait_text(page, counts_text(evaluation))  # live P/R over the labelled submaps
            wait_text(other, f"{len(expected.labelled)} of 12 submaps labelled")  # the other tab follows
        sidecar = json.loads(labels_file.with_name("labels.txt.annotation.json").read_text())
        assert sidecar["unsure"] == [s2] and [e["who"] for e in sidecar["log"]] == ["tester"] * 3
        assert len(ex.sessions) == 2
        for view in ex.sessions.values():  # node colours follow the labels, in both tabs
            for n, _members in enumerate(view.view.nodes):
                assert view.graph.looks[n].color == view._looks()[n].color

        page.get_by_role("button", name="Undo").click()
        wait_for(lambda: labels_file.read_text() == format_labels(history[-1].labels()), what="undo on disk")
        expected = history[-1]
        wait_text(other, f"{len(expected.labelled)} of 12 submaps labelled")

        # the other tab labels too; then another program rewrites the file: both tabs reload it
        label_in_page(other, annotator, acts[2][0], NEW)
        wait_text(page, f"{len(expected.labelled) + 1} of 12 submaps labelled")
        written_elsewhere = Annotations.from_labels(truth)
        labels_file.write_text(format_labels(truth))
        wait_text(page, f"{len(written_elsewhere.labelled)} of 12 submaps labelled")
        wait_text(other, f"{len(written_elsewhere.labelled)} of 12 submaps labelled")
        assert read_labels(labels_file).places == truth.places  # never half-written, never merged
        evaluation = evaluate_nodes(ex.replay_at(None).nodes, truth)
        wait_text(page, counts_text(evaluation))
        page.screenshot(path=str(artifacts / "explorer_annotate.png"))
        page.close()
        other.close()

    # a restart resumes from the file
    with serving([str(map_dir), "--labels", str(labels_file), "--annotate"]) as (url, ex, annotator):
        assert annotator.annotations.labelled == written_elsewhere.labelled


def test_correct_then_evaluate_the_corrected_map(tmp_path, browser, artifacts, capsys):
    map_dir = write_synthetic_dataset(tmp_path / "data", 14, seed=43, points=30)
    truth = read_labels(tmp_path / "data" / "sequence" / "labels.txt")
    original = (map_dir / "map.json").read_bytes()
    before = evaluate_nodes(load_map(map_dir).nodes, truth)
    wrong = next(s for s, o in before.outcome.items() if o == "FP")
    nodes = load_map(map_dir).nodes
    source = next(n for n, m in enumerate(nodes) if wrong in m)
    home = next((n for n, m in enumerate(nodes) if n != source and any(truth.covisible(wrong, s) for s in m)), None)

    with serving([str(map_dir), "--correct"]) as (url, ex, _):
        page = open_explorer(browser, url)
        choose(page, "Node", f"Node {source} ·")
        wait_text(page, f"Node {source} —")
        page.get_by_role("checkbox", name=f"submap {wrong}").check()
        choose(page, "Into node", f"Node {home} ·" if home is not None else "a new node")
        page.locator(".mantine-TextInput-input:visible").first.fill("vessels differ")  # viser gives it no accessible name
        page.get_by_role("button", name="Move ticked submaps").click()
        out = map_dir.with_name(map_dir.name + "-corrected")
        wait_for(lambda: (out / "map.json").exists(), what="the corrected map")
        wait_text(page, "correction 1: moved submap")
        page.screenshot(path=str(artifacts / "explorer_correct.png"))
        page.close()

    assert (map_dir / "map.json").read_bytes() == original  # the original is never modified
    fixed = load_map(out)
    (c,) = fixed.corrections
    assert c.submaps == [wrong] and c.who == "tester" and c.note == "vessels differ" and c.when
    assert c.overrides[0]["decision_node"] == source and c.overrides[0]["trigger"]
    assert fixed.derived_from == map_dir.resolve()
    assert main(["evaluate", str(out), "--out", str(tmp_path / "ev")]) == 0
    report = json.loads((tmp_path / "ev" / "evaluation.json").read_text())[out.name]
    assert report["outcome"][str(wrong)] != "FP"
    assert report["summary"]["FP"] == before.fp - 1
    assert main(["export", str(out), "--all", str(tmp_path / "plys")]) == 0
    assert len(list((tmp_path / "plys").iterdir())) == len(fixed.nodes)
    capsys.readouterr()


def test_snapshot_opens_from_file(tmp_path, browser, artifacts, capsys):
    map_dir = write_synthetic_dataset(tmp_path / "data", 12, seed=45, points=30)
    html = tmp_path / "share" / "map.html"
    html.parent.mkdir()
    assert main(["snapshot", str(map_dir), "--out", str(html)]) == 0
    assert "MB budget" in capsys.readouterr().out
    text = html.read_text()
    assert "http://" not in text.replace("http://www.w3.org/2000/svg", "")  # nothing to fetch
    page = browser.new_page()
    try:
        page.goto(html.as_uri())
        page.wait_for_selector("circle.node")
        tmap = load_map(map_dir)
        assert page.locator("circle.node").count() == len(tmap.nodes)
        assert page.locator("svg").get_attribute("data-nodes") == str(len(tmap.nodes))
        node = max(range(len(tmap.nodes)), key=lambda n: len(tmap.nodes[n]))
        page.locator(f"circle.node[data-node='{node}']").click()
        page.wait_for_function(f"() => document.body.innerText.includes('Node {node} —')")
        assert page.locator(".strip").count() == len(tmap.nodes[node])
        assert page.locator(".strip img").count() >= len(tmap.nodes[node])
        shot = artifacts / "explorer_snapshot.png"
        page.screenshot(path=str(shot))
        import cv2

        image = cv2.imread(str(shot))
        graph = image[:, : image.shape[1] - 480]
        colours = {tuple(c) for c in graph.reshape(-1, 3)[::97]}
        assert len(colours) > 20 and graph.std() > 10  # spheres, edges and labels, not a blank page
        assert np.isfinite(graph).all()
    finally:
        page.close()


def oracle_localization(first: Path, second: Path, nodes: list[list[int]], near_mm: float = 12.0):
    """Where each submap of the second exploration really is: the node holding the first
    exploration's submap whose keyframe cameras came closest most often (world poses of the
    simulator: both explorations share one colon), or lost. Test data, not a localizer."""
    from colonslam.topo.map import Decision

    def centres(root: Path) -> dict[int, np.ndarray]:
        rows = json.loads((root / "ground_truth" / "keyframes.json").read_text())
        out: dict[int, list] = {}
        for r in rows:
            out.setdefault(r["submap"], []).append(np.asarray(r["T_world_cam"])[:3, 3])
        return {s: np.stack(v) for s, v in out.items()}

    a, b = centres(first), centres(second)
    node_of = {s: n for n, m in enumerate(nodes) for s in m}
    decisions = []
    for q in sorted(b):
        close = {s: int((np.linalg.norm(b[q][:, None] - a[s][None], axis=2) < near_mm).sum()) for s in a}
        best = max(close, key=close.get)
        if close[best] == 0:
            decisions.append(Decision(q, None, False, "none", adds_edge=False))
        else:
            decisions.append(Decision(q, node_of[best], False, "lightglue", lg_matches=close[best]))
    return decisions


@pytest.fixture(scope="module")
def second_exploration(tiny_sequence, tmp_path_factory):
    """The tiny simulated colon explored a second time (another trajectory seed, the same world)."""
    from colonslam.sim.profiles import profile_config
    from colonslam.sim.sequences import with_submaps
    from colonslam.sim.simulate import procedural_world, simulate_sequence

    config = with_submaps(profile_config("tiny"), 6)  # a shorter follow-up keeps the test quick
    out = tmp_path_factory.mktemp("second") / "second"
    simulate_sequence(out, config, 1, world=procedural_world(config, 0))
    return out


def test_second_exploration_overlay(tiny_sequence, second_exploration, tmp_path, browser, artifacts):
    from colonslam.io.sequence import read_sequence
    from colonslam.topo.reuse import ReuseResult, save_localization
    from colonslam.topo.synthetic import places_from_labels, write_synthetic_map

    first = read_sequence(tiny_sequence)
    tmap = write_synthetic_map(tmp_path / "map", tiny_sequence, places_from_labels(first.labels, len(first)), seed=8)
    decisions = oracle_localization(tiny_sequence, second_exploration, tmap.nodes)
    localized = [d for d in decisions if d.node is not None]
    assert localized, "the second exploration should revisit places of the first"
    save_localization(ReuseResult(decisions), tmp_path / "loc", tmp_path / "map", second_exploration)

    with serving([str(tmp_path / "map"), "--localization", str(tmp_path / "loc")]) as (url, ex, _):
        page = open_explorer(browser, url)
        name = second_exploration.name
        wait_text(page, f"{name}: {len(localized)} of {len(decisions)} submaps localized")
        revisited = sorted({d.node for d in localized})
        wait_text(page, f"revisited nodes: {', '.join(map(str, revisited))}")
        (view,) = ex.sessions.values()
        drawn = {n for n in view.scene._handle_from_node_name if n.startswith("/followup/visit_")}
        assert drawn == {f"/followup/visit_{n}" for n in revisited}
        # step the follow-up's slider back to its first submap: only what it had seen by then
        thumb = page.get_by_role("slider").first
        thumb.focus()
        thumb.press("Home")
        thumb.press("ArrowRight")
        first_step = decisions[0]
        wait_text(page, f"follow-up submap {first_step.submap} → " + ("**lost**".strip("*") if first_step.node is None
                                                                      else f"node {first_step.node}"))
        thumb.press("End")
        node = max(revisited, key=lambda n: sum(d.node == n for d in localized))
        choose(page, "Node", f"Node {node} ·")
        seen_here = [d.submap for d in localized if d.node == node]
        wait_text(page, f"follow-up {name} submap {seen_here[0]} · frames")  # its keyframes beside the node's
        page.wait_for_timeout(1000)
        page.screenshot(path=str(artifacts / "explorer_followup.png"))
        page.close()
