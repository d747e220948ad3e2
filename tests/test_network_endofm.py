"""EndoFM backbone: official parameter names and shapes, the released checkpoint format, single frames."""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch

from colonslam.errors import WeightsError
from colonslam.features.backbones import BackboneConfig, build_backbone
from colonslam.features.descriptors import DescriptorExtractor
from colonslam.features.endofm import TimeSformer, ViTConfig, load_endofm

TINY = ViTConfig(image_size=32, patch_size=16, dim=128, depth=3, heads=2, num_frames=4, tail_blocks=2)


def official_backbone_shapes(depth=12, dim=768, patches=196, frames=8, patch=16) -> dict[str, tuple]:
    """Names and shapes of the backbone tensors in Endo-FM's released checkpoint (TimeSformer ViT-B/16)."""
    shapes = {"cls_token": (1, 1, dim), "pos_embed": (1, patches + 1, dim), "time_embed": (1, frames, dim),
              "patch_embed.proj.weight": (dim, 3, patch, patch), "patch_embed.proj.bias": (dim,),
              "norm.weight": (dim,), "norm.bias": (dim,)}
    for i in range(depth):
        b = f"blocks.{i}."
        for norm in ("norm1", "norm2", "temporal_norm1"):
            shapes[b + norm + ".weight"] = shapes[b + norm + ".bias"] = (dim,)
        for attn in ("attn", "temporal_attn"):
            shapes[b + attn + ".qkv.weight"] = (3 * dim, dim)
            shapes[b + attn + ".qkv.bias"] = (3 * dim,)
            shapes[b + attn + ".proj.weight"] = (dim, dim)
            shapes[b + attn + ".proj.bias"] = (dim,)
        shapes[b + "temporal_fc.weight"] = (dim, dim)
        shapes[b + "temporal_fc.bias"] = (dim,)
        shapes[b + "mlp.fc1.weight"] = (4 * dim, dim)
        shapes[b + "mlp.fc1.bias"] = (4 * dim,)
        shapes[b + "mlp.fc2.weight"] = (dim, 4 * dim)
        shapes[b + "mlp.fc2.bias"] = (dim,)
    return shapes


def released_format(backbone_state: dict) -> dict:
    """What Endo-FM's pre-training saves: teacher and student (DINO wrapper), head keys, epoch, args."""
    teacher = {f"backbone.{k}": v.clone() for k, v in backbone_state.items()}
    teacher["head.mlp.0.weight"] = torch.randn(16, 128)
    teacher["head.last_layer.weight_g"] = torch.randn(1, 16)
    student = {f"module.{k}": v.clone() for k, v in teacher.items()}
    return {"teacher": teacher, "student": student, "epoch": 30,
            "args": argparse.Namespace(arch="vit_base", lr=5e-4, output_dir="checkpoints/x")}


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    source = TimeSformer(TINY).eval()
    for p in source.parameters():
        torch.nn.init.normal_(p, std=0.05)
    path = tmp_path_factory.mktemp("endofm") / "endo_fm.pth"
    torch.save(released_format(source.state_dict()), path)
    return path, source


def test_full_architecture_has_the_official_names_and_shapes():
    with torch.device("meta"):
        model = TimeSformer(ViTConfig())
    ours = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert ours == official_backbone_shapes()
    assert model.split == 10 and model.tail_prefixes()[:2] == ("blocks.10.", "blocks.11.")


def test_loader_reads_the_released_format(tiny_checkpoint):
    path, source = tiny_checkpoint
    model = load_endofm(path, tail_blocks=2, heads=TINY.heads)
    assert model.config.num_frames == 4 and model.config.dim == 128 and model.config.depth == 3
    x = torch.randn(2, 3, 32, 32)
    with torch.no_grad():
        out = model(x)
        assert torch.equal(out, source(x))
        split = model.tail(model.trunk(x))  # trunk + tail is the whole network
        tokens = model.trunk(x)
        for block in model.blocks[model.split:]:
            tokens = block(tokens, 1)
        cls = torch.nn.functional.layer_norm(tokens[:, 0], (128,), model.norm.weight, model.norm.bias, 1e-6)
    assert out.shape == (2, 128) and torch.allclose(split, out)
    assert torch.allclose(out, cls, atol=1e-6)  # the CLS token after the final LayerNorm


def test_loader_rejects_foreign_or_incomplete_checkpoints(tiny_checkpoint, tmp_path):
    path, source = tiny_checkpoint
    with pytest.raises(WeightsError, match="med-air/Endo-FM"):
        load_endofm(tmp_path / "missing.pth")
    state = {k: v for k, v in source.state_dict().items() if k != "blocks.1.temporal_fc.weight"}
    torch.save({"teacher": {f"backbone.{k}": v for k, v in state.items()}}, tmp_path / "missing_key.pth")
    with pytest.raises(WeightsError, match="missing: blocks.1.temporal_fc.weight"):
        load_endofm(tmp_path / "missing_key.pth")
    state = dict(source.state_dict(), **{"blocks.0.extra.weight": torch.zeros(1)})
    torch.save({"teacher": {f"backbone.{k}": v for k, v in state.items()}}, tmp_path / "extra.pth")
    with pytest.raises(WeightsError, match="unexpected: blocks.0.extra.weight"):
        load_endofm(tmp_path / "extra.pth")
    torch.save({"model": [1, 2]}, tmp_path / "other.pth")
    with pytest.raises(WeightsError, match="no TimeSformer backbone"):
        load_endofm(tmp_path / "other.pth")


def test_single_frame_runs_the_temporal_branch_and_matches_a_static_clip(tiny_checkpoint):
    path, _ = tiny_checkpoint
    model = load_endofm(path, heads=TINY.heads)
    x = torch.randn(1, 3, 32, 32)
    with torch.no_grad():
        single = model(x)
        model.blocks[0].temporal_fc.weight.add_(0.2 * torch.randn(128, 128))  # T = 1 still goes through it
        assert not torch.allclose(model(x), single)
        for block in model.blocks:
            block.temporal_fc.weight.zero_()
            block.temporal_fc.bias.zero_()
        model.time_embed.copy_(model.time_embed[:, :1].expand_as(model.time_embed))
        single = model(x)
        clip = model(x[:, :, None].expand(1, 3, 3, 32, 32))  # three identical frames
    assert torch.allclose(clip, single, atol=1e-5)


def test_endofm_backbone_gives_normalised_cls_descriptors(tiny_checkpoint):
    path, _ = tiny_checkpoint
    backbone = build_backbone(BackboneConfig(name="endofm", input_size=32, endofm_weights=str(path)))
    assert backbone.dim == 128 and backbone.weights_id.startswith("endofm:")
    assert {k.split(".")[0] + "." + k.split(".")[1] for k in backbone.tail_state() if k.startswith("blocks")} == \
        {"blocks.1", "blocks.2"}
    images = [np.random.default_rng(i).integers(50, 200, (60, 70, 3), dtype=np.uint8) for i in range(3)]
    d = DescriptorExtractor(backbone, "test").describe_images(images)
    assert d.shape == (3, 128) and np.allclose(np.linalg.norm(d, axis=1), 1, atol=1e-5)
