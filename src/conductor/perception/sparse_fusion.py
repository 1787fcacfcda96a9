"""Edge fusion on the cells the messages carry (the edge's default).

The same function as ``WorldFusion``'s dense streaming fusion (decompress every
map, warp it whole, attend over the whole grid), computed where it can differ from
zero: a message carries at most ``CodecConfig.max_cells`` (768 of 10,000) cells, and
the dense path multiplies everything else by a zero mask.

Per agent:

1. the decompressor (two 1×1 convolutions) runs as two matrix products on the carried
   cells' features only;
2. the bilinear taps of the dense warp (``affine_grid`` + ``grid_sample``, zeros
   outside) are computed at the RSU cells a carried cell can reach (the 3 × 3 cells
   around each carried centre moved into the RSU grid); the warped mask
   (> 0.5: valid) from them, and the PSM and features at the valid cells only,
   gathered from the carried rows;
4. the online-softmax attention updates its running maximum, denominator and
   weighted sum at those cells only (elsewhere an agent without data changes
   nothing: its weight is exp(−inf) = 0).

The cost per agent follows the carried cells, not the grid; equality with the dense
path (to float rounding) is a test. Measured: ``docs/benchmarks.md``.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from conductor.perception.codec import Decoded
from conductor.perception.fusion import PSM_FLOOR


def _linear_of(conv: nn.Module) -> tuple[torch.Tensor, torch.Tensor]:
    """(in, out) weight and (out,) bias of a 1×1 convolution, for ``x @ w + b``."""
    assert isinstance(conv, nn.Conv2d) and conv.kernel_size == (1, 1)
    weight = conv.weight.detach()[:, :, 0, 0].t().contiguous()
    bias = (
        conv.bias.detach()
        if conv.bias is not None
        else torch.zeros(conv.out_channels, dtype=weight.dtype)
    )
    return weight, bias


_Layer = tuple[np.ndarray, np.ndarray] | None  # (weight, bias) of a 1×1 conv; None: ReLU


def _linear_layers(decompressor: nn.Module) -> list[_Layer]:
    """The decompressor's 1×1 conv / ReLU stack, as matrix-product layers."""
    layers: list[_Layer] = []
    stack = decompressor.net
    assert isinstance(stack, nn.Sequential)
    for layer in stack:
        if isinstance(layer, nn.Conv2d) and layer.kernel_size == (1, 1):
            weight = layer.weight.detach()[:, :, 0, 0].t().contiguous().numpy()
            bias = (
                layer.bias.detach().numpy()
                if layer.bias is not None
                else np.zeros(layer.out_channels, np.float32)
            )
            layers.append((weight, bias))
        elif isinstance(layer, nn.ReLU):
            layers.append(None)
        else:
            raise TypeError(f"sparse decompression has no rule for {type(layer).__name__}")
    return layers


def _apply(layers: list[_Layer], x: np.ndarray) -> np.ndarray:
    for layer in layers:
        x = np.maximum(x, 0.0) if layer is None else x @ layer[0] + layer[1]
    return x


def decompress_cells(decompressor: nn.Module, values: np.ndarray) -> np.ndarray:
    """(n, c) carried features -> (n, C): what the decompressor makes of those cells."""
    return _apply(_linear_layers(decompressor), values)


def sampling_taps(
    theta: np.ndarray, h: int, w: int, at: np.ndarray, sampling: str = "bilinear"
) -> tuple[np.ndarray, np.ndarray]:
    """The bilinear taps of ``affine_grid`` + ``grid_sample`` (align_corners False,
    zeros outside) at the flat output cells ``at`` of an (h, w) grid: (n, 4) flat
    source indices (``h·w`` where a tap falls outside) and (n, 4) float32 weights.
    ``sampling="nearest"``: the same taps, all the weight on the nearest one (the
    source cell the sample point lies in, as ``grid_sample``'s nearest mode)."""
    t = theta.astype(np.float32)
    row, col = np.divmod(at, w)
    gx = (2.0 * col.astype(np.float32) + 1.0) / np.float32(w) - 1.0
    gy = (2.0 * row.astype(np.float32) + 1.0) / np.float32(h) - 1.0
    ix = ((t[0, 0] * gx + t[0, 1] * gy + t[0, 2] + 1.0) * w - 1.0) / 2.0
    iy = ((t[1, 0] * gx + t[1, 1] * gy + t[1, 2] + 1.0) * h - 1.0) / 2.0
    x0, y0 = np.floor(ix), np.floor(iy)
    fx, fy = ix - x0, iy - y0
    x0i, y0i = x0.astype(np.int64), y0.astype(np.int64)
    taps = np.empty((len(at), 4), np.int64)
    weights = np.empty((len(at), 4), np.float32)
    k = 0
    for dy, wy in ((0, 1.0 - fy), (1, fy)):
        for dx, wx in ((0, 1.0 - fx), (1, fx)):
            x, y = x0i + dx, y0i + dy
            inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
            taps[:, k] = np.where(inside, y * w + x, h * w)
            weights[:, k] = wx * wy
            k += 1
    if sampling == "nearest":
        # the tap at the rounded sample point: x0 + (fx >= 0.5), y0 + (fy >= 0.5)
        nearest = 2 * (fy >= 0.5) + (fx >= 0.5)
        weights = np.zeros_like(weights)
        weights[np.arange(len(at)), nearest] = 1.0
    return taps, weights


