"""Device choice: CUDA when present, the CPU otherwise, overridable, and a clear error for a missing GPU."""

from __future__ import annotations

import pytest
import torch

from colonslam.errors import ConfigError
from colonslam.features import device as device_module
from colonslam.features.device import describe_device, half_precision_ok, resolve_device
from colonslam.features.presets import resolve_profile


def test_auto_follows_cuda_availability(monkeypatch):
    monkeypatch.setattr(device_module.torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu") == resolve_device(None)
    monkeypatch.setattr(device_module.torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")


def test_explicit_choice_wins_and_a_missing_gpu_is_a_config_error(monkeypatch):
    monkeypatch.setattr(device_module.torch.cuda, "is_available", lambda: False)
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ConfigError, match="no CUDA device"):
        resolve_device("cuda")
    with pytest.raises(ConfigError, match="unknown device 'tpu'"):
        resolve_device("tpu")
    monkeypatch.setattr(device_module.torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(device_module.torch.cuda, "device_count", lambda: 1)
    assert resolve_device("cuda:0") == torch.device("cuda:0")
    with pytest.raises(ConfigError, match="only 1 CUDA device"):
        resolve_device("cuda:1")


def test_cpu_uses_full_precision_and_the_cpu_preset():
    cpu = torch.device("cpu")
    assert not half_precision_ok(cpu) and half_precision_ok(torch.device("cuda"))
    assert describe_device(cpu).startswith("cpu (")
    assert resolve_profile("auto", cpu)[0] == "cpu"
    assert resolve_profile("auto", torch.device("cuda"))[0] == "gpu"
    assert resolve_profile("paper", torch.device("cuda"))[0] == "paper"
    with pytest.raises(ConfigError, match="unknown profile"):
        resolve_profile("fast", cpu)


def test_models_run_where_they_are_told(one_torch_thread):
    from colonslam.features.checkpoint import load_scorer
    from colonslam.features.matching import LightGlueMatcher, MatcherConfig

    matcher = LightGlueMatcher("xfeat+lighterglue", MatcherConfig(), device="cpu")
    assert matcher.device.type == "cpu" and not matcher.half
    assert next(matcher.model.parameters()).device.type == "cpu"
    scorer = load_scorer("network", device="cpu")
    assert scorer.device.type == "cpu" and next(scorer.head.parameters()).device.type == "cpu"


def test_batched_lightglue_gives_each_pair_its_own_matches(tmp_path, one_torch_thread):
    """The GPU profile's batching (batch_pairs > 1), run on the CPU: same matches as one by one."""
    import numpy as np

    from colonslam.features.local import ExtractorConfig
    from colonslam.features.matching import LightGlueMatcher, MatcherConfig
    from tests.test_matching import keyframe, texture, warp

    config = MatcherConfig(extractor=ExtractorConfig(max_keypoints=256), batch_pairs=3)
    matcher = LightGlueMatcher("xfeat+lighterglue", config, device="cpu")
    base = texture(3)
    a = keyframe(tmp_path, "a", base)
    others = [keyframe(tmp_path, f"w{k}", warp(base, 5 * k, (3 * k, -2 * k))) for k in range(3)]
    others.append(keyframe(tmp_path, "other", texture(40)))
    feats = matcher.features([a, *others])
    assert len({len(f) for f in feats}) == 1  # one keypoint count: the pairs do go through together
    pairs = [(feats[0], f) for f in feats[1:]]
    one_by_one = [matcher.match_features(x, y) for x, y in pairs]
    calls = matcher.pairs_matched
    batched = matcher.match_batch(pairs)
    assert all(np.array_equal(p, q) for p, q in zip(one_by_one, batched))
    assert matcher.pairs_matched - calls == len(pairs)
    assert matcher.count_batch([(a, kf) for kf in others]) == [len(m) for m in one_by_one]
    assert len(one_by_one[0]) > 100 > len(one_by_one[-1])  # a same place and a different one
