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

from colonslam.batch.executor import RayExecutor, Resources, SequentialExecutor, TaskError, start_ray  # noqa: E402
from colonslam.batch.runner import plan, run_batch  # noqa: E402
from colonslam.batch.sequences import SequenceJob, fingerprint, map_sequence, previous_result  # noqa: E402
from colonslam.cli import main  # noqa: E402
from colonslam.topo.config import SLAMConfig  # noqa: E402

MODE = ["--mode", "retrieval"]
pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def local_ray():
    start_ray(None, num_cpus=2)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the flaky task below
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def sequences(tiny_sequence, tmp_path_factory) -> list[Path]:
    """The session's tiny colon (10 submaps) and two shorter ones of other seeds (5 submaps)."""
    from colonslam.sim.command import simulate_profile, with_submaps
    from colonslam.sim.profiles import profile_config

    root = tmp_path_factory.mktemp("batch_sequences")
    short = with_submaps(profile_config("tiny"), 5)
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
        assert main(["--threads", "1", "run", str(path), "--out", str(root / path.name), *MODE]) == 0
        maps[path.name] = root / path.name
    return maps


def decisions(map_dir: Path) -> list[dict]:
    """The recorded decisions without their timings (the only part that differs run to run)."""
    data = json.loads((map_dir / "map.json").read_text())
    return [{k: v for k, v in d.items() if k != "elapsed_ms"} for d in data["decisions"]]


def assert_same_map(batch_map: Path, run_map: Path) -> None:
    assert (batch_map / "results.txt").read_bytes() == (run_map / "results.txt").read_bytes()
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
    return map_sequence(job)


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
    jobs = plan(sequences, tmp_path / "out", SLAMConfig(mode="retrieval")).jobs

    def interrupted_at_second(job):
        if job.name == sequences[1].name:
            raise KeyboardInterrupt
        return map_sequence(job)

    with pytest.raises(KeyboardInterrupt):
        run_batch(jobs, SequentialExecutor(), task=interrupted_at_second)
    statuses = {r["sequence"]: r["status"] for r in summary(tmp_path / "out").values()}
    assert statuses == {sequences[0].name: "done", sequences[1].name: "interrupted", sequences[2].name: "interrupted"}
    assert sorted(p.name for p in (tmp_path / "out").iterdir() if p.name.startswith(".")) == []  # no half map
    batch = run_batch(jobs, SequentialExecutor())
    assert [r.status for r in batch.results] == ["skipped", "done", "done"]
    for path in sequences:
        assert_same_map(tmp_path / "out" / path.name, reference[path.name])


def test_embedded_ray_binds_this_machine_only(local_ray):
    assert {node["NodeManagerAddress"] for node in ray.nodes()} == {"127.0.0.1"}
    assert os.environ["RAY_USAGE_STATS_ENABLED"] == "0"
