"""Backbones, preprocessing, the MLP head and the scorers: shapes, determinism, caching, asymmetry."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_training import _octagon, _place_texture

from colonslam.errors import ConfigError, WeightsError
from colonslam.features.api import PlaceScorer
from colonslam.features.backbones import BackboneConfig, build_backbone, masked_pool
from colonslam.features.checkpoint import load_scorer
from colonslam.features.descriptors import DescriptorExtractor, preprocess
from colonslam.features.network import CosineScorer, NetworkScorer, PlaceMLP
from colonslam.io import Keyframe
from colonslam.io.images import write_image

SMALL = BackboneConfig(input_size=128)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def backbone():
    return build_backbone(SMALL)


def _scope_image(rng, size=96, margin=0):
    texture = _place_texture(rng)[:size, :size]
    image = np.where(_octagon(size)[..., None], texture, 10).astype(np.uint8)
    return np.pad(image, ((margin, margin), (margin + 7, margin + 7), (0, 0)), constant_values=5) if margin else image


@pytest.mark.parametrize("variant, size, cells", [("efficientnet-lite0", 224, 7), ("efficientnet-lite1", 240, 8),
                                                  ("efficientnet-lite2", 260, 9)])
def test_efficientnet_matches_the_reference_implementation(variant, size, cells):
    reference = pytest.importorskip("efficientnet_lite_pytorch")
    from colonslam.features.efficientnet import load_imagenet
    from colonslam.features.weights import weight_path

    ours = load_imagenet(variant)
    ref = reference.EfficientNet.from_name(variant)
    ref.load_state_dict(torch.load(weight_path(variant), weights_only=True))
    ref.eval()
    x = torch.randn(1, 3, size, size, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        a, b = ours(x), ref.extract_features(x)
    assert a.shape == (1, 1280, cells, cells)
    assert torch.allclose(a, b, atol=1e-4)


def test_weights_of_another_size_are_a_one_line_error(monkeypatch):
    from colonslam.features import efficientnet
    from colonslam.features.weights import weight_path

    lite0 = weight_path("efficientnet-lite0")
    monkeypatch.setattr(efficientnet, "weight_path", lambda key: lite0)
    with pytest.raises(WeightsError, match="not efficientnet-lite2 weights"):
        efficientnet.load_imagenet("efficientnet-lite2")


def test_preprocessing_masks_the_border_and_ignores_its_width(backbone):
    rng = np.random.default_rng(0)
    image = _scope_image(rng)
    x, mask = preprocess(image, 128, backbone.mean, backbone.std)
    assert x.shape == (3, 128, 128) and mask.shape == (128, 128) and x.dtype == np.float32
    assert mask[0, 0] < 0.5 and mask[64, 64] == 1.0
    assert np.all(x[:, mask < 0.5] == 0)  # outside the view: the mean colour, no signal
    wide = np.pad(image, ((20, 20), (40, 40), (0, 0)), constant_values=3)  # same view, wider black frame
    extractor = DescriptorExtractor(backbone, "test")
    d = extractor.describe_images([image, wide])
    assert d.shape == (2, 1280) and np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-5)
    assert float(d[0] @ d[1]) > 0.995


def test_masked_pooling_ignores_cells_outside_the_view():
    features = torch.rand(1, 4, 4, 4) + 0.5
    mask = torch.ones(1, 8, 8)
    mask[:, :2, :2] = 0  # top-left feature cell is outside the view
    hot = features.clone()
    hot[0, :, 0, 0] = 100.0
    for pooling in ("gem", "avg"):
        assert torch.allclose(masked_pool(features, mask, pooling, 3.0), masked_pool(hot, mask, pooling, 3.0))
        assert not torch.allclose(masked_pool(features, None, pooling, 3.0), masked_pool(hot, None, pooling, 3.0))
    flat = torch.full((1, 2, 3, 3), 0.7)
    assert torch.allclose(masked_pool(flat, None, "gem", 3.0), torch.full((1, 2), 0.7), atol=1e-5)


def test_descriptors_are_deterministic_and_cached_on_disk(backbone, tmp_path):
    rng = np.random.default_rng(1)
    keyframes = []
    for i in range(3):
        path = tmp_path / "kf" / f"{i}.png"
        write_image(path, _scope_image(rng))
        keyframes.append(Keyframe(path, i))
    first = DescriptorExtractor(backbone, "model-a", disk_dir=tmp_path / "cache")
    d1 = first.describe(keyframes)
    assert d1.shape == (3, 1280) and d1.dtype == np.float32
    assert first.cache.misses == 3
    d2 = first.describe(keyframes[::-1])
    assert np.array_equal(d2, d1[::-1]) and first.cache.hits == 3
    again = DescriptorExtractor(backbone, "model-a", disk_dir=tmp_path / "cache")  # a new process
    assert np.array_equal(again.describe(keyframes), d1) and again.cache.disk_hits == 3
    other = DescriptorExtractor(backbone, "model-b", disk_dir=tmp_path / "cache")  # other weights: a miss
    other.describe(keyframes[:1])
    assert other.cache.misses == 1
    fresh = DescriptorExtractor(backbone, "model-a").describe_images([kf.load_image() for kf in keyframes])
    assert np.allclose(fresh, d1, atol=1e-6)  # computing again gives the same numbers


def test_mlp_batched_scoring_equals_per_pair_and_keeps_asymmetry():
    torch.manual_seed(0)
    head = PlaceMLP((16, 512, 256, 128, 64, 2)).eval()
    assert [layer.out_features for layer in head.layers] == [512, 256, 128, 64, 2]
    q = torch.nn.functional.normalize(torch.randn(5, 16), dim=1)
    r = torch.nn.functional.normalize(torch.randn(7, 16), dim=1)
    batched = head.same_probability(q, r)
    with torch.no_grad():
        naive = torch.stack([torch.stack([torch.softmax(head(qi - rj), -1)[1] for rj in r]) for qi in q])
    assert batched.shape == (5, 7) and torch.allclose(batched, naive, atol=1e-5)
    assert ((batched >= 0) & (batched <= 1)).all()
    scorer = NetworkScorer(extractor=None, head=head, threshold=0.9)
    assert isinstance(scorer, PlaceScorer)
    s = scorer.similarity(q.numpy(), q.numpy())
    assert s.shape == (5, 5) and not np.allclose(s, s.T, atol=1e-3)  # d_query - d_map is not symmetric
    assert scorer.similarity(q.numpy()[:0], r.numpy()).shape == (0, 7)


def test_cosine_scorer_is_symmetric_and_clipped():
    scorer = CosineScorer(extractor=None, threshold=0.8)
    assert isinstance(scorer, PlaceScorer) and scorer.name == "retrieval"
    d = np.array([[1, 0], [0, 1], [-1, 0], [0.6, 0.8]], np.float32)
    s = scorer.similarity(d, d)
    assert np.allclose(s, s.T) and s[0, 2] == 0.0 and s[0, 3] == pytest.approx(0.6)


def test_load_scorer_errors(tmp_path):
    with pytest.raises(WeightsError, match="does not exist"):
        load_scorer("network", checkpoint=tmp_path / "missing.pt")
    with pytest.raises(ConfigError, match="unknown scoring mode"):
        load_scorer("lightglue")
    with pytest.raises(ConfigError, match="endofm_weights"):
        build_backbone(BackboneConfig(name="endofm"))
    with pytest.raises(ConfigError, match="unknown backbone"):
        build_backbone(BackboneConfig(name="resnet"))


def test_a_checkpoint_on_a_larger_efficientnet_round_trips(tmp_path):
    from colonslam.features.checkpoint import PlaceNetwork, load_checkpoint, save_checkpoint

    config = BackboneConfig(name="efficientnet-lite2", input_size=64)
    backbone = build_backbone(config)
    assert backbone.network.tail_modules()[0]._project_conv.out_channels == 352  # Lite2's last stage
    torch.manual_seed(0)
    with torch.no_grad():
        for p in backbone.tail_parameters():
            p.add_(0.01 * torch.randn_like(p))  # a fine-tuned tail, not the ImageNet one
    path = tmp_path / "L2.pt"
    save_checkpoint(path, PlaceNetwork(backbone, PlaceMLP().eval(), {"network": 0.9}, {}), half=False)
    loaded = load_checkpoint(path)
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        assert loaded.backbone.name == "efficientnet-lite2"
        assert torch.allclose(loaded.backbone(x), backbone(x), atol=1e-6)
        assert not torch.allclose(build_backbone(config)(x), backbone(x), atol=1e-4)


@pytest.mark.parametrize("name, native", [("efficientnet-lite0", 224), ("efficientnet-lite2", 260)])
def test_an_unset_input_size_is_the_size_the_weights_were_trained_at(name, native):
    from colonslam.config import apply_overrides
    from colonslam.training.loop import TrainConfig

    assert build_backbone(BackboneConfig(name=name)).config.input_size == native
    assert build_backbone(BackboneConfig(name=name, input_size=96)).config.input_size == 96
    config = apply_overrides(TrainConfig(), {"backbone": {"name": name}})
    assert config.backbone.input_size is None and build_backbone(config.backbone).config.input_size == native


def test_a_threshold_calibrated_for_the_papers_loop_is_used_by_it(tmp_path):
    from colonslam.features.checkpoint import PlaceNetwork, save_checkpoint
    from colonslam.topo.config import SLAMConfig
    from colonslam.topo.models import Models

    backbone = build_backbone(BackboneConfig(input_size=64))
    path = tmp_path / "L.pt"
    save_checkpoint(path, PlaceNetwork(backbone, PlaceMLP().eval(), {"network": 0.85, "network@best": 0.95}, {}),
                    half=False)
    assert load_scorer("network", checkpoint=path, device="cpu").threshold == pytest.approx(0.85)
    assert load_scorer("network", checkpoint=path, device="cpu", acceptance="best").threshold == pytest.approx(0.95)
    paper = Models(SLAMConfig(checkpoint=str(path), profile="paper", device="cpu")).scorer("network")
    assert paper.threshold == pytest.approx(0.95)  # the paper's profile runs the paper's rule and its threshold
    assert Models(SLAMConfig(checkpoint=str(path), device="cpu")).scorer("network").threshold == pytest.approx(0.85)
