"""Settings resolved once, by the same function, for every command: th_sim and what follows it are
numbers once resolved (read from the checkpoint, without building its network), and a ``--set``
given to ``batch`` or ``live`` reaches the loop exactly as one given to ``run``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from colonslam.cli import build_parser, main
from colonslam.commands.live import live_settings
from colonslam.errors import WeightsError
from colonslam.features.checkpoint import DEFAULT_CHECKPOINT, load_scorer, read_checkpoint, stored_thresholds
from colonslam.topo.config import SLAMConfig, config_from_map
from colonslam.topo.settings import resolve, resolve_settings, scorer_th_sim
from colonslam.topo.slam import ColonSLAM
from colonslam.topo.synthetic import write_synthetic_sequence

FOLLOWERS = ("th_sim", "place_th", "covisibility_threshold")


@pytest.mark.parametrize("profile", ["cpu", "paper"])
@pytest.mark.parametrize("mode", ["full", "network", "retrieval", "voting"])
def test_a_mode_with_the_network_resolves_th_sim_and_its_followers_to_numbers(mode, profile):
    settings = resolve_settings(None, [f"profile={profile}"], mode=mode)
    values = [getattr(settings.loop, name) for name in FOLLOWERS]
    assert all(isinstance(v, float) for v in values) and len(set(values)) == 1
    assert settings.requested.th_sim is None  # the record keeps what was asked for
    assert settings.th_sim in read_checkpoint(DEFAULT_CHECKPOINT)["thresholds"].values()


@pytest.mark.parametrize("mode, profile", [("full", "cpu"), ("full", "paper"), ("network", "paper"),
                                           ("retrieval", "cpu"), ("voting", "cpu")])
def test_the_resolved_th_sim_is_the_loaded_scorers_calibration(mode, profile):
    """What the loop was bound to when it read th_sim off the loaded scorer, now known beforehand."""
    settings = resolve_settings(None, [f"profile={profile}"], mode=mode)
    scorer = load_scorer(mode=settings.scorer_mode, device="cpu", acceptance=settings.loop.acceptance)
    assert settings.th_sim == scorer_th_sim(scorer, mode)


def test_given_thresholds_win_and_the_followers_follow_th_sim():
    settings = resolve_settings(None, ["th_sim=0.7", "covisibility_threshold=0.4"], mode="network")
    assert (settings.th_sim, settings.place_th, settings.covisibility_threshold) == (0.7, 0.7, 0.4)
    assert resolve_settings(None, ["place_th=0.6"]).place_th == 0.6
    lightglue = resolve_settings(None, mode="lightglue")  # never reads them: left as given, read by nobody
    assert (lightglue.th_sim, lightglue.place_th) == (None, None)


def test_a_scorer_handed_to_the_loop_brings_its_own_calibration():
    settings = resolve_settings(None, ["profile=cpu"], mode="network")
    handed = SimpleNamespace(threshold=0.5)
    slam = ColonSLAM(settings, handed, None)
    assert (slam.th_sim, slam.place_th, slam.config.covisibility_threshold) == (0.5, 0.5, 0.5)
    assert slam.recorded_config()["th_sim"] is None and slam.recorded_config()["th_sim_used"] == 0.5
    given = resolve_settings(None, ["th_sim=0.8"], mode="network")
    assert ColonSLAM(given, handed, None).th_sim == 0.8
    assert resolve(SLAMConfig(mode="network", checkpoint="/no/such.pt"), scorer=handed).th_sim == 0.5


def test_a_checkpoint_that_is_not_there_is_one_error_when_the_settings_are_resolved(tmp_path, capsys):
    with pytest.raises(WeightsError, match="checkpoint file does not exist"):
        resolve_settings(None, [f"checkpoint='{tmp_path / 'none.pt'}'"])
    resolve_settings(None, [f"checkpoint='{tmp_path / 'none.pt'}'"], mode="lightglue")  # no network: not read
    (tmp_path / "seq").mkdir()
    code = main(["run", str(tmp_path / "seq"), "--out", str(tmp_path / "map"), "--set",
                 f"checkpoint='{tmp_path / 'none.pt'}'"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "none.pt" in err and "\n" not in err


def test_the_stored_thresholds_are_a_copy_of_what_is_cached():
    first = stored_thresholds(None)
    first["network"] = -1.0  # a copy: the cache is not the caller's to change
    assert stored_thresholds(None)["network"] != -1.0


def test_an_old_map_record_without_resolved_thresholds_still_resolves():
    recorded = {"mode": "full", "th_sim": None, "place_th": None, "th_sim_used": 0.95, "profile": "auto"}
    settings = resolve(config_from_map(recorded))
    assert settings.requested.th_sim is None and isinstance(settings.th_sim, float)


def _args(argv: list[str]):
    return build_parser().parse_args(argv)


SETS = ["--set", "m=2", "--set", "place_th=0.6", "--set", "top_k=2", "--set", "profile=cpu"]


def test_live_resolves_its_options_as_run_does(tmp_path):
    write_synthetic_sequence(tmp_path / "seq", 2, seed=1, points=20)
    seq = str(tmp_path / "seq")
    run = _args(["run", seq, "--out", str(tmp_path / "m"), "--mode", "network", *SETS])
    live = _args(["live", seq, "--out", str(tmp_path / "l"), "--mode", "network", *SETS])
    ran = resolve_settings(run.config, run.set, mode=run.mode, no_prior=run.no_prior)
    lived, _ = live_settings(live)
    assert lived == ran and lived.place_th == 0.6 and lived.m == 2 and isinstance(lived.th_sim, float)


def _record(map_dir: Path) -> tuple[dict, list[dict]]:
    data = json.loads((map_dir / "map.json").read_text())
    decisions = [{k: v for k, v in d.items() if k not in ("elapsed_ms", "cpu_ms")} for d in data["decisions"]]
    return data["config"], decisions


@pytest.mark.slow
def test_a_set_given_to_batch_or_live_reaches_the_loop_as_in_run(tiny_sequence, tmp_path, monkeypatch,
                                                                 one_torch_thread):
    """The same options to run, batch (sequential, one worker) and live: the same recorded config,
    thresholds and budgets used included, and the same decisions."""
    monkeypatch.setitem(sys.modules, "ray", None)  # batch runs its tasks in this process
    options = ["--mode", "retrieval", *SETS]
    assert main(["--threads", "1", "run", str(tiny_sequence), "--out", str(tmp_path / "run"), *options,
                 "--no-register"]) == 0
    assert main(["--threads", "1", "batch", str(tiny_sequence), "--out", str(tmp_path / "batch"), *options]) == 0
    assert main(["--threads", "1", "live", str(tiny_sequence), "--out", str(tmp_path / "live"), *options,
                 "--as-fast-as-possible", "--no-explorer", "--quiet"]) == 0
    config, decisions = _record(tmp_path / "run")
    assert config["m"] == 2 and config["place_th"] == 0.6 and config["top_k"] == 2
    assert isinstance(config["th_sim_used"], float)
    for other in (tmp_path / "batch" / tiny_sequence.name, tmp_path / "live" / "map"):
        assert _record(other) == (config, decisions), other
