"""A run's settings are resolved once (topo/settings.py): the loop, the matcher and map.json read them."""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import pytest
import torch
from topo_fakes import TableMatcher, TableScorer, make_submap

from colonslam.cli import main
from colonslam.errors import ConfigError
from colonslam.features.specs import TH_LG
from colonslam.topo.config import SLAMConfig
from colonslam.topo.models import Models
from colonslam.topo.settings import Settings, resolve, resolve_settings
from colonslam.topo.slam import ColonSLAM

# None in a resolved loop means "none" (no node cap, no cache, the shipped checkpoint) or, for th_sim
# and what follows it, the loaded scorer's calibration: nothing a profile or another stage decides.
UNSET_ON_PURPOSE = {"th_sim", "place_th", "covisibility_threshold", "lg_max_nodes", "checkpoint", "cache_dir"}


def nones(obj, prefix: str = "") -> set[str]:
    """Dotted names of the None fields of a dataclass, nested dataclasses included."""
    found = set()
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if value is None:
            found.add(prefix + f.name)
        elif dataclasses.is_dataclass(value) and not isinstance(value, type):
            found |= nones(value, f"{prefix}{f.name}.")
    return found


@pytest.mark.parametrize("profile", ["auto", "cpu", "gpu", "paper"])
@pytest.mark.parametrize("mode", ["full", "network", "lightglue"])
def test_resolved_settings_leave_nothing_to_a_later_default(profile, mode):
    settings = resolve_settings(None, [f"profile={profile}", f"mode=\"{mode}\""])
    assert isinstance(settings, Settings) and settings.device == torch.device("cpu")
    assert nones(settings.loop) <= UNSET_ON_PURPOSE
    assert settings.loop.profile in ("cpu", "gpu", "paper") and settings.loop.device == "cpu"
    matcher_nones = nones(settings.matcher.config)
    assert matcher_nones == set()  # the pre-filter's bound too: the matcher's measured one
    assert settings.matcher.th_lg == settings.loop.th_lg
    assert settings.requested.profile == profile  # the record keeps what was asked for
    assert resolve(settings.loop).loop == settings.loop  # resolving again changes nothing
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.loop = SLAMConfig()


def test_the_matcher_the_loop_and_the_record_read_the_same_values():
    settings = resolve_settings(None, ["th_lg=150", "lg_max_pairs=3", "profile=cpu"])
    assert settings.matcher.th_lg == settings.loop.th_lg == 150
    assert settings.matcher.max_pairs == settings.lg_max_pairs == 3
    fake = TableMatcher(lambda a, b: 0, threshold=7)  # the loop never asks the matcher for its rules
    slam = ColonSLAM(settings, TableScorer(lambda a, b: 0.0), fake)
    assert (slam.th_lg, slam.lg_max_pairs, slam.lg_min_pairs, slam.lg_max_screened) == (150, 3, 2, 128)
    recorded = slam.recorded_config()
    assert recorded["th_lg"] == 150 and recorded["lg_max_pairs"] == 3 and recorded["matcher"] is None
    assert (recorded["th_lg_used"], recorded["lg_max_pairs_used"], recorded["lg_min_pairs_used"]) == (150, 3, 2)
    same = ColonSLAM(settings.requested, TableScorer(lambda a, b: 0.0), fake).recorded_config()
    assert json.dumps(same) == json.dumps(recorded)  # a SLAMConfig is resolved by the same function


def test_the_paper_profile_resolves_to_the_papers_values():
    settings = resolve_settings(None, profile="paper")
    loop, m = settings.loop, settings.matcher.config
    assert (loop.matcher, loop.max_keypoints, loop.max_image_side, loop.prefilter) == (
        "aliked+lightglue", 2048, 1024, False)
    assert loop.th_lg == TH_LG == 100 and m.threshold == 100
    assert (settings.lg_max_pairs, loop.lg_min_pairs, settings.lg_max_screened) == (None, 1, None)  # every pair, one
    assert settings.acceptance == "best" and m.batch_pairs == 1
    assert m.depth_confidence < 0 and m.width_confidence < 0  # no early stopping
    assert resolve_settings(None, ["profile=paper"]).loop == loop
    scorer = SimpleNamespace(threshold=0.95)
    slam = ColonSLAM(settings, scorer, TableMatcher(lambda a, b: 0))
    assert (slam.th_sim, slam.th_lg, slam.lg_max_pairs, slam.lg_min_pairs, slam.acceptance) == (
        0.95, 100, None, 1, "best")


def test_the_cpu_profile_and_explicit_options_over_it():
    cpu = resolve_settings(None, device="cpu")
    assert (cpu.loop.profile, cpu.loop.matcher, cpu.lg_max_pairs, cpu.loop.lg_min_pairs, cpu.lg_max_screened,
            cpu.acceptance, cpu.loop.th_lg) == ("cpu", "xfeat+lighterglue", 6, 2, 128, "majority", 100)
    mine = resolve_settings(None, ["lg_min_pairs=1", "max_keypoints=512", "lg_max_screened=0"], mode="lightglue")
    assert (mine.loop.lg_min_pairs, mine.matcher.min_pairs, mine.loop.max_keypoints) == (1, 1, 512)
    assert mine.lg_max_screened is None and mine.loop.mode == "lightglue"
    assert resolve_settings(None, no_prior=True).prior is False  # options read through: settings.prior
    assert resolve_settings(None, mode="voting").acceptance == "best"  # the public code's loop


def test_models_load_what_the_settings_name():
    settings = resolve_settings(None, ["profile=paper", "cache_dir='/tmp/nowhere'"])
    models = Models(settings)
    assert models.settings is settings.matcher and models.device == settings.device
    assert models.acceptance == "best" and models.cache_dir == "/tmp/nowhere"
    assert "profile paper" in models.describe(settings)


@pytest.mark.parametrize("sets, message", [
    (["nope=1"], "--set nope=1: unknown option 'nope'"),
    (["slam.th_lgg=5"], "--set slam.th_lgg=5: unknown option 'th_lgg'"),
    (["profile=fast"], "profile must be one of auto, cpu, gpu, paper"),
])
def test_a_bad_option_is_still_one_config_error(sets, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        resolve_settings(None, sets)
    with pytest.raises(ConfigError, match="device must be"):
        resolve_settings(None, device="tpu")


def test_cli_reports_an_unknown_option_in_one_line(tmp_path, capsys):
    code = main(["run", str(tmp_path), "--out", str(tmp_path / "map"), "--set", "nope=1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("colonslam run: error: --set nope=1: unknown option 'nope' (known: ")
    assert "\n" not in err and not (tmp_path / "map").exists()


def test_a_run_from_settings_decides_as_one_from_its_options():
    scorer = TableScorer(lambda q, r: 0.99 if {q[0], r[0]} == {0, 2} else 0.1)
    matcher = TableMatcher(lambda a, b: 0)
    config = SLAMConfig(mode="full", lg_max_pairs=0, lg_min_pairs=1)
    runs = [ColonSLAM(c, scorer, matcher) for c in (config, resolve(config))]
    for slam in runs:
        for i in range(3):
            slam.process(make_submap(i))
    assert runs[0].map.nodes == runs[1].map.nodes == [[0, 2], [1]]


def test_settings_travel_to_worker_processes_whole():
    import pickle

    settings = resolve_settings(None, ["m=3"])
    again = pickle.loads(pickle.dumps(settings))
    assert again == settings and again.m == 3 and again.label() == "full+prior"
    with pytest.raises(AttributeError):
        _ = settings.no_such_option
