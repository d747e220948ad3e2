"""Configuration: defaults, TOML, --set, flags, and one-line errors naming the option and its source."""

from __future__ import annotations

import pytest

from colonslam.cli import main
from colonslam.config import load_config
from colonslam.errors import ConfigError
from colonslam.sim.profiles import profile_config
from colonslam.topo.config import SLAMConfig, config_from_map
from colonslam.training.loop import TrainConfig


def slam(path=None, sets=(), **flags):
    return load_config(SLAMConfig(), path, sets, table="slam", flags={f"--{k}": {k: v} for k, v in flags.items()})


def test_paper_defaults():
    config = SLAMConfig()
    assert (config.mode, config.prior, config.m, config.th_sim, config.th_lg, config.top_k) == \
        ("full", True, 5, None, None, 3)  # th_lg None: the matcher's (100 with profile=paper, test_profiles.py)


def test_toml_then_set_then_flags(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('top_k = 4\n[slam]\nm = 3\nmode = "network"\nth_sim = 0.9\n')
    config = slam(str(path), ["slam.th_lg=150", "top_k=2"])
    assert (config.m, config.mode, config.th_sim, config.th_lg, config.top_k) == (3, "network", 0.9, 150, 2)
    assert slam(str(path)).top_k == 4  # top-level options and the [slam] table combine
    config = slam(str(path), [], mode="lightglue", prior=False)
    assert config.mode == "lightglue" and not config.prior and config.m == 3
    assert slam(str(path), [], mode=None).mode == "network"  # a flag not given changes nothing


@pytest.mark.parametrize("sets, message", [
    (["slam.mm=3"], "--set slam.mm=3: unknown option 'mm'"),
    (["m=three"], "'m' must be of type int"),
    (["m=-1"], "--set m=-1: m must be >= 0, got -1"),
    (["lg_max_pairs=-1"], "lg_max_pairs must be >= 0 or unset, got -1"),
    (["mode=fast"], "--set mode=fast: 'mode' must be one of"),
    (["th_sim=1.5"], "th_sim must be in"),
    (["nonsense"], "KEY=VALUE"),
])
def test_bad_options_are_config_errors(sets, message):
    with pytest.raises(ConfigError) as error:
        slam(None, sets)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_bad_toml_and_map_config(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[slam\n")
    with pytest.raises(ConfigError, match="TOML"):
        slam(str(path))
    path.write_text("[slam]\nm = -2\n")
    with pytest.raises(ConfigError, match=r"bad.toml: m must be >= 0, got -2"):
        slam(str(path))
    recorded = {"mode": "network", "m": 2, "th_sim_used": 0.9, "scorer": "network"}
    assert config_from_map(recorded) == SLAMConfig(mode="network", m=2)


def test_nested_options_of_other_commands(tmp_path):
    sim = load_config(profile_config("tiny"), None, ["render.width=640", "sim.slam.min_views=2"], table="sim")
    assert (sim.render.width, sim.slam.min_views, sim.render.height) == (640, 2, 208)
    with pytest.raises(ConfigError, match="unknown option 'render.widht'"):
        load_config(profile_config("tiny"), None, ["render.widht=640"], table="sim")
    with pytest.raises(ConfigError, match="--set max_epochs=0: max_epochs must be >= 1, got 0"):
        load_config(TrainConfig(), None, ["max_epochs=0"], table="train")


def test_cli_reports_a_bad_option_in_one_line(tmp_path, capsys):
    code = main(["run", str(tmp_path), "--out", str(tmp_path / "map"), "--set", "m=-1"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err == "colonslam run: error: --set m=-1: m must be >= 0, got -1"


def test_localizing_into_a_map_keeps_the_matcher_rules_it_was_built_with():
    """A CPU-built map localized into on a GPU machine (or after a profile's defaults moved) must be
    verified with the matcher, th_LG and pair rule it was built with, not the new profile's."""
    import json

    import torch
    from topo_fakes import TableMatcher, TableScorer

    from colonslam.features.presets import matcher_settings
    from colonslam.topo.config import config_for_reuse
    from colonslam.topo.slam import ColonSLAM

    matcher = TableMatcher(lambda a, b: 0)
    matcher.settings = lambda: {"matcher": "xfeat+lighterglue", "max_keypoints": 1024, "max_image_side": 640,
                                "prefilter": True, "th_lg": 100}
    scorer = TableScorer(lambda a, b: 0.0)

    def recorded(config):
        return json.loads(json.dumps(ColonSLAM(config, scorer, matcher).recorded_config()))

    # the cpu profile's choices were left to it (None in the options), so the map pins what they came to
    pinned = config_for_reuse(recorded(SLAMConfig(mode="full", profile="cpu")))
    assert (pinned.matcher, pinned.max_keypoints, pinned.max_image_side, pinned.prefilter, pinned.th_lg,
            pinned.lg_max_pairs, pinned.lg_min_pairs, pinned.lg_max_screened) == (
        "xfeat+lighterglue", 1024, 640, True, 100, 6, 2, 128)
    on_gpu = matcher_settings("gpu", torch.device("cpu"), pinned.matcher, pinned.max_keypoints, pinned.max_image_side,
                              pinned.prefilter, max_pairs=pinned.lg_max_pairs, min_pairs=pinned.lg_min_pairs)
    assert (on_gpu.matcher, on_gpu.config.extractor.max_keypoints, on_gpu.min_pairs) == (
        "xfeat+lighterglue", 1024, 2)  # the pins win over the profile a later machine picks

    assert config_for_reuse(recorded(SLAMConfig(mode="full", lg_min_pairs=1, th_lg=80))).lg_min_pairs == 1
    assert config_for_reuse(recorded(SLAMConfig(mode="full", lg_min_pairs=1, th_lg=80))).th_lg == 80
    paper = recorded(SLAMConfig(mode="full", profile="paper"))
    assert config_for_reuse(paper).lg_max_pairs == 0  # no cap stays no cap
    assert config_for_reuse(paper).lg_max_screened == 0
    older = {k: v for k, v in recorded(SLAMConfig(mode="full")).items() if k != "lg_max_screened_used"}
    assert config_for_reuse(older).lg_max_screened == 0  # built before the cap existed: screened every pair
    network_only = recorded(SLAMConfig(mode="network"))
    assert config_for_reuse(network_only) == config_from_map(network_only)
