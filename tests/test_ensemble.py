"""Folding heads into one MLP: the folded head scores exactly the mean of the heads' logits."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from colonslam.features.network import PlaceMLP
from colonslam.training.ensemble import fold_heads

REPO = Path(__file__).resolve().parents[1]


def test_folded_head_scores_the_mean_of_the_logits():
    torch.manual_seed(0)
    heads = [PlaceMLP((16, 8, 4, 2)) for _ in range(3)]
    folded = fold_heads(heads)
    g = torch.randn(5, 16)
    with torch.no_grad():
        assert torch.allclose(folded(g), sum(h(g) for h in heads) / 3, atol=1e-5)
        q, r = torch.randn(4, 16), torch.randn(6, 16)
        assert torch.allclose(folded.pair_logits(q, r), sum(h.pair_logits(q, r) for h in heads) / 3, atol=1e-5)
        mean_prob = torch.softmax(sum(h.pair_logits(q, r) for h in heads) / 3, dim=-1)[..., 1]
        assert torch.allclose(folded.same_probability(q, r), mean_prob, atol=1e-5)
    assert [layer.out_features for layer in folded.layers] == [24, 12, 2]
    assert torch.equal(fold_heads(heads[:1])(g), heads[0](g))


def test_a_folded_head_runs_block_by_block_with_the_same_scores():
    torch.manual_seed(1)
    heads = [PlaceMLP((16, 8, 6, 4, 2)) for _ in range(3)]
    folded = fold_heads(heads).eval()
    q, r = torch.randn(4, 16), torch.randn(7, 16)
    with torch.no_grad():
        folded.run_blocks = False
        dense = folded.pair_logits(q, r)
        assert folded._blocks is None
        folded.run_blocks = True
        assert torch.allclose(folded.pair_logits(q, r), dense, atol=1e-5)
        assert folded._blocks is not None  # inference took the block copy by itself
        assert folded.freeze_blocks() == 3
        assert torch.allclose(folded.same_probability(q, r), torch.softmax(dense, -1)[..., 1], atol=1e-6)
        folded.layers[1].weight[0, -1] = 0.5  # one weight across blocks: no longer block-diagonal
        changed = folded.same_probability(q, r)  # the copy is taken again from the changed weights
        assert folded._blocks is None
        folded.run_blocks = False
        assert torch.allclose(changed, folded.same_probability(q, r), atol=1e-6)
        assert not torch.allclose(changed, torch.softmax(dense, -1)[..., 1], atol=1e-4)
        assert folded.freeze_blocks() == 1
    assert heads[0].eval().freeze_blocks() == 1  # a plain head is left as it is
    folded.run_blocks = True
    with torch.no_grad():
        folded.same_probability(q, r)
    folded.train()
    assert folded._blocks is None  # training drops the frozen copy
    with torch.no_grad():
        training_logits = folded.pair_logits(q, r)  # training mode runs dense, whatever the weights
    assert folded._blocks is None and training_logits.shape == (4, 7, 2)


def test_a_block_copy_follows_weights_loaded_in_place():
    torch.manual_seed(2)
    first, second = fold_heads([PlaceMLP((16, 8, 6, 2)) for _ in range(2)]).eval(), \
        fold_heads([PlaceMLP((16, 8, 6, 2)) for _ in range(2)]).eval()
    q, r = torch.randn(3, 16), torch.randn(5, 16)
    first.same_probability(q, r)
    first.load_state_dict(second.state_dict())  # copies in place: same storage, newer version
    assert torch.allclose(first.same_probability(q, r), second.same_probability(q, r), atol=1e-6)


def test_heads_of_other_shapes_do_not_fold():
    with pytest.raises(ValueError):
        fold_heads([PlaceMLP((16, 8, 2)), PlaceMLP((16, 8, 4, 2))])
    with pytest.raises(ValueError):
        fold_heads([PlaceMLP((16, 8, 2)), PlaceMLP((12, 8, 2))])


def test_the_ensemble_script_refuses_one_checkpoint_in_one_line(tmp_path):
    result = subprocess.run([sys.executable, str(REPO / "bench" / "ensemble.py"), "--checkpoint", "a.pt", "--val",
                             "v", "--out", "o.pt"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert result.returncode == 2
    assert result.stderr.strip() == "error: --checkpoint: give two or more checkpoints to fold"
    assert not (tmp_path / "o.pt").exists()


def test_only_heads_on_one_backbone_fold(tmp_path):
    from colonslam.errors import ConfigError
    from colonslam.features.backbones import BackboneConfig, build_backbone
    from colonslam.features.checkpoint import PlaceNetwork, save_checkpoint
    from colonslam.training.ensemble import ensemble_checkpoint, same_backbone

    config = BackboneConfig(input_size=128)
    a, b = build_backbone(config), build_backbone(config)
    assert same_backbone(a, b)
    with torch.no_grad():
        next(iter(b.tail_parameters())).add_(0.01)  # another fine-tuning of the tail
    assert not same_backbone(a, b)
    paths = [tmp_path / "a.pt", tmp_path / "b.pt"]
    for path, backbone in zip(paths, (a, b)):
        save_checkpoint(path, PlaceNetwork(backbone, PlaceMLP((backbone.dim, 8, 2))), half=False)
    with pytest.raises(ConfigError, match="b.pt: another backbone"):
        ensemble_checkpoint(paths, [], tmp_path / "out.pt")
    assert not (tmp_path / "out.pt").exists()
