"""``colonslam evaluate --ablation`` resumed into the same --out: finished rows are reused, not re-run,
and the table comes out the same. Models are the constructed fakes, so only the bookkeeping runs."""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
from topo_fakes import make_submap

from colonslam.cli import main
from colonslam.io.images import write_image
from colonslam.io.labels import parse_labels
from colonslam.io.model import Sequence
from colonslam.io.sequence import write_sequence
from colonslam.topo import models as models_module
from tests.test_evaluation_tables import LABELS, FakeModels


def sequence_on_disk(tmp_path):
    """The constructed 12-submap sequence of test_evaluation_tables, with image files the fakes can read."""
    images = tmp_path / "images"
    images.mkdir()
    submaps = [make_submap(i) for i in range(12)]
    for submap in submaps:
        submap.name = f"{submap.id:03d}"
        for kf in submap.keyframes:
            kf.image_path = images / kf.image_path.name
            write_image(kf.image_path, np.full((16, 16, 3), 100, np.uint8))
    sequence = Sequence(name="seqA", root=tmp_path / "seqA", submaps=submaps, labels=parse_labels(LABELS, 12))
    return write_sequence(sequence, tmp_path / "seqA")


def ablation_run(tmp_path, monkeypatch):
    """The constructed sequence on disk, the fakes standing in for the models, and the command line."""
    sequence = sequence_on_disk(tmp_path)
    fakes = FakeModels(sequence.labels)
    monkeypatch.setattr(models_module, "Models", lambda config: fakes)
    out = tmp_path / "ablation"
    return sequence, fakes, out, ["evaluate", "--ablation", str(sequence.root), "--out", str(out)]


def test_resumed_ablation_reuses_rows_and_gives_the_same_table(tmp_path, monkeypatch, capsys):
    sequence, fakes, out, argv = ablation_run(tmp_path, monkeypatch)
    assert main(argv) == 0
    table = (out / "ablation.csv").read_text()
    matched = len(fakes.lightglue.pairs)
    assert matched > 0

    # everything on disk: the second run scores the saved maps and matches nothing
    capsys.readouterr()
    assert main(argv) == 0
    assert len(fakes.lightglue.pairs) == matched and fakes.network.similarity_calls > 0
    assert (out / "ablation.csv").read_text() == table
    assert capsys.readouterr().err.count("reused from") == 7

    # a run stopped after four rows: only the last three are computed again, the table is the same
    for key in ("network", "network+prior", "full+prior"):
        shutil.rmtree(out / "maps" / "seqA" / key)
    calls_before = fakes.network.similarity_calls
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("reused from") == 4 and fakes.network.similarity_calls > calls_before

    def scores(text):
        return [line.split(",")[:13] for line in text.splitlines()]  # every column but the runtimes
    assert scores((out / "ablation.csv").read_text()) == scores(table)


def test_a_row_is_run_again_when_what_its_options_resolve_to_changed(tmp_path, monkeypatch, capsys):
    """Same options, other models: a new checkpoint (scorer weights, calibrated th_sim) or a matcher
    profile whose defaults moved (th_LG, pair rule) must not be scored from the old maps."""
    sequence, fakes, out, argv = ablation_run(tmp_path, monkeypatch)
    assert main(argv) == 0

    def reused():
        err = capsys.readouterr().err
        return {line.split()[1] for line in err.splitlines() if "reused from" in line}

    reused()
    fakes.network.threshold = 0.9  # a re-calibrated checkpoint: the options still say th_sim = None
    assert main(argv) == 0
    assert reused() == {"retrieval", "retrieval+prior", "lightglue", "lightglue+prior"}

    fakes.network.identity = "other weights"  # same threshold as now recorded, different weights
    assert main(argv) == 0
    assert reused() == {"retrieval", "retrieval+prior", "lightglue", "lightglue+prior"}

    from colonslam.features import presets  # the profile's pair rule moved (this machine's: cpu)

    monkeypatch.setitem(presets.PRESETS, "cpu", dataclasses.replace(presets.PRESETS["cpu"], min_pairs=3))
    assert main(argv) == 0
    assert reused() == {"retrieval", "retrieval+prior", "network", "network+prior"}

    assert main(argv) == 0  # nothing changed since: every row from its map
    assert len(reused()) == 7


def test_maps_that_do_not_record_their_models_are_run_again(tmp_path, monkeypatch, capsys):
    """An older version's maps have no scorer identity: their rows cannot be proven current."""
    import json

    sequence, fakes, out, argv = ablation_run(tmp_path, monkeypatch)
    fakes.network.identity = fakes.retrieval.identity = "weights"
    assert main(argv) == 0
    for path in (out / "maps" / "seqA").glob("*/map.json"):
        data = json.loads(path.read_text())
        del data["config"]["scorer_id"]
        path.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(argv) == 0
    assert capsys.readouterr().err.count("reused from") == 2  # the two LightGlue-only rows



def test_an_option_added_later_reruns_only_the_rows_it_can_change(tmp_path, monkeypatch, capsys):
    """Maps of a version before the screen cap (no lg_max_screened recorded): only the full row, which
    the cap can change, is run again; the LightGlue-alone and scorer rows stay reused."""
    import json

    sequence, fakes, out, argv = ablation_run(tmp_path, monkeypatch)
    assert main(argv) == 0
    for path in (out / "maps" / "seqA").glob("*/map.json"):
        data = json.loads(path.read_text())
        for key in ("lg_max_screened", "lg_max_screened_used"):
            data["config"].pop(key, None)
        path.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert {line.split()[1] for line in err.splitlines() if "reused from" in line} == {
        "retrieval", "retrieval+prior", "lightglue", "lightglue+prior", "network", "network+prior"}

def test_a_subset_of_rows_now_and_the_rest_later(tmp_path, monkeypatch, capsys):
    """--rows computes only the named rows; a later run of all seven reuses them and the table is
    the one a single run of all seven gives."""
    sequence, fakes, out, argv = ablation_run(tmp_path, monkeypatch)
    whole = tmp_path / "whole"
    assert main(["evaluate", "--ablation", str(sequence.root), "--out", str(whole)]) == 0
    assert main(argv + ["--rows", "network+prior, retrieval"]) == 0
    first = (out / "ablation.csv").read_text().splitlines()
    assert [line.split(",")[0] for line in first[1:3]] == ["retrieval", "network+prior"]
    assert sorted(p.name for p in (out / "maps" / "seqA").iterdir()) == ["network+prior", "retrieval"]
    capsys.readouterr()
    assert main(argv) == 0
    assert capsys.readouterr().err.count("reused from") == 2

    def scores(path):
        return [line.split(",")[:13] for line in path.read_text().splitlines()]
    assert scores(out / "ablation.csv") == scores(whole / "ablation.csv")

    assert main(argv + ["--rows", "network,nope"]) == 2
    assert "--rows" in capsys.readouterr().err


def test_a_prior_row_without_its_method_row_above_names_its_method():
    from colonslam.evaluation.tables import TABLE1, shown_label

    by_key = {v.key: v for v in TABLE1}
    assert shown_label(by_key["network+prior"], by_key["retrieval"]) == "L (network) + prior"
    assert shown_label(by_key["network+prior"], by_key["network"]) == "  + prior"
    assert shown_label(by_key["full+prior"], by_key["network+prior"]) == "  + prior + LightGlue (full)"
    assert shown_label(by_key["full+prior"], by_key["lightglue+prior"]) == "L (network) + prior + LightGlue (full)"
    assert shown_label(by_key["retrieval+prior"], None) == "Retrieval (cosine) + prior"
