"""Torch modules: pillar feature net, BEV backbone, detection heads, channel codec nets.

Sized to train on 2 CPU cores (about 0.9 M parameters in all). The same heads run
on each agent's own features (its PSM, and its detections for late fusion) and on
the fused RSU-frame features (the edge's detections), as in Where2comm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import nn

from conductor.perception.pillars import N_FEATURES, Pillars


@dataclass(frozen=True)
class NetConfig:
    """Widths of the networks."""

    pillar_channels: int = 32
    layer_filters: tuple[int, int, int] = (32, 64, 128)
    layer_blocks: tuple[int, int, int] = (2, 3, 3)
    up_channels: int = 64
    feature_channels: int = 64
    compressed_channels: int = 8
    anchors: int = 2
    classes: int = 3


def _bn(c: int) -> nn.BatchNorm2d:
    return nn.BatchNorm2d(c, eps=1e-3, momentum=0.01)


class PillarFeatureNet(nn.Module):
    """Linear + BN + ReLU per point, max over a pillar's points."""

    def __init__(self, out_channels: int) -> None:
        super().__init__()
        self.linear = nn.Linear(N_FEATURES, out_channels, bias=False)
        self.norm = nn.BatchNorm1d(out_channels, eps=1e-3, momentum=0.01)

    def forward(self, features: torch.Tensor, counts: torch.Tensor) -> torch.Tensor:
        """features (P, T, 10), counts (P,) -> (P, C).

        Without autograd only the valid points go through the layers and their maxima
        are reduced per pillar (the same values: a ReLU output is >= 0, so the 0 the
        reduction starts from is neutral, as the padding's 0 is in the masked max).
        Training keeps the masked max, whose gradient goes to one point per channel."""
        p, t, _ = features.shape
        valid = torch.arange(t, device=features.device)[None, :] < counts[:, None]
        if not torch.is_grad_enabled():
            x = torch.relu(self.norm(self.linear(features[valid])))  # (V, C), pillar-major
            owner = valid.nonzero()[:, 0]  # each valid point's pillar, in the same order
            out = x.new_zeros(p, x.shape[1])
            return out.scatter_reduce_(0, owner[:, None].expand_as(x), x, "amax")
        x = self.linear(features.reshape(p * t, -1))
        x = torch.relu(self.norm(x)).reshape(p, t, -1)
        x = x.masked_fill(~valid[..., None], 0.0)  # ReLU output >= 0, so 0 is neutral
        return x.max(dim=1).values


def scatter(pillar_features: torch.Tensor, cells: torch.Tensor, size: int) -> torch.Tensor:
    """(P, C) pillar features at flat cells -> (C, size, size) canvas."""
    c = pillar_features.shape[1]
    canvas = pillar_features.new_zeros(c, size * size)
    canvas[:, cells] = pillar_features.t()
    return canvas.reshape(c, size, size)


def scatter_batch(
    pillar_features: torch.Tensor,
    pillars: Sequence[Pillars],
    size: int,
    channels_last: bool = False,
) -> torch.Tensor:
    """(sum P_k, C) features of K agents' pillars, in order -> (K, C, size, size) canvases;
    ``channels_last``: the same values in channels-last memory (a strided NCHW view of
    (K, size, size, C)), which is what a channels-last backbone takes without a copy."""
    if not channels_last:
        canvases, start = [], 0
        for p in pillars:
            cells = torch.from_numpy(p.cells)
            canvases.append(scatter(pillar_features[start : start + len(p)], cells, size))
            start += len(p)
        return torch.stack(canvases)
    c = pillar_features.shape[1]
    canvas = pillar_features.new_zeros(len(pillars), size * size, c)
    start = 0
    for k, p in enumerate(pillars):
        canvas[k, torch.from_numpy(p.cells)] = pillar_features[start : start + len(p)]
        start += len(p)
    return canvas.reshape(len(pillars), size, size, c).permute(0, 3, 1, 2)


