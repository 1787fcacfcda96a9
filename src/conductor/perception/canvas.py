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
