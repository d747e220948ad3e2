"""``colonslam batch`` on three tiny simulated sequences through Ray embedded on this machine.

Ray starts once for the module (a few seconds). Retrieval mode keeps each mapping to seconds.
Torch's float sums depend on its thread count, so the sequential reference runs with one thread,
as each Ray task does with ``--cpus-per-task 1``.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from colonslam.batch.runner import plan, run_batch  # noqa: E402
from colonslam.batch.sequences import SequenceJob, fingerprint, map_job, previous_result  # noqa: E402
from colonslam.cli import main  # noqa: E402
from colonslam.executor import RayExecutor, Resources, SequentialExecutor, TaskError, start_ray  # noqa: E402
from colonslam.topo.config import SLAMConfig  # noqa: E402

MODE = ["--mode", "retrieval"]
pytestmark = pytest.mark.usefixtures("one_torch_thread")
# Two small colons besides the session's tiny one: 4 submaps (~34 keyframes) at 160x128.
SHORT = ["sequences=[4]", "render.width=160", "render.height=128"]


@pytest.fixture(scope="module")
def local_ray():
    start_ray(None, num_cpus=2)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the flaky task below
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def sequences(tiny_sequence, tmp_path_factory) -> list[Path]:
    """The session's tiny colon (10 submaps) and two small ones of other seeds (4 submaps)."""
    from colonslam.config import load_config
    from colonslam.sim.profiles import profile_config
    from colonslam.sim.sequences import simulate_profile

    root = tmp_path_factory.mktemp("batch_sequences")
    short = load_config(profile_config("tiny"), sets=SHORT, table="sim")
    paths = [tiny_sequence]
    for seed in (1, 2):
        simulate_profile(root / f"seed_{seed}", seed=seed, config=short)
        paths.append(root / f"seed_{seed}")
    return paths


@pytest.fixture(scope="module")
def reference(sequences, tmp_path_factory) -> dict[str, Path]:
    """Each sequence mapped by the sequential ``colonslam run`` (one torch thread)."""
    root = tmp_path_factory.mktemp("batch_reference")
    maps = {}
    for path in sequences:
        assert main(["--threads", "1", "run", str(path), "--out", str(root / path.name), *MODE, "--no-register"]) == 0
        maps[path.name] = root / path.name
    return maps


def decisions(map_dir: Path) -> list[dict]:
    """The recorded decisions without their timings (the only part that differs run to run)."""
    data = json.loads((map_dir / "map.json").read_text())
    return [{k: v for k, v in d.items() if k not in ("elapsed_ms", "cpu_ms")} for d in data["decisions"]]


def assert_same_map(batch_map: Path, run_map: Path) -> None:
    for name in ("results.txt", "map.graphml"):
        assert (batch_map / name).read_bytes() == (run_map / name).read_bytes(), name
    assert decisions(batch_map) == decisions(run_map)


def bad_sequence(root: Path) -> Path:
    """A sequence folder whose metadata is not JSON: the one-line error must name the file."""
    bad = root / "broken"
    (bad / "0" / "KeyFrames").mkdir(parents=True)
    (bad / "sequence.json").write_text("{ not json")
    return bad


@pytest.fixture(scope="module")
def batch_out(local_ray, sequences, reference, tmp_path_factory) -> tuple[Path, int, Path]:
    """One ``colonslam batch`` over the three sequences and a broken one, through local Ray."""
    out = tmp_path_factory.mktemp("batch") / "out"
    bad = bad_sequence(tmp_path_factory.mktemp("bad"))
    code = main(["batch", *map(str, sequences[:2]), str(bad), str(sequences[2]), "--out", str(out), *MODE,
                 "--workers", "2"])
    return out, code, bad


def summary(out: Path) -> dict[str, dict]:
    import csv

    with open(out / "summary.csv", newline="") as f:
        return {row["sequence"]: row for row in csv.DictReader(f)}


def test_ray_maps_are_the_sequential_runs(batch_out, sequences, reference):
    out, _, _ = batch_out
    for path in sequences:
        assert_same_map(out / path.name, reference[path.name])
        assert (out / path.name / "map.graphml").is_file()
        assert (out / "logs" / f"{path.name}.log").read_text().strip().endswith("s")
    rows = summary(out)
    for path in sequences:
        row = rows[path.name]
        assert row["status"] == "done" and row["submaps"] == str(len(decisions(reference[path.name])))
        assert row["nodes"] == str(len((reference[path.name] / "results.txt").read_text().splitlines()))
        assert row["recall"] != "" and row["device"].startswith("cpu")
        assert "evaluation.json" in os.listdir(out / path.name)
    assert "Ray" in (out / "summary.md").read_text()


