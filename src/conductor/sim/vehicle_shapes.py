"""Vehicles as more than one box: what the LiDAR sees (``SimConfig.vehicle_shapes``).

``detailed_shapes(boxes, classes)`` splits each vehicle's bounding box (the ground
truth, unchanged) into the boxes a ray meets, in the box frame (x forward):

* car: the body (the lower 50 % of the height, full length and width) and the cabin
  (the upper half, 48 % of the length a little behind the centre, 88 % of the width:
  hood and trunk are lower than the roof, so a car hides less than its box);
* van: a low hood (the front 18 %, 60 % of the height) and the full-height body;
* truck: the cab (the front 22 %, 85 % of the height), a 4 % gap, and the cargo box
  or trailer (the rear 74 %, full height).

Proportions from common body styles (sedan and hatchback greenhouse ≈ half the
height; forward-control vans; rigid trucks and tractor units). The owner of each
part is its vehicle's row, so a vehicle never occludes itself.
"""

from __future__ import annotations

import numpy as np

from conductor.core.contracts import ObjectClass

# Per class: parts as (x offset, length, width, z bottom, height), fractions of the box
# (x offset of the part's centre along the length, z bottom from the box's bottom).
_PARTS: dict[int, tuple[tuple[float, float, float, float, float], ...]] = {
    ObjectClass.CAR: ((0.0, 1.0, 1.0, 0.0, 0.5), (-0.08, 0.48, 0.88, 0.5, 0.5)),
    ObjectClass.VAN: ((0.41, 0.18, 1.0, 0.0, 0.6), (-0.09, 0.82, 1.0, 0.0, 1.0)),
    ObjectClass.TRUCK: ((0.39, 0.22, 1.0, 0.0, 0.85), (-0.13, 0.74, 1.0, 0.0, 1.0)),
}


def detailed_shapes(boxes: np.ndarray, classes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 7) float32 part boxes and (K,) int64 owner rows; classes without parts
    (pedestrians, cyclists) stay one box."""
    out, owners = [], []
    b = boxes.astype(np.float64)
    for row in range(len(b)):
        x, y, z, length, width, height, yaw = b[row]
        parts = _PARTS.get(int(classes[row]))
        if parts is None:
            out.append(b[row])
            owners.append(row)
            continue
        c, s = np.cos(yaw), np.sin(yaw)
        bottom = z - height / 2
        for dx, fl, fw, fz, fh in parts:
            off = dx * length
            out.append(
                [x + c * off, y + s * off, bottom + (fz + fh / 2) * height,
                 fl * length, fw * width, fh * height, yaw]
            )  # fmt: skip
            owners.append(row)
    if not out:
        return np.zeros((0, 7), np.float32), np.zeros(0, np.int64)
    return np.asarray(out, np.float32), np.asarray(owners, np.int64)
