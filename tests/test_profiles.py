"""Matcher settings for the machine: the profile, explicit options over it, and what a run records."""

from __future__ import annotations

import pytest
import torch

from colonslam.config import load_config
from colonslam.errors import ConfigError
from colonslam.features.presets import PROFILES, matcher_settings
from colonslam.topo import config as topo_config
from colonslam.topo.config import SLAMConfig

CPU, CUDA = torch.device("cpu"), torch.device("cuda")


def test_profiles_agree_between_config_and_features():
    assert set(topo_config.PROFILES) == set(PROFILES)


def test_paper_profile_is_the_published_setting_on_any_device():
    for device in (CPU, CUDA):
        s = matcher_settings("paper", device)
        e = s.config.extractor
        assert (s.matcher, e.max_keypoints, e.resize, s.th_lg) == ("aliked+lightglue", 2048, 1024, 100)
        assert not s.config.prefilter.enabled and s.config.depth_confidence < 0 and s.config.width_confidence < 0


def test_auto_follows_the_device_and_says_why():
    cpu, gpu = matcher_settings("auto", CPU), matcher_settings("auto", CUDA)
    assert (cpu.profile, cpu.matcher, cpu.config.prefilter.enabled) == ("cpu", "xfeat+lighterglue", True)
    assert (gpu.profile, gpu.matcher, gpu.config.extractor.max_keypoints) == ("gpu", "aliked+lightglue", 2048)
    assert "no CUDA device" in cpu.describe() and "xfeat+lighterglue" in cpu.describe()
    assert cpu.config.batch_pairs == 1 < gpu.config.batch_pairs


def test_explicit_options_win_over_the_profile():
    s = matcher_settings("cpu", CPU, matcher="aliked+lightglue", max_keypoints=512, max_image_side=0,
                         prefilter=False, adaptive=True, th_lg=80)
    e = s.config.extractor
    assert (s.matcher, e.max_keypoints, e.resize, s.th_lg, s.config.prefilter.enabled) == \
        ("aliked+lightglue", 512, None, 80, False)
    assert s.config.depth_confidence > 0 and s.config.width_confidence > 0
    # every matcher under every profile takes the paper's th_LG unless one is given
    assert {matcher_settings(p, CPU, matcher=m).config.threshold for p in ("paper", "cpu", "gpu")
            for m in ("xfeat+lighterglue", "aliked+lightglue")} == {100}


@pytest.mark.parametrize("sets, message", [
    (["profile=fast"], "profile must be one of auto, cpu, gpu, paper"),
    (["device=tpu"], "device must be auto, cpu, cuda or cuda:N"),
    (["max_image_side=-1"], "max_image_side must be >= 0"),
])
def test_bad_profile_options_are_config_errors(sets, message):
    with pytest.raises(ConfigError, match=message):
        load_config(SLAMConfig(), None, sets, table="slam")


def test_one_switch_gives_the_paper_settings():
    config = load_config(SLAMConfig(), None, ["profile=paper"], table="slam")
    from colonslam.topo.models import Models

    models = Models(config)
    assert models.settings.profile == "paper" and models.settings.th_lg == 100
    assert "profile paper" in models.describe(config)


def test_cpu_profile_caps_lightglue_pairs_and_the_config_wins():
    from types import SimpleNamespace

    from colonslam.topo.slam import ColonSLAM

    cpu, paper = matcher_settings("cpu", CPU), matcher_settings("paper", CPU)
    assert cpu.max_pairs == 6 and paper.max_pairs is None
    assert "at most 6 LightGlue pairs" in cpu.describe() and "all LightGlue pairs" in paper.describe()

    matcher = SimpleNamespace(name="table", device=CPU)  # the loop reads its budgets from its settings only

    def budget(lg_max_pairs, profile):
        return ColonSLAM(SLAMConfig(mode="lightglue", profile=profile, lg_max_pairs=lg_max_pairs), None,
                         matcher).lg_max_pairs

    assert budget(None, "cpu") == 6 and budget(None, "paper") is None  # the profile's
    assert budget(3, "cpu") == 3 and budget(0, "cpu") is None  # the config's; 0 = every pair

    def screened(lg_max_screened, profile, mode="full"):
        scorer = SimpleNamespace(threshold=0.9)
        return ColonSLAM(SLAMConfig(mode=mode, profile=profile, lg_max_screened=lg_max_screened), scorer,
                         matcher).lg_max_screened

    assert cpu.max_screened == 128 and paper.max_screened is None
    assert "the 128 most similar pairs screened" in cpu.describe()
    assert screened(None, "cpu") == 128 and screened(None, "paper") is None and screened(0, "cpu") is None
    assert screened(None, "cpu", mode="lightglue") is None  # nothing ranks its pairs


def test_a_plain_run_on_a_cpu_says_what_it_uses(monkeypatch):
    from colonslam.features import device as device_module
    from colonslam.topo.models import Models

    monkeypatch.setattr(device_module.torch.cuda, "is_available", lambda: False)
    config = SLAMConfig()
    line = Models(config).describe(config)
    assert line.startswith("device cpu (") and "profile cpu (auto: no CUDA device)" in line
    assert "xfeat+lighterglue, 1024 keypoints, 640 px" in line and "pre-filter on" in line
    assert "calibrated for the vote" not in line
    covered = SLAMConfig(score_rule="coverage")
    assert "score_rule coverage with the checkpoint's th_sim" in Models(covered).describe(covered)
    pinned = SLAMConfig(score_rule="coverage", th_sim=0.9)  # a threshold of the user's own: nothing to say
    assert "calibrated for the vote" not in Models(pinned).describe(pinned)


def test_cpu_profile_asks_two_pairs_per_node_and_the_paper_one():
    from types import SimpleNamespace

    from colonslam.topo.slam import ColonSLAM

    cpu, paper, gpu = (matcher_settings(p, CPU) for p in ("cpu", "paper", "gpu"))
    assert (cpu.min_pairs, paper.min_pairs, gpu.min_pairs) == (2, 1, 1)
    assert "a node needs 2 pairs over th_LG" in cpu.describe() and "needs" not in paper.describe()
    assert cpu.to_dict()["min_pairs"] == 2
    assert matcher_settings("cpu", CPU, min_pairs=1).min_pairs == 1

    def needed(lg_min_pairs, profile):
        matcher = SimpleNamespace(name="table", device=CPU)
        return ColonSLAM(SLAMConfig(mode="lightglue", profile=profile, lg_min_pairs=lg_min_pairs), None,
                         matcher).lg_min_pairs

    assert needed(None, "cpu") == 2 and needed(None, "paper") == 1 and needed(1, "cpu") == 1
    with pytest.raises(ConfigError, match="lg_min_pairs"):
        SLAMConfig(lg_min_pairs=0)
