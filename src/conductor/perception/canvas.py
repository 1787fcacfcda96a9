"""The axes of the grid an agent rasterises its sweep in.

``"sensor"``: the sensor's own axes (each contributor's map is turned by its heading
relative to the RSU when the edge warps it). ``"locale"``: every agent first turns its
sweep by its *reported* yaw so its grid's axes are the locale frame's; the maps of
the RSU and every CAV then differ by a translation (plus the pose error), and the
feature channels that encode an object's heading mean the same thing in every map.

Why (decision ``docs/decisions/2026-12-17-locale-canvas.md``): a warp rotates a map's
cells but not what its channels say about orientation, so on junctions whose roads
are turned against the RSU's axes the fused heads read each CAV's heading in the
wrong frame (fused |yaw error| median 0.33 rad against the RSU alone's 0.09 on fresh
sweep junctions; 0.07 once the grids share the locale's axes, same weights).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from conductor.core.contracts import PointCloud
from conductor.core.errors import ConfigError
from conductor.core.geometry import pose_matrix, rot_z, yaw_of

CANVASES = ("sensor", "locale")


def check_canvas(canvas: str) -> str:
    if canvas not in CANVASES:
        raise ConfigError(f"canvas must be one of {CANVASES}, not {canvas!r}")
    return canvas


def turn_sensor(cloud: PointCloud, pose: np.ndarray, yaw: float) -> tuple[PointCloud, np.ndarray]:
    """The sweep as seen by the same sensor turned by ``yaw`` about its z axis.

    Points are rotated by ``yaw`` and the pose by ``-yaw``, so ``pose @ p`` (the
    locale-frame points) is unchanged.
    """
    xyz = (cloud.xyz.astype(np.float64) @ rot_z(yaw).T).astype(np.float32)
    return replace(cloud, xyz=xyz), pose @ pose_matrix(0.0, 0.0, 0.0, -yaw)


def to_locale_axes(cloud: PointCloud, pose: np.ndarray) -> tuple[PointCloud, np.ndarray]:
    """The sweep in a grid with the locale's axes, centred on the sensor, by ``pose``
    (the pose the agent reports: its own error turns its grid, as it would on the road).
    Returns the turned cloud and the grid's pose, which is what the agent uplinks."""
    return turn_sensor(cloud, pose, yaw_of(pose))


def on_lattice(cloud: PointCloud, pose: np.ndarray, cell: float) -> tuple[PointCloud, np.ndarray]:
    """The sweep in a grid on the locale's lattice: its axes turned to the nearest
    quarter turn of the locale's, its centre moved to the nearest multiple of ``cell``
    metres (at most ``cell``/2 per axis, and 45° of turn). The locale-frame points stay
    where they are. Two grids on one lattice differ by quarter turns and whole cells,
    so the edge's warp moves whole cells instead of blending neighbours
    (decisions/2026-12-24-grid-lattice.md). Returns the cloud and the grid's pose."""
    if not cell > 0:
        raise ConfigError(f"the lattice's cell must be positive, not {cell!r}")
    yaw = yaw_of(pose)
    quarter = np.round(yaw / (np.pi / 2)) * (np.pi / 2)
    cloud, grid_pose = turn_sensor(cloud, pose, yaw - quarter)
    xy = grid_pose[:2, 3]
    off = np.array([*(xy - np.round(xy / cell) * cell), 0.0])
    rot = grid_pose[:3, :3]
    shift = rot.T @ off  # the same offset in the grid's own axes
    xyz = (cloud.xyz.astype(np.float64) + shift).astype(np.float32)
    moved = grid_pose.copy()
    moved[:3, 3] = grid_pose[:3, 3] - off
    return replace(cloud, xyz=xyz), moved
