"""EndoFM (Wang et al., MICCAI 2023): a TimeSformer ViT-B/16 with divided space-time attention.

ColonSLAM's paper uses it on single frames: T = 1, 224x224, descriptor = the CLS token after the
final LayerNorm (768-d). With one frame the temporal attention has a single token to attend to,
but its branch (norm, value/output projections, ``temporal_fc``) still runs, as in the original.

Parameter names match the public checkpoint (github.com/med-air/Endo-FM, "Pre-trained Weights"):
a ``torch.save`` dict whose ``teacher`` entry holds the backbone under a ``backbone.`` prefix, next
to DINO-style projection-head keys (``head.*``) that are not part of the backbone.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from colonslam.errors import WeightsError

ENDOFM_SOURCE = ("https://github.com/med-air/Endo-FM (README, 'Pre-trained Weights': the Google Drive file "
                 "endo_fm.pth)")
IGNORED_PREFIXES = ("head.",)  # projection / classifier heads trained for pre-training, not the backbone


@dataclass(frozen=True)
class ViTConfig:
    image_size: int = 224
    patch_size: int = 16
    dim: int = 768
    depth: int = 12
    heads: int = 12
    mlp_ratio: float = 4.0
    num_frames: int = 8  # length of the checkpoint's time embedding; single frames use its first entry
    tail_blocks: int = 2  # blocks run (and fine-tuned) after the cached trunk

    @property
    def num_patches(self) -> int:
        return (self.image_size // self.patch_size) ** 2


class Attention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, c))


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class DividedBlock(nn.Module):
    """Temporal attention across frames at each patch, then spatial attention within each frame.

    Tokens are laid out CLS first, then patch-major / frame-minor, as in TimeSformer.
    """

    def __init__(self, dim: int, heads: int, mlp_ratio: float):
        super().__init__()
        self.temporal_norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.temporal_attn = Attention(dim, heads)
        self.temporal_fc = nn.Linear(dim, dim)
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x: torch.Tensor, frames: int) -> torch.Tensor:
        b, _, c = x.shape
        cls, patches = x[:, :1], x[:, 1:]
        n = patches.shape[1] // frames
        per_patch = patches.reshape(b * n, frames, c)
        temporal = self.temporal_attn(self.temporal_norm1(per_patch)).reshape(b, n * frames, c)
        patches = patches + self.temporal_fc(temporal)

        per_frame = patches.reshape(b, n, frames, c).transpose(1, 2).reshape(b * frames, n, c)
        cls_per_frame = cls.repeat_interleave(frames, dim=0)
        spatial = self.attn(self.norm1(torch.cat([cls_per_frame, per_frame], dim=1)))
        cls_update = spatial[:, 0].reshape(b, frames, c).mean(dim=1, keepdim=True)
        patch_update = spatial[:, 1:].reshape(b, frames, n, c).transpose(1, 2).reshape(b, n * frames, c)

        x = torch.cat([cls, patches], dim=1) + torch.cat([cls_update, patch_update], dim=1)
        return x + self.mlp(self.norm2(x))


class PatchEmbed(nn.Module):
    def __init__(self, patch_size: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class TimeSformer(nn.Module):
    """Backbone only. ``trunk`` takes (B, 3, H, W) single frames or (B, 3, T, H, W) clips."""

    def __init__(self, config: ViTConfig = ViTConfig()):
        super().__init__()
        self.config = config
        self.patch_embed = PatchEmbed(config.patch_size, config.dim)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, config.dim))
        self.pos_embed = nn.Parameter(torch.zeros(1, config.num_patches + 1, config.dim))
        self.time_embed = nn.Parameter(torch.zeros(1, config.num_frames, config.dim))
        self.blocks = nn.ModuleList(DividedBlock(config.dim, config.heads, config.mlp_ratio)
                                    for _ in range(config.depth))
        self.norm = nn.LayerNorm(config.dim, eps=1e-6)
        if not 0 <= config.tail_blocks <= config.depth:
            raise ValueError(f"tail_blocks must be in 0..{config.depth}")
        self.split = config.depth - config.tail_blocks
        self.out_channels = config.dim
        for p in (self.cls_token, self.pos_embed, self.time_embed):
            nn.init.trunc_normal_(p, std=0.02)

    def embed(self, video: torch.Tensor) -> tuple[torch.Tensor, int]:
        if video.ndim == 4:
            video = video[:, :, None]
        b, _, t, h, w = video.shape
        patches = self.patch_embed(video.transpose(1, 2).reshape(b * t, 3, h, w))  # (B*T, N, C)
        grid = (h // self.config.patch_size, w // self.config.patch_size)
        pos = self.pos_embed[:, 1:]
        side = int(round(pos.shape[1] ** 0.5))
        if grid != (side, side):
            pos = F.interpolate(pos.transpose(1, 2).reshape(1, -1, side, side), size=grid, mode="nearest")
            pos = pos.flatten(2).transpose(1, 2)
        patches = patches + pos
        n, c = patches.shape[1], patches.shape[2]
        index = (torch.arange(t) * self.time_embed.shape[1] // t).clamp(max=self.time_embed.shape[1] - 1)
        patches = patches.reshape(b, t, n, c) + self.time_embed[0, index][None, :, None]
        patches = patches.transpose(1, 2).reshape(b, n * t, c)
        cls = (self.cls_token + self.pos_embed[:, :1]).expand(b, -1, -1)
        return torch.cat([cls, patches], dim=1), t

    def trunk(self, video: torch.Tensor) -> torch.Tensor:
        x, frames = self.embed(video)
        for block in self.blocks[:self.split]:
            x = block(x, frames)
        return x

    def tail(self, x: torch.Tensor, frames: int = 1) -> torch.Tensor:
        """(B, tokens, C) -> (B, C): the CLS token after the last blocks and the final LayerNorm."""
        for block in self.blocks[self.split:]:
            x = block(x, frames)
        return self.norm(x)[:, 0]

    def tail_modules(self) -> list[nn.Module]:
        return list(self.blocks[self.split:]) + [self.norm]

    def tail_prefixes(self) -> tuple[str, ...]:
        return tuple(f"blocks.{i}." for i in range(self.split, self.config.depth)) + ("norm.",)

    def forward(self, video: torch.Tensor) -> torch.Tensor:
        frames = 1 if video.ndim == 4 else video.shape[2]
        return self.tail(self.trunk(video), frames)


def read_endofm_state(path: str | Path) -> dict[str, torch.Tensor]:
    """The backbone state dict of an Endo-FM checkpoint, with the official prefixes removed.

    Accepts the released file (``{"teacher": {"backbone.<name>": ...}, ...}``, possibly saved with
    an argparse Namespace of training arguments), a bare ``teacher`` dict, or a bare backbone.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(path, f"EndoFM checkpoint not found; download it from {ENDOFM_SOURCE}")
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise WeightsError(path, f"cannot read as an EndoFM checkpoint ({exc.__class__.__name__}: "
                                 f"{str(exc).splitlines()[0][:160]})") from None
    if not isinstance(checkpoint, dict):
        raise WeightsError(path, "not an EndoFM checkpoint (expected a dict of tensors)")
    state = checkpoint.get("teacher", checkpoint)
    if not isinstance(state, dict):
        raise WeightsError(path, "the 'teacher' entry is not a state dict")
    state = {k.removeprefix("module."): v for k, v in state.items() if isinstance(v, torch.Tensor)}
    if any(k.startswith("backbone.") for k in state):
        state = {k.removeprefix("backbone."): v for k, v in state.items() if k.startswith("backbone.")}
    return {k: v for k, v in state.items() if not k.startswith(IGNORED_PREFIXES)}


