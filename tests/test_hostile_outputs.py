"""Hostile maps, options and output paths: refused in one line, before any long computation.

Same contract as test_hostile_inputs: exit code 2, one stderr line naming the file and the
problem, no traceback, and nothing on disk changed (no partial output, nothing replaced). None of
these cases may load a model: every refusal happens before the work starts.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hostile import Case, assert_refused_before_models, edited_map, fifo, other_map, sequence, tiny_map
from test_colmap_import import _write_model

from colonslam.cli import main
from colonslam.io.images import write_image
from colonslam.topo.config import MATCHERS
from colonslam.topo.map import load_map, save_map


def _file(tmp: Path) -> Path:
    (tmp / "a_file").write_text("not a folder\n")
    return tmp / "a_file"


def _nonempty(tmp: Path, name: str) -> Path:
    (tmp / name).mkdir()
    (tmp / name / "thesis.tex").write_text("precious\n")
    return tmp / name


def _run(tmp: Path, *extra: str, out: Path | None = None) -> list[str]:
    root = sequence(tmp / "seq") if not (tmp / "seq").exists() else tmp / "seq"
    return ["run", str(root), "--out", str(out or tmp / "map"), "--mode", "network", *extra]


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-40])  # the header stays valid: only decoding finds it


def _deep(data: dict) -> str:
    return json.dumps(data)[:-1] + ', "x": ' + "[" * 100000 + "]" * 100000 + "}"


def _colmap(tmp: Path, names=("frame_0001.png", "frame_0002.png"), fx: float = 30.0) -> tuple[Path, Path]:
    import pycolmap

    rng = np.random.default_rng(0)
    for name in ("frame_0001.png", "frame_0002.png"):
        write_image(tmp / "images" / name, rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    _write_model(tmp / "sparse" / "0", list(names), 4, rng, binary=False)
    if fx != 30.0:
        rec = pycolmap.Reconstruction(str(tmp / "sparse" / "0"))
        rec.cameras[1].params = [fx, fx, 16.0, 12.0]
        rec.write_text(str(tmp / "sparse" / "0"))
    return tmp / "sparse", tmp / "images"


def _import(tmp: Path, *extra: str, out: Path | None = None, **model) -> list[str]:
    sparse, images = _colmap(tmp, **model)
    return ["import-colmap", str(sparse), str(images), str(out or tmp / "imported"), *extra]


def _labels_elsewhere(tmp: Path) -> list[str]:
    map_dir = tiny_map(tmp)
    other = sequence(tmp / "other_seq")
    (other / "labels.txt").write_text("0\n1-2\n")
    return ["evaluate", str(map_dir), "--labels", str(other / "labels.txt")]


def _missing_sequence(tmp: Path) -> list[str]:
    map_dir = tiny_map(tmp)
    os.rename(tmp / "seq", tmp / "moved")
    return ["evaluate", str(map_dir)]


def _beyond_sequence(tmp: Path) -> list[str]:
    map_dir = tiny_map(tmp, submaps=5)
    for name in ("03", "04"):
        os.rename(tmp / "seq" / name, tmp / name)
    return ["evaluate", str(map_dir)]


def _many_decisions(data: dict) -> None:
    """A 2 MB map.json of 20,000 decisions for a 3-submap sequence, with a bad node id besides: the
    decision count is refused first, before the entries are checked and replayed one by one."""
    data["decisions"] = [{"submap": s, "node": s, "new_node": True, "trigger": "none", "score_l": 0.5,
                          "window": [s - 1] if s else []} for s in range(20_000)]
    data["nodes"][0]["id"] = 7


def _simulate(tmp: Path, *sets: str, out: Path | None = None) -> list[str]:
    return ["simulate", "--profile", "tiny", "--quiet", "--out", str(out or tmp / "sim"),
            *[a for s in sets for a in ("--set", s)]]


def _train(tmp: Path, out: Path, *extra: str) -> list[str]:
    for name in ("train_seq", "val_seq"):
        (sequence(tmp / name) / "labels.txt").write_text("0-2\n1\n")
    return ["train", "--sequences", str(tmp / "train_seq"), "--val", str(tmp / "val_seq"), "--out", str(out), *extra]


CASES = {
    # map.json
    "decision joining a node that does not exist": Case(lambda t: edited_map(
        t, lambda d: d["decisions"][2].update(node=7)), "map.json", "joins node 7, which does not exist"),
    "string submap id": Case(lambda t: edited_map(t, lambda d: d["decisions"][1].update(submap="1")), "map.json",
                             "'submap' must be a non-negative integer"),
    "sequence 5": Case(lambda t: edited_map(t, lambda d: d.update(sequence=5)), "map.json", "'sequence' must be"),
    "deep nesting": Case(lambda t: edited_map(t, _deep), "map.json", "nested too deeply"),
    "submap in two nodes": Case(lambda t: edited_map(t, lambda d: d["nodes"][1]["submaps"].append(0)), "map.json",
                                "submap 0 is listed in node 0 and in node 1"),
    "elapsed_ms fast": Case(lambda t: edited_map(t, lambda d: d["decisions"][0].update(elapsed_ms="fast")),
                            "map.json", "'elapsed_ms' must be a duration"),
    "cpu_ms negative": Case(lambda t: edited_map(t, lambda d: d["decisions"][0].update(cpu_ms=-3)),
                            "map.json", "'cpu_ms' must be a duration"),
    "new_node 1": Case(lambda t: edited_map(t, lambda d: d["decisions"][1].update(new_node=1)), "map.json",
                       "'new_node' must be true or false"),
    "submap placed twice": Case(lambda t: edited_map(t, lambda d: d["decisions"][2].update(submap=1)), "map.json",
                                "already placed"),
    "edge to a missing node": Case(lambda t: edited_map(t, lambda d: d["edges"].append([0, 9])), "map.json",
                                   "does not join two different existing nodes"),
    "node ids out of order": Case(lambda t: edited_map(t, lambda d: d["nodes"][0].update(id=3)), "map.json",
                                  "node ids must be 0, 1, 2"),
    "version true": Case(lambda t: edited_map(t, lambda d: d.update(version=True)), "map.json", "not supported"),
    "map.json a FIFO": Case(lambda t: (fifo(tiny_map(t) / "map.json"), ["evaluate", str(t / "map")])[-1], "map.json",
                            "is a FIFO"),
    "map.json a list": Case(lambda t: edited_map(t, lambda d: "[1, 2]"), "map.json", "not a ColonSLAM map"),
    "score_l NaN": Case(lambda t: edited_map(t, lambda d: d["decisions"][1].update(score_l=float("nan"))), "map.json",
                        "'score_l' must be a finite number or null, got nan"),
    "score_l -Infinity": Case(lambda t: edited_map(t, lambda d: d["decisions"][2].update(score_l=-float("inf"))),
                              "map.json", "'score_l' must be a finite number"),
    "score_l 10**400": Case(lambda t: edited_map(t, lambda d: d["decisions"][2].update(score_l=10**400)), "map.json",
                            "'score_l' must be a finite number"),
    "candidate score NaN": Case(lambda t: edited_map(t, lambda d: d["decisions"][2]["candidates"][0].update(
        score=float("nan"))), "map.json", "'candidates' must be"),
    "candidates not objects": Case(lambda t: edited_map(t, lambda d: d["decisions"][2].update(candidates=[3])),
                                   "map.json", "'candidates' must be"),
    "20,000 decisions for 3 submaps": Case(lambda t: edited_map(t, _many_decisions), "map.json",
                                           "holds 20000 decisions (one per submap), but its sequence"),
    "submap id beyond the sequence": Case(_beyond_sequence, "map.json", "has only 3 submaps"),
    "explore a map whose ids exceed the sequence": Case(lambda t: ["explore", *_beyond_sequence(t)[1:]], "seq",
                                                        "has only 3 submaps"),
    "sequence folder missing": Case(_missing_sequence, "map.json", "does not exist (moved or deleted?)"),
    "export of a map with a bad decision": Case(lambda t: edited_map(
        t, lambda d: d["decisions"][0].update(trigger="magic"), command="export") + ["--all", str(t / "ply")],
        "map.json", "unknown trigger"),
    # evaluate --labels
    "labels of another sequence": Case(_labels_elsewhere, "labels.txt", "labels of the sequence"),
    "labels beyond the sequence": Case(lambda t: (tiny_map(t), (t / "l.txt").write_text("0-7\n"),
                                                  ["evaluate", str(t / "map"), "--labels", str(t / "l.txt")])[-1],
                                       "l.txt", "submap 7 is not in the sequence"),
    "labels a folder": Case(lambda t: ["evaluate", str(tiny_map(t)), "--labels", str(t / "seq")], "seq",
                            "is a folder, not a labels file"),
    "labels file missing": Case(lambda t: ["evaluate", str(tiny_map(t)), "--labels", str(t / "nope.txt")],
                                "nope.txt", "does not exist"),
    # configuration
    "--config a folder": Case(lambda t: _run(t, "--config", str(t)), "{tmp}", "config file is a folder"),
    "--config nested 5000 deep": Case(lambda t: (_file(t).write_text("v = " + "[" * 5000 + "]" * 5000),
                                                 _run(t, "--config", str(t / "a_file")))[-1], "a_file",
                                      "nested too deeply"),
    "--set nested 5000 deep": Case(lambda t: _run(t, "--set", "m=" + "[" * 5000 + "]" * 5000), "--set",
                                   "nested too deeply"),
    "--threads -1": Case(lambda t: ["--threads", "-1", *_run(t)], "--threads", "must be between 1 and"),
    "--threads 400 digits": Case(lambda t: ["--threads", "9" * 400, *_run(t)], "--threads", "must be between 1 and"),
    "--set cache_dir= a file": Case(lambda t: _run(t, "--set", f"cache_dir=\"{_file(t)}\""), "a_file",
                                    "exists and is not a folder"),
    "--set matcher=bogus in retrieval mode": Case(lambda t: _run(t, "--set", "matcher=\"bogus\"", "--mode",
                                                                 "retrieval"), "--set matcher", "matcher must be one of"),
    "--set slam=3": Case(lambda t: _run(t, "--set", "slam=3"), "--set slam=3", "'slam' must be a table"),
    "--set m=-1": Case(lambda t: _run(t, "--set", "m=-1"), "--set m=-1", "m must be >= 0"),
    "simulate render.width=-5": Case(lambda t: _simulate(t, "render.width=-5"), "--set render.width=-5",
                                     "width must be >= 16"),
    "simulate trajectory.num_submaps=0": Case(lambda t: _simulate(t, "trajectory.num_submaps=0"),
                                              "trajectory.num_submaps=0", "num_submaps must be >= 1"),
    "simulate render.fov_deg=nan": Case(lambda t: _simulate(t, "render.fov_deg=nan"), "fov_deg", "fov_deg must be in"),
    "simulate one-number range": Case(lambda t: _simulate(t, "anatomy.fold_spacing_mm=[5.0]"), "fold_spacing_mm",
                                      "must be [low, high]"),
    "simulate sequences=[]": Case(lambda t: _simulate(t, "sequences=[]"), "sequences", "non-empty list"),
    "simulate num_submaps for the paper profile": Case(
        lambda t: ["simulate", "--profile", "paper", "--out", str(t / "sim"), "--set", "trajectory.num_submaps=4"],
        "--set", "set sequences=[...]"),
    # run --out
    "run --out the sequence itself": Case(lambda t: _run(t, out=t / "seq"), "seq", "would replace the input"),
    "run --out a folder holding the sequence": Case(lambda t: _run(t, out=t), "{tmp}", "would replace the input"),
    "run --out an unrelated non-empty folder": Case(lambda t: _run(t, out=_nonempty(t, "notes")), "notes",
                                                    "holds no map; refusing to replace it"),
    "run --out an existing map without --overwrite": Case(lambda t: (tiny_map(t), _run(t))[-1], "map",
                                                          "pass --overwrite"),
    "run --out SEQ/03, named like a submap": Case(lambda t: _run(t, out=t / "seq" / "03"), "03",
                                                  "03 is named like its submap folders"),
    "run --out inside a submap folder": Case(lambda t: _run(t, out=t / "seq" / "01" / "map"), "map",
                                             "01 is one of its submap folders"),
    "run --out SEQ/notes/keyframes": Case(lambda t: _run(t, out=t / "seq" / "notes" / "keyframes"), "keyframes",
                                          "would make notes look like a submap"),
    "run --overwrite of a map whose registration.json is a FIFO": Case(
        lambda t: (fifo(tiny_map(t) / "registration.json"), _run(t, "--overwrite"))[-1], "registration.json",
        "is a FIFO, not a regular registration file"),
    "run with a truncated keyframe in its last submap": Case(lambda t: (sequence(t / "seq"), _truncate(
        t / "seq" / "02" / "KeyFrames" / "f_0003.png"), _run(t))[-1], "f_0003.png", "cannot be decoded"),
    "run --out under a file": Case(lambda t: _run(t, out=_file(t) / "map"), "a_file", "is a file, not a folder"),
    "run --out a file": Case(lambda t: _run(t, out=_file(t)), "a_file", "exists and is not a folder"),
    # other outputs under a file
    "export --out under a file": Case(lambda t: ["export", str(tiny_map(t)), "--node", "0", "--out",
                                                 str(_file(t) / "n.ply")], "a_file", "is a file"),
    "export --all under a file": Case(lambda t: ["export", str(tiny_map(t)), "--all", str(_file(t) / "d")], "a_file",
                                      "is a file"),
    "export --out a folder": Case(lambda t: ["export", str(tiny_map(t)), "--node", "0", "--out", str(t)], "{tmp}",
                                  "is a folder"),
    "evaluate --out under a file": Case(lambda t: ["evaluate", str(tiny_map(t)), "--out", str(_file(t) / "e")],
                                        "a_file", "is a file"),
    "simulate --out under a file": Case(lambda t: _simulate(t, out=_file(t) / "sim"), "a_file", "is a file"),
    "simulate --overwrite of an unrelated folder": Case(lambda t: _simulate(t, out=_nonempty(t, "docs")) +
                                                        ["--overwrite"], "docs", "refusing to replace it"),
    "import-colmap under a file": Case(lambda t: _import(t, out=_file(t) / "seq"), "a_file", "is a file"),
    "train --out under a file": Case(lambda t: _train(t, _file(t) / "L.pt"), "a_file", "is a file"),
    "train --out an existing text file": Case(lambda t: _train(t, _file(t)), "a_file",
                                              "exists and is not a ColonSLAM checkpoint"),
    "train --cache-dir a file": Case(lambda t: _train(t, t / "L.pt", "--cache-dir", str(_file(t))), "a_file",
                                     "exists and is not a folder"),
    # COLMAP import
    "import-colmap --fps 0": Case(lambda t: _import(t, "--fps", "0"), "--fps", "positive frame rate"),
    "import-colmap --fps -1": Case(lambda t: _import(t, "--fps", "-1"), "--fps", "positive frame rate"),
    "COLMAP image name ../../": Case(lambda t: _import(t, names=("frame_0001.png", "../../../../etc/hostname")),
                                     "images.txt", "line "),
    "COLMAP absolute image name": Case(lambda t: _import(t, names=("frame_0001.png", "/etc/hostname")),
                                       "images.txt", "not inside the images folder"),
    "COLMAP camera fx 0": Case(lambda t: _import(t, fx=0.0), "sparse/0", "focal lengths must be positive"),
    "import-colmap into its own images folder's parent": Case(lambda t: _import(t, out=t), "{tmp}",
                                                              "would replace the input"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_hostile_command_is_one_clear_line(name, tmp_path, capfd, monkeypatch):
    assert_refused_before_models(CASES[name], tmp_path, capfd, monkeypatch)


def test_num_submaps_is_honoured_for_one_sequence_profiles():
    from colonslam.config import load_config
    from colonslam.sim.profiles import profile_config
    from colonslam.sim.sequences import submap_counts

    profile = profile_config("tiny")
    config = submap_counts(profile, load_config(profile, None, ["trajectory.num_submaps=4"], table="sim"))
    assert config.sequences == [4]
    assert submap_counts(profile, profile).sequences == [10]


def test_matcher_names_are_the_matchers_module_names():
    from colonslam.features.matching import MATCHERS as DEFINED

    assert set(MATCHERS) == set(DEFINED)


def test_labels_that_cannot_be_checked_are_scored_with_a_warning(tmp_path, capfd):
    map_dir = tiny_map(tmp_path)
    (tmp_path / "lone.txt").write_text("0-2\n1\n")
    assert main(["evaluate", str(map_dir), "--labels", str(tmp_path / "lone.txt")]) == 0
    assert capfd.readouterr().err == ""  # the same places as the sequence's own labels.txt
    (tmp_path / "lone.txt").write_text("0\n1-2\n")
    assert main(["evaluate", str(map_dir), "--labels", str(tmp_path / "lone.txt")]) == 0
    err = capfd.readouterr().err
    assert err.startswith("warning:") and "differs from the sequence's own" in err
    (tmp_path / "seq" / "labels.txt").unlink()
    assert main(["evaluate", str(map_dir), "--labels", str(tmp_path / "lone.txt")]) == 0
    out, err = capfd.readouterr()
    assert err.startswith("warning:") and "cannot be checked" in err and len(err.splitlines()) == 1
    assert "0.000" in out  # scored with the given labels: node 0 merges 0 and 2, which they call different


def test_run_out_empty_folder_is_accepted_before_the_work(tmp_path):
    from colonslam.io.paths import check_new_output
    from colonslam.topo.map import is_map_folder

    (tmp_path / "empty").mkdir()
    check_new_output(tmp_path / "empty", inputs=[tmp_path / "seq"], is_ours=is_map_folder)
    check_new_output(tiny_map(tmp_path), overwrite=True, inputs=[tmp_path / "seq"], is_ours=is_map_folder)


def test_map_folders_inside_a_sequence_that_it_ignores_are_accepted(tmp_path):
    from colonslam.io.layout import submap_clash
    from colonslam.io.sequence import read_sequence

    root = sequence(tmp_path / "seq")
    for out in (root / "maps" / "run1", root / "map", root / ".maps" / "03", root / "ground_truth" / "01",
                tmp_path / "03"):
        assert submap_clash(root, out) is None, out
    save_map(other_map(), root / "maps" / "run1")
    assert len(read_sequence(root)) == 3


def test_train_replaces_a_checkpoint_and_other_files_only_with_overwrite(tmp_path):
    import torch

    from colonslam.commands.train import check_checkpoint_output
    from colonslam.errors import OutputError
    from colonslam.features.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION

    torch.save({"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION}, tmp_path / "L.pt")
    check_checkpoint_output(tmp_path / "L.pt")  # an earlier checkpoint: replaced
    check_checkpoint_output(tmp_path / "new.pt")  # nothing there yet
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(OutputError, match="not a ColonSLAM checkpoint"):
        check_checkpoint_output(tmp_path / "other.pt")
    check_checkpoint_output(tmp_path / "other.pt", overwrite=True)


def test_save_map_replaces_a_map_whole_and_never_a_foreign_folder(tmp_path):
    map_dir = tiny_map(tmp_path)
    (map_dir / "stale.txt").write_text("from the old map\n")
    save_map(other_map(), map_dir)
    assert sorted(p.name for p in map_dir.iterdir()) == ["map.graphml", "map.json", "results.txt"]
    assert load_map(map_dir).nodes == [[0, 1, 2]]
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious\n")
    with pytest.raises(Exception, match="holds no map"):
        save_map(other_map(), tmp_path / "mine")
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "precious\n"


@contextlib.contextmanager
def _read_only_folder(tmp: Path):
    """A folder no write can enter: chmod for a normal user, a read-only tmpfs for root (else skip)."""
    folder = tmp / "ro"
    folder.mkdir()
    if os.geteuid() != 0:
        folder.chmod(0o555)
        try:
            yield folder
        finally:
            folder.chmod(0o755)
        return
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(folder)], check=False,
                      capture_output=True).returncode != 0:
        pytest.skip("cannot make a read-only folder here (root without mount rights)")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=False)


@contextlib.contextmanager
def _immutable_folder(tmp: Path):
    folder = tmp / "immutable"
    folder.mkdir()
    if subprocess.run(["chattr", "+i", str(folder)], capture_output=True, check=False).returncode != 0:
        pytest.skip("chattr +i is not available here (needs root and a file system that supports it)")
    try:
        yield folder
    finally:
        subprocess.run(["chattr", "-i", str(folder)], check=False)


@pytest.mark.parametrize("kind", ["read-only", "immutable"])
@pytest.mark.parametrize("command", ["run", "export", "import-colmap", "simulate", "evaluate"])
def test_unwritable_output_is_refused_before_the_work(kind, command, tmp_path, capfd, monkeypatch):
    import colonslam.topo.models

    monkeypatch.setattr(colonslam.topo.models.Models, "for_config",
                        lambda self, config: pytest.fail("reached model loading"))
    maker = _read_only_folder if kind == "read-only" else _immutable_folder
    with maker(tmp_path) as folder:
        argv = {"run": lambda: _run(tmp_path, out=folder / "map"),
                "export": lambda: ["export", str(tiny_map(tmp_path)), "--all", str(folder / "ply")],
                "import-colmap": lambda: _import(tmp_path, out=folder / "seq"),
                "simulate": lambda: _simulate(tmp_path, out=folder / "sim"),
                "evaluate": lambda: ["evaluate", str(tiny_map(tmp_path)), "--out", str(folder / "eval")]}[command]()
        capfd.readouterr()
        assert main(argv) == 2
        err = capfd.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "cannot be written" in err and str(folder) in err, err
        assert not any(folder.iterdir())
