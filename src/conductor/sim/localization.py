"""Each contributor's own pose estimate, with a GNSS/INS-grade error (``LocalizationConfig``).

``Localization.estimate(agent, t)`` returns the pose the agent believes it has at
scene time ``t``: the true pose moved by an error in x, y and yaw. Per agent the error
is a first-order Gauss–Markov process, e(t + Δ) = a·e(t) + sqrt(1 − a²)·σ·n with
a = exp(−Δ / τ) (τ = 0: a new draw every frame), so a vehicle's estimate drifts
smoothly the way a filtered GNSS/INS solution does. Errors are in the locale frame;
an agent unseen for a minute starts afresh (memory stays bounded).
"""

from __future__ import annotations

import numpy as np

from conductor.core.contracts import AgentKind, AgentPose
from conductor.sim.config import LocalizationConfig

_FORGET_S = 60.0


class Localization:
    def __init__(self, config: LocalizationConfig, rng: np.random.Generator) -> None:
        self.config = config
        self._rng = rng
        self._state: dict[int, tuple[float, np.ndarray]] = {}  # id -> (t, (dx, dy, dyaw))

    def _sigmas(self, kind: AgentKind) -> np.ndarray:
        cfg = self.config
        if kind == AgentKind.RSU:
            return np.array([cfg.rsu_sigma_xy, cfg.rsu_sigma_xy, np.deg2rad(cfg.rsu_sigma_yaw_deg)])
        return np.array([cfg.sigma_xy, cfg.sigma_xy, np.deg2rad(cfg.sigma_yaw_deg)])

    def error(self, agent: AgentPose, t: float) -> np.ndarray:
        """(dx, dy, dyaw) of this agent's estimate at ``t`` (metres, radians)."""
        sigma = self._sigmas(agent.kind)
        fresh = self._rng.normal(0.0, 1.0, 3) * sigma
        last = self._state.get(agent.agent_id)
        tau = self.config.correlation_s
        if last is None or tau == 0 or t - last[0] > _FORGET_S or t <= last[0]:
            err = fresh
        else:
            a = np.exp(-(t - last[0]) / tau)
            err = a * last[1] + np.sqrt(1.0 - a * a) * fresh
        self._state[agent.agent_id] = (t, err)
        if len(self._state) > 4096:  # agents long gone
            self._state = {k: v for k, v in self._state.items() if t - v[0] <= _FORGET_S}
        return err

    def estimate(self, agent: AgentPose, t: float) -> np.ndarray:
        """The (4, 4) pose the agent reports at ``t``: moved by (dx, dy) and turned by
        dyaw about the vertical (roll, pitch and height kept)."""
        dx, dy, dyaw = self.error(agent, t)
        c, s = np.cos(dyaw), np.sin(dyaw)
        out = agent.pose.copy()
        out[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ out[:3, :3]
        out[0, 3] += dx
        out[1, 3] += dy
        return out
