"""The localization network L (backbone + MLP head) and the cosine retrieval baseline, as PlaceScorers.

The head sees the signed difference g = d_query - d_map through a 5-layer MLP
(D -> 512 -> 256 -> 128 -> 64 -> 2, ReLU) and a softmax; sim = P(same place). It is not symmetric,
by design: the map side is always the second argument. Scoring one query against a whole map is
one batched call: the first layer is linear, so W(q - r) = Wq - Wr is computed once per
descriptor, never once per pair.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from collections.abc import Sequence as Seq

import numpy as np
import torch
from torch import nn

from colonslam.features.descriptors import DescriptorExtractor
from colonslam.io.model import Keyframe

HIDDEN = (512, 256, 128, 64)
PAIR_BLOCK = 1 << 15  # (query, map) pairs per chunk of the batched head: bounds memory to ~64 MB


class PlaceMLP(nn.Module):
    def __init__(self, dims: tuple[int, ...] = (1280, *HIDDEN, 2)):
        super().__init__()
        if len(dims) < 2 or dims[-1] != 2:
            raise ValueError("dims must end with 2 logits")
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))
        # Unit descriptors have entries ~1/sqrt(D): scaling g by sqrt(D) makes them O(1), so the
        # freshly initialised layers pass a signal instead of a constant (a fixed reparametrisation).
        self.scale = float(dims[0]) ** 0.5
        self.run_blocks = True  # inference runs a folded ensemble's block-diagonal layers block by block
        self._blocks: list[tuple[torch.Tensor, torch.Tensor]] | None = None
        self._stamp: tuple | None = None  # which weights the block copy was taken from

    def train(self, mode: bool = True) -> PlaceMLP:
        if mode:
            self._blocks, self._stamp = None, None  # the weights will change: a block copy would be stale
        return super().train(mode)

    def freeze_blocks(self) -> int:
        """Take the copy that runs block-diagonal hidden layers (a folded ensemble's) as their blocks.

        The logits are the same; the multiply-adds of those layers drop by the number of blocks (a
        dense 1536 x 768 layer of three heads costs nine heads' worth, its blocks three). Returns the
        number of blocks used (1: a plain head, nothing changes). Inference takes the copy by itself
        and takes it again after any change to the weights (``_inference_blocks``).
        """
        groups = block_groups(self)
        self._blocks = None
        if groups > 1:
            self._blocks = [(diagonal_blocks(layer.weight.detach(), groups), layer.bias.detach().reshape(groups, 1, -1))
                            for layer in self.layers[1:-1]]
        self._stamp = self._weights_stamp()
        return groups

    def _weights_stamp(self) -> tuple:
        # storage and in-place version of every weight: moved, cast, loaded or stepped weights all change it
        return tuple((p.data_ptr(), p._version) for p in self.parameters())

    def _inference_blocks(self) -> list[tuple[torch.Tensor, torch.Tensor]] | None:
        """The block copy when scoring without gradients, current with the weights; None otherwise."""
        if self.training or torch.is_grad_enabled() or not self.run_blocks:
            return None
        if self._stamp != self._weights_stamp():
            self.freeze_blocks()
        return self._blocks

    def forward(self, g: torch.Tensor) -> torch.Tensor:
        """Logits (..., 2) [different, same] for differences g (..., D)."""
        g = g * self.scale
        for layer in self.layers[:-1]:
            g = torch.relu(layer(g))
        return self.layers[-1](g)

    def pair_logits(self, query: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """(Q, R, 2) logits for every (query, reference) difference, without forming (Q, R, D)."""
        first, rest = self.layers[0], self.layers[1:]
        a = (query * self.scale) @ first.weight.T + first.bias
        b = (reference * self.scale) @ first.weight.T
        x = torch.relu(a[:, None, :] - b[None, :, :])
        blocks = self._inference_blocks()
        if blocks is not None:
            return rest[-1](grouped_hidden(x, blocks))
        for layer in rest[:-1]:
            x = torch.relu(layer(x))
        return rest[-1](x)

    @torch.no_grad()
    def same_probability(self, query: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """(Q, R) P(same place); chunked over the references so memory stays bounded."""
        q, r = query.shape[0], reference.shape[0]
        out = query.new_empty(q, r)
        step = max(1, PAIR_BLOCK // max(q, 1))
        for start in range(0, r, step):
            logits = self.pair_logits(query, reference[start:start + step])
            out[:, start:start + step] = torch.softmax(logits, dim=-1)[..., 1]
        return out


def diagonal_blocks(weight: torch.Tensor, groups: int) -> torch.Tensor:
    """(groups, out / groups, in / groups): the diagonal blocks of a block-diagonal weight."""
    rows, cols = weight.shape[0] // groups, weight.shape[1] // groups
    return torch.stack([weight[i * rows:(i + 1) * rows, i * cols:(i + 1) * cols] for i in range(groups)])


def block_groups(head: PlaceMLP, most: int = 16) -> int:
    """The most equal diagonal blocks every hidden layer after the first splits into exactly (zeros
    elsewhere), 1 when there are none: the members of a folded ensemble of equal heads."""
    hidden = [layer.weight.detach() for layer in head.layers[1:-1]]
    if not hidden:
        return 1
    for groups in range(most, 1, -1):
        if any(w.shape[0] % groups or w.shape[1] % groups for w in hidden):
            continue
        if all(torch.count_nonzero(w) == torch.count_nonzero(diagonal_blocks(w, groups)) for w in hidden):
            return groups
    return 1


def grouped_hidden(x: torch.Tensor, blocks: list[tuple[torch.Tensor, torch.Tensor]]) -> torch.Tensor:
    """The hidden layers (ReLU after each) on (..., H) activations, block by block."""
    lead = x.shape[:-1]
    groups = blocks[0][0].shape[0]
    x = x.reshape(-1, groups, x.shape[-1] // groups).transpose(0, 1)  # (groups, N, H / groups)
    for weight, bias in blocks:
        x = torch.relu(torch.baddbmm(bias, x, weight.transpose(1, 2)))
    return x.transpose(0, 1).reshape(*lead, -1)


def head_dims(head: PlaceMLP) -> tuple[int, ...]:
    return (head.layers[0].in_features, *(layer.out_features for layer in head.layers))


def update_digest(h, state: Mapping[str, torch.Tensor]) -> None:
    """Feed a state dict (names, dtypes, bytes) to ``h``: the weights' identity, whatever file they came from."""
    for name in sorted(state):
        tensor = state[name]
        h.update(name.encode() + str(tensor.dtype).encode() + tensor.contiguous().view(-1).view(torch.uint8).numpy()
                 .tobytes())


def _as_tensor(x: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


class NetworkScorer:
    """L as the SLAM loop uses it: ``describe`` keyframes once, ``similarity`` many times."""

    name = "network"

    def __init__(self, extractor: DescriptorExtractor, head: PlaceMLP, threshold: float):
        self.extractor = extractor
        self.device = getattr(extractor, "device", torch.device("cpu"))
        self.head = head.to(self.device).eval()
        self.threshold = float(threshold)
        self.loop_thresholds: dict[str, float] = {}  # per loop mode calibrated apart (the checkpoint's "full")
        h = hashlib.blake2b(digest_size=8)
        update_digest(h, self.head.state_dict())
        self.identity = f"{getattr(extractor, 'key', None)}+head:{h.hexdigest()}"  # descriptors and head: what the scores depend on

    def describe(self, keyframes: Seq[Keyframe]) -> np.ndarray:
        return self.extractor.describe(keyframes)

    def similarity(self, query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        query, reference = np.atleast_2d(query), np.atleast_2d(reference)
        if len(query) == 0 or len(reference) == 0:
            return np.zeros((len(query), len(reference)), np.float32)
        return self.head.same_probability(_as_tensor(query).to(self.device),
                                          _as_tensor(reference).to(self.device)).cpu().numpy()


def cosine_similarity(query: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Cosine of L2-normalised descriptors, clipped to [0, 1] (anti-correlated is simply 'different')."""
    query, reference = np.atleast_2d(query), np.atleast_2d(reference)
    return np.clip(query.astype(np.float32) @ reference.astype(np.float32).T, 0.0, 1.0)


class CosineScorer:
    """The retrieval baseline: cosine of backbone descriptors, no MLP (symmetric)."""

    name = "retrieval"

    def __init__(self, extractor: DescriptorExtractor, threshold: float):
        self.extractor = extractor
        self.device = getattr(extractor, "device", torch.device("cpu"))
        self.threshold = float(threshold)
        self.identity = getattr(extractor, "key", None)

    def describe(self, keyframes: Seq[Keyframe]) -> np.ndarray:
        return self.extractor.describe(keyframes)

    def similarity(self, query: np.ndarray, reference: np.ndarray) -> np.ndarray:
        return cosine_similarity(query, reference)
