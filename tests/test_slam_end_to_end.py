"""End to end on the simulator's tiny sequence with the shipped network and XFeat + LighterGlue.

The tiny sequence (seed 0) has 10 submaps and 3 revisited places. LightGlue work is capped per
submap (``lg_max_pairs``) so the test stays fast on 2 cores; the real defaults run in bench/.
"""

from __future__ import annotations

import json
import math
import shutil

import pytest
from conftest import TINY_FULL

from colonslam.cli import main
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.evaluation.reuse import evaluate_reuse
from colonslam.features.specs import TH_LG
from colonslam.io.sequence import read_sequence
from colonslam.topo.map import load_map, save_map
from colonslam.topo.reuse import load_localization

FAST = TINY_FULL[2:]  # the matcher settings without the mode


@pytest.fixture(scope="module")
def maps(tiny_sequence, tiny_full_map, tmp_path_factory):
    """The full method's map (the session's, copied: the tests write beside it) and the two baselines'."""
    out = tmp_path_factory.mktemp("maps")
    shutil.copytree(tiny_full_map, out / "full")
    for mode in ("retrieval", "lightglue"):
        # LightGlue alone with the paper's one pair per node: on the tiny colon's 256x208 frames no
        # node reaches the cpu profile's two pairs over th_LG, so that row would localize nothing
        paper_rule = ["--set", "lg_min_pairs=1"] if mode == "lightglue" else []
        assert main(["--threads", "1", "run", str(tiny_sequence), "--out", str(out / mode), "--mode", mode,
                     *FAST, *paper_rule, "--no-register"]) == 0
    return out


def f05(e) -> float:
    return 0.0 if math.isnan(e.f05) else e.f05  # nothing localized: no precision, nothing found


def test_full_and_lightglue_localize_rightly(maps, tiny_sequence):
    """Measured on tiny seed 0 against its pairs: retrieval, the full method and LightGlue + prior
    (one pair per node) each localize one revisit, rightly; with the paper's rule the full method
    merged more and was right half the time (P 0.5): the place check refuses those merges."""
    labels = read_sequence(tiny_sequence).labels  # the sequence's own: its pairs
    full, lightglue, retrieval = (evaluate_nodes(load_map(maps / m).nodes, labels)
                                  for m in ("full", "lightglue", "retrieval"))
    for e in (full, lightglue):
        assert e.tp >= 1 and e.fp == 0, e.summary()
        assert f05(e) >= f05(retrieval)


def test_evaluate_reports_the_maps(maps, tiny_sequence):
    labels = read_sequence(tiny_sequence).labels
    full = evaluate_nodes(load_map(maps / "full").nodes, labels)
    retrieval = evaluate_nodes(load_map(maps / "retrieval").nodes, labels)
    assert main(["evaluate", str(maps / "full"), str(maps / "retrieval"), "--out", str(maps / "eval")]) == 0
    report = json.loads((maps / "eval" / "evaluation.json").read_text())
    assert report["full"]["summary"]["TP"] == full.tp and report["retrieval"]["summary"]["FP"] == retrieval.fp
    assert (maps / "eval" / "fig3_full.png").stat().st_size > 10_000


def test_map_records_everything_and_reloads_identically(maps, tiny_sequence, tmp_path):
    tmap = load_map(maps / "full")
    assert tmap.num_submaps == 10 and tmap.sequence_root == tiny_sequence.resolve()
    assert tmap.config["mode"] == "full" and tmap.config["m"] == 5 and tmap.config["th_lg"] is None
    assert tmap.config["matcher"] == "xfeat+lighterglue" and 0 < tmap.config["th_sim_used"] < 1
    settings = tmap.config["matcher_settings"]  # what the run actually used, with the device
    assert tmap.config["th_lg_used"] == settings["th_lg"] == TH_LG
    assert tmap.config["device_used"] == settings["device"] == "cpu" and settings["prefilter"]  # cpu profile
    assert [d.submap for d in tmap.decisions] == list(range(10))
    assert all(d.elapsed_ms > 0 for d in tmap.decisions) and tmap.decisions[0].trigger == "first"
    save_map(tmap, tmp_path / "again")
    first = json.loads((maps / "full" / "map.json").read_text())
    again = json.loads((tmp_path / "again" / "map.json").read_text())
    assert {k: v for k, v in first.items() if k != "sequence"} == {k: v for k, v in again.items() if k != "sequence"}
    assert (maps / "full" / "results.txt").read_text() == (tmp_path / "again" / "results.txt").read_text()
    assert (maps / "full" / "map.graphml").exists()


def test_map_reuse_on_a_second_pass_through_the_same_colon(tiny_sequence, tmp_path):
    """Two explorations of one colon: the first six submaps (insertion and the first withdrawal)
    make the map; the last four (withdrawal and re-insertion through the same places) are the
    second exploration. Cross ground truth comes from the simulator's wall-overlap matrix."""
    split = 6
    folders = sorted(p for p in tiny_sequence.iterdir() if (p / "KeyFrames").is_dir())
    first, second = tmp_path / "first", tmp_path / "second"
    for root, part in ((first, folders[:split]), (second, folders[split:])):
        root.mkdir()
        for folder in part:
            shutil.copytree(folder, root / folder.name)
    assert main(["--threads", "1", "run", str(first), "--out", str(tmp_path / "map"), *TINY_FULL,
                 "--no-register"]) == 0
    assert main(["localize", str(tmp_path / "map"), str(second), "--out", str(tmp_path / "loc")]) == 0
    _, decisions = load_localization(tmp_path / "loc")
    tmap = load_map(tmp_path / "map")
    labels = read_sequence(tiny_sequence).labels  # one place definition for both explorations
    positives = {j: {i for i in range(split) if labels.covisible(split + j, i)} for j in range(len(folders) - split)}
    assert all(positives.values())  # every submap of the second pass sees a mapped place
    ev = evaluate_reuse(decisions, tmap.nodes, positives)
    assert len(decisions) == 4 and all(not d.new_node for d in decisions)
    # every submap the shipped L localizes lands in its own place (the others stay lost: L is tuned for
    # precision); the oracle version of this test, in test_ground_truth.py, shows that reuse itself
    # places every second-pass submap right
    assert ev.fp == 0 and ev.tp >= 1, ev.outcome


def test_online_api_builds_the_same_map_as_the_run_command(maps, tiny_sequence, one_torch_thread):
    """``ColonSLAM(config).process(submap)`` loads its own models and decides as `colonslam run` did
    (both with one torch thread: float sums depend on the thread count)."""
    from colonslam.io.sequence import read_sequence
    from colonslam.topo import ColonSLAM, SLAMConfig

    slam = ColonSLAM(SLAMConfig(mode="full", matcher="xfeat+lighterglue", lg_max_pairs=6))
    decisions = [slam.process(submap) for submap in read_sequence(tiny_sequence).submaps]
    saved = load_map(maps / "full")
    assert [(d.node, d.trigger) for d in decisions] == [(d.node, d.trigger) for d in saved.decisions]
    assert slam.map.nodes == saved.nodes and slam.map.edges == saved.edges