def test_bad_sequence_reported_while_the_others_finish(batch_out, sequences):
    out, code, bad = batch_out
    assert code == 2
    row = summary(out)["broken"]
    assert row["status"] == "failed" and str(bad / "sequence.json") in row["error"]
    assert "\n" not in row["error"] and "Traceback" not in row["error"]
    assert not (out / "broken").exists()
    assert all(summary(out)[p.name]["status"] == "done" for p in sequences)


def test_models_are_loaded_once_per_worker(batch_out, sequences):
    out, _, _ = batch_out
    records = [json.loads((out / p.name / "batch.json").read_text())["result"] for p in sequences]
    by_worker: dict[str, list[bool]] = {}
    for r in records:
        by_worker.setdefault(r["worker"], []).append(r["models_loaded"])
    assert all(loads.count(True) == 1 for loads in by_worker.values()), by_worker


def test_second_invocation_skips_everything(batch_out, sequences, capsys):
    out, _, _ = batch_out
    before = {p.name: (out / p.name / "map.json").stat().st_mtime_ns for p in sequences}
    assert main(["batch", *map(str, sequences), "--out", str(out), *MODE]) == 0
    assert {p.name: (out / p.name / "map.json").stat().st_mtime_ns for p in sequences} == before
    assert {r["status"] for r in summary(out).values()} == {"skipped"}
    assert "3 skipped" in capsys.readouterr().out


def test_a_changed_setting_or_sequence_is_mapped_again(batch_out, sequences):
    out, _, _ = batch_out
    job = SequenceJob(str(sequences[1]), sequences[1].name, str(out), SLAMConfig(mode="retrieval"))
    assert previous_result(job) is not None
    changed = SequenceJob(job.sequence, job.name, job.out, SLAMConfig(mode="retrieval", m=3))
    assert fingerprint(changed) != fingerprint(job) and previous_result(changed) is None
    cached = SequenceJob(job.sequence, job.name, job.out, SLAMConfig(mode="retrieval", cache_dir="/elsewhere"))
    assert previous_result(cached) is not None  # where caches live does not change the map


def die_once(marker: Path, job: SequenceJob):
    """Kill the worker process the first time (as the OOM killer would), map the sequence after."""
    if not marker.exists():
        marker.touch()
        os._exit(1)
    return map_job(job)


def always_die(_item):
    os._exit(1)


def test_a_task_whose_worker_dies_is_retried(local_ray, sequences, reference, tmp_path):
    job = plan([sequences[1]], tmp_path / "out", SLAMConfig(mode="retrieval")).jobs[0]
    task = functools.partial(die_once, tmp_path / "died")
    batch = run_batch([job], RayExecutor(retries=1), Resources(cpus=1), task=task)
    assert (tmp_path / "died").exists()
    assert [r.status for r in batch.results] == ["done"]
    assert_same_map(job.map_dir, reference[sequences[1].name])


def test_retries_are_bounded(local_ray):
    [(_, value)] = list(RayExecutor(retries=1).run(always_die, [0]))
    assert isinstance(value, TaskError) and "died 2 times" in value.message