_DY, _DX = (a.reshape(1, 9) for a in np.mgrid[-1:2, -1:2])


def reachable_cells(theta: np.ndarray, h: int, w: int, cells: np.ndarray) -> np.ndarray:
    """The output cells whose bilinear taps can include one of the source ``cells``
    (sorted flat indices): each source centre moved into the output grid, with the
    3 × 3 cells around it (a tap is within one cell per axis of its sample, so within
    √2 < 1.5 cells of the sample point: never two cells from the centre's cell)."""
    if cells.size == 0:
        return cells.astype(np.int64)
    t = theta.astype(np.float64)
    row, col = np.divmod(cells, w)
    sx = (2.0 * col + 1.0) / w - 1.0 - t[0, 2]
    sy = (2.0 * row + 1.0) / h - 1.0 - t[1, 2]
    (a, b), (c, d) = t[:, :2]
    det = a * d - b * c
    qx = (d * sx - b * sy) / det  # the inverse of the 2 × 2 part: normalized output coords
    qy = (a * sy - c * sx) / det
    cx = np.rint(((qx + 1.0) * w - 1.0) / 2.0).astype(np.int64)[:, None] + _DX
    cy = np.rint(((qy + 1.0) * h - 1.0) / 2.0).astype(np.int64)[:, None] + _DY
    inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
    mark = np.zeros(h * w, dtype=bool)
    mark[(cy * w + cx)[inside]] = True
    return np.flatnonzero(mark)


def warped_rows(
    layers: list[_Layer], decoded: Decoded, theta: np.ndarray, sampling: str = "bilinear"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One agent's message on the RSU grid, at the cells where its warped mask is
    valid: (n,) flat RSU cells, (n, C) decompressed and bilinearly sampled features,
    (n,) sampled PSM (clamped to the codec's quantum)."""
    _, h, w = decoded.shape
    hw = h * w
    cells = decoded.cells
    feats = _apply(layers, decoded.values)  # (n, C)
    near = reachable_cells(theta, h, w, cells)
    taps, weights = sampling_taps(theta, h, w, near, sampling)
    mask = np.zeros(hw + 1, np.float32)
    mask[cells] = 1.0
    valid = (mask[taps] * weights).sum(axis=1) > 0.5
    at, taps, weights = near[valid], taps[valid], weights[valid]
    conf = np.append(decoded.confidence.reshape(-1), np.float32(0.0))
    psm = np.clip((conf[taps] * weights).sum(axis=1), PSM_FLOOR, 1.0 - PSM_FLOOR)
    row = np.full(hw + 1, len(cells), np.int64)
    row[cells] = np.arange(len(cells))
    padded = np.concatenate([feats, np.zeros((1, feats.shape[1]), np.float32)])
    sampled = np.einsum("nkc,nk->nc", padded[row[taps]], weights)  # (n, C)
    return at, sampled, psm


class SparseFusion:
    """Confidence-aware attention over agents, fed one decoded message at a time
    (the RSU first: its map is the query). ``result()`` gives the (C, H, W) map.

    State is kept cell-major ((H·W, C) rows), so each agent's update reads and
    writes whole rows at its valid cells."""

    def __init__(
        self, decompressor: nn.Module, confidence_weight: torch.Tensor, sampling: str = "bilinear"
    ) -> None:
        self.layers = _linear_layers(decompressor)
        self.sampling = sampling
        self.beta = float(confidence_weight.detach())
        self.query: np.ndarray | None = None  # (H*W, C)
        self._max = self._den = self._acc = np.empty(0, np.float32)
        self._shape: tuple[int, int] = (0, 0)
        self._first = True

    def add(self, decoded: Decoded, theta: np.ndarray) -> None:
        """One agent: its decoded message and its (2, 3) RSU-grid -> agent-grid warp."""
        _, h, w = decoded.shape
        at, sampled, psm = warped_rows(self.layers, decoded, theta, self.sampling)
        if self.query is None:
            self._start(sampled.shape[1], h, w)
        assert self.query is not None
        first, self._first = self._first, False  # the first agent's map is the query
        if at.size == 0:
            return
        if first:
            self.query[at] = sampled
        scores = np.einsum("nc,nc->n", sampled, self.query[at]) / np.float32(
            np.sqrt(sampled.shape[1])
        )
        scores += np.float32(self.beta) * np.log(psm / (1.0 - psm))
        old = self._max[at]
        new = np.maximum(old, scores)
        keep = np.exp(old - new)  # old = -inf -> 0
        e = np.exp(scores - new)
        self._den[at] = self._den[at] * keep + e
        self._acc[at] = self._acc[at] * keep[:, None] + e[:, None] * sampled
        self._max[at] = new

    def _start(self, c: int, h: int, w: int) -> None:
        self._shape = (h, w)
        self.query = np.zeros((h * w, c), np.float32)
        self._max = np.full(h * w, -np.inf, np.float32)
        self._den = np.zeros(h * w, np.float32)
        self._acc = np.zeros((h * w, c), np.float32)

    def result(self) -> torch.Tensor:
        """(C, H, W), contiguous (the heads' convolutions run 2-3× slower on a
        channels-last view of the cell-major state)."""
        if self.query is None:
            raise ValueError("SparseFusion.result() before any agent was added")
        seen = self._den > 0
        out = self.query.copy()
        out[seen] = self._acc[seen] / self._den[seen, None]
        return torch.from_numpy(out).t().contiguous().reshape(-1, *self._shape)
