"""``colonslam evaluate --ablation`` resumed into the same --out: finished rows are reused, not re-run,
and the table comes out the same. Models are the constructed fakes, so only the bookkeeping runs."""

from __future__ import annotations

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


def test_resumed_ablation_reuses_rows_and_gives_the_same_table(tmp_path, monkeypatch, capsys):
    sequence = sequence_on_disk(tmp_path)
    fakes = FakeModels(sequence.labels)
    monkeypatch.setattr(models_module, "Models", lambda config: fakes)
    out = tmp_path / "ablation"
    argv = ["evaluate", "--ablation", str(sequence.root), "--out", str(out)]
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