def test_without_ray_the_same_tasks_run_sequentially(monkeypatch, sequences, reference, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now fails as if it were not installed
    out = tmp_path / "out"
    assert main(["--threads", "1", "batch", str(sequences[2]), "--out", str(out), *MODE]) == 0
    err = capsys.readouterr().err
    assert "Ray is not installed" in err and "pip install 'colonslam[distributed]'" in err
    assert_same_map(out / sequences[2].name, reference[sequences[2].name])
    assert "sequential" in (out / "summary.md").read_text()
    assert main(["batch", str(sequences[2]), "--out", str(out), "--address", "auto"]) == 2


def test_interrupted_batch_finishes_on_rerun(sequences, reference, tmp_path):
    small = sequences[1:]
    jobs = plan(small, tmp_path / "out", SLAMConfig(mode="retrieval")).jobs

    def interrupted_at_second(job):
        if job.name == small[1].name:
            raise KeyboardInterrupt  # Ctrl-C while the second sequence is being mapped
        return map_job(job)

    with pytest.raises(KeyboardInterrupt):
        run_batch(jobs, SequentialExecutor(), task=interrupted_at_second)
    statuses = {r["sequence"]: r["status"] for r in summary(tmp_path / "out").values()}
    assert statuses == {small[0].name: "done", small[1].name: "interrupted"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.name.startswith(".")) == []  # no half map
    batch = run_batch(jobs, SequentialExecutor())
    assert [r.status for r in batch.results] == ["skipped", "done"]
    for path in small:
        assert_same_map(tmp_path / "out" / path.name, reference[path.name])


def test_embedded_ray_binds_this_machine_only(local_ray):
    assert {node["NodeManagerAddress"] for node in ray.nodes()} == {"127.0.0.1"}
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"


# --- the other heavy loops on the same executor


def tree_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_simulate_seeds_on_ray_equals_the_sequential_simulations(local_ray, sequences, tmp_path, capsys):
    out = tmp_path / "seeds"
    argv = ["simulate", "--profile", "tiny", *(f"--set={s}" for s in SHORT), "--seeds", "1-2", "--out", str(out),
            "--quiet"]
    assert main([*argv, "--workers", "2"]) == 0
    for path in sequences[1:]:  # seed_1 and seed_2, simulated one after another by the fixture
        assert tree_bytes(out / path.name) == tree_bytes(path)
    capsys.readouterr()
    assert main(argv) == 0
    assert capsys.readouterr().out.count("exists, kept") == 2


def test_parse_seeds():
    from colonslam.errors import ConfigError
    from colonslam.sim.seeds import parse_seeds

    assert parse_seeds("1000-1003") == [1000, 1001, 1002, 1003]
    assert parse_seeds("1,5,7-9,5") == [1, 5, 7, 8, 9]
    for bad in ("9-7", "a-b", "1;2", ""):
        with pytest.raises(ConfigError):
            parse_seeds(bad)


def test_training_activations_cached_on_ray_equal_the_sequential_ones(local_ray, sequences, tmp_path):
    import numpy as np

    from colonslam.features.backbones import build_backbone
    from colonslam.features.cache import ArrayCache
    from colonslam.io.sequence import read_sequence
    from colonslam.training.data import trunk_features
    from colonslam.training.loop import TrainConfig
    from colonslam.training.trunk import prefilled_trunk_cache

    config = TrainConfig()
    paths = sequences[1:]
    with prefilled_trunk_cache(paths, config, None, RayExecutor(workers=2), tmp_path) as cache_dir:
        cache = ArrayCache("trunk", disk_dir=cache_dir)
        backbone = build_backbone(config.backbone)
        for path in paths:
            keyframes = [kf for s in read_sequence(path).submaps for kf in s.keyframes]
            cached, _ = trunk_features(backbone, keyframes, cache, config.trunk_batch)
            assert cache.disk_hits == len(keyframes) and cache.misses == 0
            cache.disk_hits = 0
            fresh, _ = trunk_features(backbone, keyframes, ArrayCache("trunk"), config.trunk_batch)
            assert np.array_equal(cached.numpy(), fresh.numpy())
    assert list(tmp_path.iterdir()) == []  # the scratch cache is gone


def test_ablation_on_ray_has_the_sequential_rows(local_ray):
    import test_evaluation_tables as tables

    from colonslam.evaluation.ablation import TABLE1, run_ablation
    from colonslam.evaluation.ablation_tasks import ablation_over

    for module in {tables.__name__, tables.TableScorer.__module__}:
        ray.cloudpickle.register_pickle_by_value(sys.modules[module])
    sequences = [tables.constructed_sequence("seqA"), tables.constructed_sequence("seqB")]
    models = tables.FakeModels(sequences[0].labels)
    expected_maps, maps, rows = {}, {}, []
    expected = run_ablation(sequences, SLAMConfig(), models,
                            on_map=lambda v, s, m: expected_maps.__setitem__((s.name, v.key), m.nodes))
    result = ablation_over(RayExecutor(workers=2), sequences, SLAMConfig(), TABLE1, models=models,
                           on_row=rows.append, on_map=lambda v, s, m: maps.__setitem__((s.name, v.key), m.nodes))

    def table(rows):
        return [(r.variant, r.sequence, r.nodes, r.evaluation.summary(), len(r.latencies_ms)) for r in rows]

    assert table(result.rows) == table(expected.rows) == table(rows)
    assert maps == expected_maps and result.sequences == expected.sequences

    saved = {key: m for key, m in expected_maps.items()}
    reused = ablation_over(RayExecutor(), sequences[:1], SLAMConfig(), TABLE1, models=None,
                           reuse=lambda v, s, c: _map_of(saved[(s.name, v.key)]), warmup_known={"seqA": 1.5},
                           on_map=lambda *a: pytest.fail("a reused row was run again"))
    assert table(reused.rows)[0][:4] == table(expected.rows)[0][:4] and reused.warmup_s == {"seqA": 1.5}


def _map_of(nodes: list[list[int]]):
    """A saved map holding these nodes (decisions in submap order), as a reused ablation row."""
    from colonslam.topo.map import Decision, replay

    node_of = {s: n for n, members in enumerate(nodes) for s in members}
    decisions, seen = [], set()
    for submap in sorted(node_of):
        node = node_of[submap]
        decisions.append(Decision(submap, node, node not in seen, "first" if not decisions else "network"))
        seen.add(node)
    return replay(decisions)
