"""Published vertical layouts of 64-channel LiDARs (channel elevations, degrees).

``PANDAR64``: the Hesai Pandar64's nominal elevation per laser, top to bottom, as the
vendor's open-source driver (HesaiLidar ``pandar_ros``, Apache-2.0, the table it uses
when no unit-specific correction file is given) lists it: +14.9° to −24.9°, 0.17°
apart between +1.9° and −6.1° (where distant vehicles are), 1° apart below, and
six sparse channels above.
"""

from __future__ import annotations

import numpy as np

PANDAR64 = (
    14.882, 11.032, 8.059, 5.057, 3.04, 2.028, 1.86, 1.688,
    1.522, 1.351, 1.184, 1.013, 0.846, 0.675, 0.508, 0.337,
    0.169, 0.0, -0.169, -0.337, -0.508, -0.675, -0.845, -1.013,
    -1.184, -1.351, -1.522, -1.688, -1.86, -2.028, -2.198, -2.365,
    -2.536, -2.7, -2.873, -3.04, -3.21, -3.375, -3.548, -3.712,
    -3.884, -4.05, -4.221, -4.385, -4.558, -4.72, -4.892, -5.057,
    -5.229, -5.391, -5.565, -5.726, -5.898, -6.061, -7.063, -8.059,
    -9.06, -9.885, -11.032, -12.006, -12.974, -13.93, -18.889, -24.897,
)  # fmt: skip

LAYOUTS: dict[str, tuple[float, ...]] = {"pandar64": PANDAR64}


def elevations_deg(layout: str, channels: int, top: float, bottom: float) -> tuple[float, ...]:
    """Channel elevations, top first, spanning [bottom, top]: evenly spaced for
    "uniform", else the named table's spacing mapped affinely onto the span (so a
    sensor mounted with a pitch, as an RSU's, keeps its pattern)."""
    if layout == "uniform":
        return tuple(np.linspace(top, bottom, channels).tolist())
    table = LAYOUTS[layout]
    hi, lo = table[0], table[-1]
    return tuple(bottom + (e - lo) * (top - bottom) / (hi - lo) for e in table)
