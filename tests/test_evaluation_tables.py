"""Ablation table, th_sim sweep, figures and the evaluate command, on constructed inputs."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np
import pytest
from topo_fakes import TableMatcher, TableScorer, make_submap

from colonslam.cli import main
from colonslam.evaluation.ablation import run_ablation
from colonslam.evaluation.figures import plot_chain_and_graph, plot_pr_curves
from colonslam.evaluation.metrics import evaluate_nodes
from colonslam.evaluation.sweep import pooled, sweep_sequence
from colonslam.evaluation.tables import TABLE1, table_rows, to_csv, to_markdown
from colonslam.io.labels import parse_labels
from colonslam.io.model import Sequence
from colonslam.topo.config import SLAMConfig
from colonslam.topo.map import save_map
from colonslam.topo.slam import ColonSLAM

LABELS = "0-4-9\n1-2\n3\n5-11\n6\n7-8\n10\n"


def place_of(labels):
    return {s: p for p, place in enumerate(labels.places) for s in place}


def constructed_sequence(name="seqA") -> Sequence:
    labels = parse_labels(LABELS, 12)
    return Sequence(name=name, root=Path(name), submaps=[make_submap(i) for i in range(12)], labels=labels)


def network_like(labels, same=0.97, other=0.2, confusions=()):
    places = place_of(labels)
    def sim(q, r):
        if {q[0], r[0]} in [set(c) for c in confusions]:
            return 0.99
        return same if places.get(q[0]) == places.get(r[0]) else other
    return sim


class FakeModels:
    def __init__(self, labels):
        self.network = TableScorer(network_like(labels))
        self.retrieval = TableScorer(network_like(labels, same=0.97, confusions=[(6, 3), (10, 6)]), threshold=0.95)
        places = place_of(labels)
        self.lightglue = TableMatcher(lambda a, b: 150 if places.get(a[0]) == places.get(b[0]) and a[1] == b[1]
                                      else 20)

    def scorer(self, mode):
        return self.network if mode == "network" else self.retrieval

    def matcher(self):
        return self.lightglue

    def for_config(self, config):
        return (self.scorer(config.scorer_mode) if config.scorer_mode else None,
                self.lightglue if config.uses_lightglue else None)


def test_ablation_runs_seven_rows_and_agrees_with_direct_runs(tmp_path):
    sequences = [constructed_sequence("seqA"), constructed_sequence("seqB")]
    models = FakeModels(sequences[0].labels)
    result = run_ablation(sequences, SLAMConfig(acceptance="best"), models)  # the paper's loop
    assert len(result.rows) == 14 and [v.key for v in result.variants] == [
        "retrieval", "retrieval+prior", "lightglue", "lightglue+prior", "network", "network+prior", "full+prior"]
    for row in result.rows:
        config = SLAMConfig(mode=row.variant.mode, prior=row.variant.prior, acceptance="best")
        slam = ColonSLAM(config, *models.for_config(config))
        slam.run(sequences[0].submaps)
        assert row.evaluation.summary() == evaluate_nodes(slam.map.nodes, sequences[0].labels).summary()
        assert len(row.latencies_ms) == 12 and row.runtime_s > 0
    retrieval = result.cell(TABLE1[0], "seqA").evaluation
    network = result.cell(TABLE1[4], "seqA").evaluation
    assert retrieval.fp == 2 and network.fp == 0 and network.recall == 1.0  # the constructed confusions
    # the place check refuses the confusion into a node of two submaps that only one of them resembles
    checked = run_ablation(sequences[:1], SLAMConfig(acceptance="majority"), models)
    assert checked.cell(TABLE1[0], "seqA").evaluation.fp == 1
    header, body = table_rows(result)
    assert header[:3] == ["Method", "seqA P", "seqA R"] and len(body) == 7
    assert body[0][header.index("seqA P")] == f"{retrieval.precision:.2f}"
    rows = list(csv.DictReader(io.StringIO(to_csv(result))))
    assert len(rows) == 14 + 7 and rows[-1]["sequence"] == "mean" and rows[-1]["method"] == "full+prior"
    assert float(rows[0]["precision"]) == pytest.approx(retrieval.precision, abs=1e-4)
    markdown = to_markdown(result, "test machine")
    assert markdown.count("\n|") == 8 and "test machine" in markdown


def test_ablation_rows_reused_from_saved_maps_are_scored_not_rerun():
    sequence = constructed_sequence()
    models = FakeModels(sequence.labels)
    maps = {}
    first = run_ablation([sequence], SLAMConfig(), models, on_map=lambda v, s, m: maps.setdefault(v.key, m))
    models.lightglue.pairs.clear()
    calls = []
    reused = run_ablation([sequence], SLAMConfig(), models, reuse=lambda v, s, c: calls.append(c) or maps[v.key],
                          warmup_known={"seqA": 1.5})
    assert models.lightglue.pairs == [] and reused.warmup_s == {"seqA": 1.5}  # nothing matched or extracted
    assert [c.mode for c in calls] == [v.mode for v in TABLE1]
    for a, b in zip(first.rows, reused.rows):
        assert a.evaluation.summary() == b.evaluation.summary() and a.nodes == b.nodes
        assert b.runtime_s == pytest.approx(sum(a.latencies_ms) / 1000.0)


def test_ablation_needs_labels():
    sequence = constructed_sequence()
    sequence.labels = None
    from colonslam.errors import SequenceError
    with pytest.raises(SequenceError, match="labels"):
        run_ablation([sequence], SLAMConfig(), FakeModels(parse_labels(LABELS, 12)))


def test_sweep_trades_precision_for_recall():
    sequence = constructed_sequence()
    scorer = TableScorer(network_like(sequence.labels, same=0.8, other=0.3))
    points = sweep_sequence(sequence, SLAMConfig(mode="network"), scorer, thresholds=[0.2, 0.5, 0.9])
    low, mid, high = points
    assert mid.precision == 1.0 and mid.recall == 1.0
    assert high.recall == 0.0 and np.isnan(high.precision)
    assert low.precision < 1.0  # everything looks alike below 0.3: false merges
    both = pooled({"a": points, "b": points})
    assert [p.evaluation.tp for p in both] == [2 * p.evaluation.tp for p in points]


def test_figures_are_png(tmp_path):
    sequence = constructed_sequence()
    slam = ColonSLAM(SLAMConfig(mode="retrieval"), FakeModels(sequence.labels).retrieval)
    slam.run(sequence.submaps)
    evaluation = evaluate_nodes(slam.map.nodes, sequence.labels)
    assert evaluation.fp > 0
    for path, ev in ((tmp_path / "fig3.png", evaluation), (tmp_path / "plain.png", None)):
        plot_chain_and_graph(slam.map, path, ev, title="constructed")
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    plot_pr_curves({"net": [(0.5, 1.0, 0.5), (0.9, 1.0, 0.2), (0.1, 0.5, 1.0)]}, tmp_path / "pr.png", {"net": 0.5})
    assert (tmp_path / "pr.png").read_bytes()[:4] == b"\x89PNG"


def test_evaluate_command_on_a_saved_map(tmp_path, capsys):
    sequence = constructed_sequence()
    slam = ColonSLAM(SLAMConfig(mode="retrieval", acceptance="best"), FakeModels(sequence.labels).retrieval)
    slam.run(sequence.submaps)
    save_map(slam.map, tmp_path / "map")
    (tmp_path / "labels.txt").write_text(LABELS)
    code = main(["evaluate", str(tmp_path / "map"), "--labels", str(tmp_path / "labels.txt"),
                 "--out", str(tmp_path / "eval")])
    assert code == 0
    report = json.loads((tmp_path / "eval" / "evaluation.json").read_text())["map"]
    expected = evaluate_nodes(slam.map.nodes, sequence.labels)
    assert report["summary"]["FP"] == expected.fp == 2
    assert set(report["false_localizations"]) == {str(n) for n in expected.false_localizations(slam.map.nodes)}
    assert (tmp_path / "eval" / "fig3.png").exists()
    assert "wrongly merged" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["evaluate"], "nothing to evaluate"),
    (["evaluate", "/nonexistent/map"], "does not exist"),
    (["evaluate", "--ablation", "/nonexistent/seq"], "--out"),
    (["run", "/nonexistent/seq", "--out", "/tmp/x"], "does not exist"),
])
def test_bad_input_is_one_line_exit_2(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err


def test_evaluate_without_labels_says_so(tmp_path, capsys):
    slam = ColonSLAM(SLAMConfig(mode="network"), TableScorer(lambda q, r: 0.1))
    slam.run(make_submap(i) for i in range(3))
    save_map(slam.map, tmp_path / "map")
    assert main(["evaluate", str(tmp_path / "map")]) == 2
    assert "--labels" in capsys.readouterr().err


def test_a_row_is_reused_only_when_the_parameters_it_depends_on_agree():
    from colonslam.evaluation.ablation import relevant

    lightglue, network = SLAMConfig(mode="lightglue"), SLAMConfig(mode="network")
    assert relevant(lightglue) == relevant(SLAMConfig(mode="lightglue", checkpoint="other.pt", cache_dir="c"))
    assert relevant(lightglue) != relevant(SLAMConfig(mode="lightglue", lg_max_pairs=9))
    assert relevant(network) == relevant(SLAMConfig(mode="network", lg_max_pairs=9, matcher="xfeat+lighterglue"))
    assert relevant(network) != relevant(SLAMConfig(mode="network", checkpoint="other.pt"))
    assert relevant(network) != relevant(SLAMConfig(mode="network", score_rule="coverage"))
    assert relevant(lightglue) == relevant(SLAMConfig(mode="lightglue", score_rule="coverage"))
    assert relevant(SLAMConfig(mode="full")) != relevant(SLAMConfig(mode="full", lg_max_pairs=9))