class BevBackbone(nn.Module):
    """Three strided conv stages, upsampled to stride 2 and concatenated."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        blocks = []
        c_in = cfg.pillar_channels
        for c_out, n in zip(cfg.layer_filters, cfg.layer_blocks, strict=True):
            layers: list[nn.Module] = [
                nn.Conv2d(c_in, c_out, 3, stride=2, padding=1, bias=False),
                _bn(c_out),
                nn.ReLU(),
            ]
            for _ in range(n):
                layers += [nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), _bn(c_out), nn.ReLU()]
            blocks.append(nn.Sequential(*layers))
            c_in = c_out
        self.blocks = nn.ModuleList(blocks)
        ups = []
        for i, c in enumerate(cfg.layer_filters):
            scale = 2**i  # stage i is at stride 2^(i+1); bring it to stride 2
            conv: nn.Module = (
                nn.Conv2d(c, cfg.up_channels, 1, bias=False)
                if scale == 1
                else nn.ConvTranspose2d(c, cfg.up_channels, scale, stride=scale, bias=False)
            )
            ups.append(nn.Sequential(conv, _bn(cfg.up_channels), nn.ReLU()))
        self.ups = nn.ModuleList(ups)
        self.out = nn.Sequential(
            nn.Conv2d(3 * cfg.up_channels, cfg.feature_channels, 3, padding=1, bias=False),
            _bn(cfg.feature_channels),
            nn.ReLU(),
        )

    def forward(self, canvas: torch.Tensor) -> torch.Tensor:
        """(B, C_pillar, S, S) -> (B, C_feat, S/2, S/2)."""
        outs = []
        x = canvas
        for block, up in zip(self.blocks, self.ups, strict=True):
            x = block(x)
            outs.append(up(x))
        return self.out(torch.cat(outs, dim=1))


class DetectionHeads(nn.Module):
    """1x1 heads per anchor: objectness (the PSM), 7 box residuals, 2 direction bins,
    and class logits."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        a = cfg.anchors
        self.anchors = a
        self.classes = cfg.classes
        self.cls = nn.Conv2d(cfg.feature_channels, a, 1)
        self.reg = nn.Conv2d(cfg.feature_channels, 7 * a, 1)
        self.dir = nn.Conv2d(cfg.feature_channels, 2 * a, 1)
        self.kind = nn.Conv2d(cfg.feature_channels, cfg.classes * a, 1)
        assert self.cls.bias is not None
        nn.init.constant_(self.cls.bias, -4.6)  # prior 0.01, as focal-loss detectors do

    def forward(self, features: torch.Tensor) -> dict[str, torch.Tensor]:
        """(B, C, H, W) -> cls (B, A, H, W), reg (B, A, 7, H, W), dir (B, A, 2, H, W),
        kind (B, A, classes, H, W)."""
        b, _, h, w = features.shape
        return {
            "cls": self.cls(features),
            "reg": self.reg(features).reshape(b, self.anchors, 7, h, w),
            "dir": self.dir(features).reshape(b, self.anchors, 2, h, w),
            "kind": self.kind(features).reshape(b, self.anchors, self.classes, h, w),
        }


class ChannelCompressor(nn.Module):
    """Contributor side: C -> c channels (1x1 conv), sent as fp16."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        self.net = nn.Conv2d(cfg.feature_channels, cfg.compressed_channels, 1)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)


class ChannelDecompressor(nn.Module):
    """Edge side: c -> C channels (two 1x1 convs; cheap, since it runs per contributor)."""

    def __init__(self, cfg: NetConfig) -> None:
        super().__init__()
        c, big = cfg.compressed_channels, cfg.feature_channels
        self.net = nn.Sequential(nn.Conv2d(c, big, 1), nn.ReLU(), nn.Conv2d(big, big, 1), nn.ReLU())

    def forward(self, compressed: torch.Tensor) -> torch.Tensor:
        return self.net(compressed)