def load_endofm(path: str | Path, tail_blocks: int = 2, heads: int | None = None) -> TimeSformer:
    """Build the TimeSformer and load an Endo-FM checkpoint: every backbone key must match.

    The architecture is read from the tensors' shapes; the head count is not stored, so it is
    ``dim // 64`` (12 for ViT-B) unless given.
    """
    state = read_endofm_state(path)
    if "time_embed" not in state or "pos_embed" not in state:
        raise WeightsError(path, "no TimeSformer backbone inside (missing time_embed / pos_embed)")
    dim = state["pos_embed"].shape[-1]
    depth = 1 + max((int(k.split(".")[1]) for k in state if k.startswith("blocks.")), default=-1)
    patch = state["patch_embed.proj.weight"].shape[-1] if "patch_embed.proj.weight" in state else 16
    side = int(round((state["pos_embed"].shape[1] - 1) ** 0.5))
    heads = heads or max(1, dim // 64)
    config = ViTConfig(image_size=side * patch, patch_size=patch, dim=dim, depth=depth, heads=heads,
                       num_frames=state["time_embed"].shape[1], tail_blocks=min(tail_blocks, depth))
    model = TimeSformer(config)
    expected = model.state_dict()
    wrong = [k for k, v in state.items() if k in expected and expected[k].shape != v.shape]
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if wrong or missing or unexpected:
        parts = [f"{label}: {', '.join(keys[:3])}{' ...' if len(keys) > 3 else ''}"
                 for label, keys in (("shape mismatch", wrong), ("missing", missing), ("unexpected", unexpected))
                 if keys]
        raise WeightsError(path, "not an Endo-FM TimeSformer checkpoint (" + "; ".join(parts) + ")")
    model.load_state_dict(state, strict=True)
    return model.eval()
