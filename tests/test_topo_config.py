"""Run configuration: defaults, TOML, --set, and errors for typos and bad values."""

from __future__ import annotations

import pytest

from colonslam.errors import ConfigError
from colonslam.topo.command import build_config, config_from_map
from colonslam.topo.config import SLAMConfig


def test_paper_defaults():
    config = SLAMConfig()
    assert (config.mode, config.prior, config.m, config.th_sim, config.th_lg, config.top_k) == \
        ("full", True, 5, None, 100, 3)


def test_toml_then_set_then_flags(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text('[slam]\nm = 3\nmode = "network"\nth_sim = 0.9\n')
    config = build_config(str(path), ["slam.th_lg=150", "top_k=2"])
    assert (config.m, config.mode, config.th_sim, config.th_lg, config.top_k) == (3, "network", 0.9, 150, 2)
    config = build_config(str(path), [], mode="lightglue", no_prior=True)
    assert config.mode == "lightglue" and not config.prior and config.m == 3


@pytest.mark.parametrize("sets, message", [
    (["slam.mm=3"], "unknown option 'mm'"),
    (["m=three"], "must be of type int"),
    (["mode=fast"], "mode"),
    (["th_sim=1.5"], "th_sim"),
    (["nonsense"], "KEY=VALUE"),
])
def test_bad_options_are_config_errors(sets, message):
    with pytest.raises(ConfigError, match=message):
        build_config(None, sets)


def test_bad_toml_and_map_config(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[slam\n")
    with pytest.raises(ConfigError, match="TOML"):
        build_config(str(path))
    recorded = {"mode": "network", "m": 2, "th_sim_used": 0.9, "scorer": "network"}
    assert config_from_map(recorded) == SLAMConfig(mode="network", m=2)
