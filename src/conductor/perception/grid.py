"""The BEV grid shared by every agent's encoder and by the RSU-frame fusion canvas.

Agents pillarize in their *ground-aligned* frame: the LiDAR frame moved down to the
ground below the sensor (z = height above ground), so an RSU on a 5 m pole and a
CAV roof sensor see the same z for the same object. Cell (row, col) covers
x in [-h + col·v, -h + (col+1)·v), y likewise with row, v the cell size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from conductor.core.errors import ConfigError


@dataclass(frozen=True)
class BevGrid:
    """Square pillar grid centred on the agent (metres)."""

    half_extent: float = 64.0
    voxel: float = 0.64
    z_min: float = -0.5  # above ground
    z_max: float = 4.5
    max_points: int = 32
    stride: int = 2  # backbone output stride

    def __post_init__(self) -> None:
        n = 2 * self.half_extent / self.voxel
        if abs(n - round(n)) > 1e-6 or round(n) % (4 * self.stride):
            raise ConfigError("2*half_extent/voxel must be an integer multiple of 4*stride")
        if self.z_max <= self.z_min or self.max_points < 1:
            raise ConfigError("invalid z range or max_points")

    @property
    def size(self) -> int:
        """Pillar cells per side."""
        return int(round(2 * self.half_extent / self.voxel))

    @property
    def out_size(self) -> int:
        """Feature-map cells per side."""
        return self.size // self.stride

    @property
    def out_cell(self) -> float:
        """Feature-map cell size, metres."""
        return self.voxel * self.stride

    def out_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) x and y of the feature-map cell centres."""
        c = -self.half_extent + (np.arange(self.out_size) + 0.5) * self.out_cell
        xs, ys = np.meshgrid(c, c)
        return xs, ys


def ground_aligned(pose: np.ndarray) -> np.ndarray:
    """The pose of an agent's ground-aligned frame (same x/y axes, z at the ground)."""
    out = pose.copy()
    out[2, 3] = 0.0
    return out
