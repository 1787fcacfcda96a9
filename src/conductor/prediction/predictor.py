"""The learned predictor at run time: tracks + their histories + the map → Forecast.

Builds the same agent-centric inputs as training from tracker histories (newest
last, gaps and non-finite values masked), runs MTR-lite once for all requested
tracks, applies endpoint NMS and returns six modes per track in the locale frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from conductor.core.checkpoint import build_from, load_checkpoint
from conductor.core.contracts import Forecast, PredictionSource, Tracks
from conductor.prediction.data import (
    AGENT_FEATURES,
    HISTORY,
    LANE_FEATURES,
    LANE_POINTS,
    Batch,
    agent_features,
    from_agent_frame,
    lane_features,
    nearest_lanes,
)
from conductor.prediction.model import MTRConfig, MTRLite, endpoint_nms, to_tensors

WEIGHTS = Path(__file__).parent / "weights" / "mtr_lite.pt"


def history_states(
    tracks: Tracks,
    t: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    speed: np.ndarray,
    valid: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """(M, HISTORY, 6) states [x, y, yaw, speed, l, w] and validity from track histories."""
    m, h = x.shape
    states = np.zeros((m, HISTORY, 6))
    ok = np.zeros((m, HISTORY), dtype=bool)
    take = min(h, HISTORY)
    cols = slice(h - take, h)
    stack = np.stack([x[:, cols], y[:, cols], yaw[:, cols], speed[:, cols]], axis=-1)
    finite = np.all(np.isfinite(stack), axis=-1) & valid[:, cols]
    states[:, HISTORY - take :, :4] = np.where(finite[..., None], stack, 0.0)
    states[:, :, 4] = tracks.boxes[:, None, 3]
    states[:, :, 5] = tracks.boxes[:, None, 4]
    ok[:, HISTORY - take :] = finite
    return states, ok


class LearnedPredictor:
    """MTR-lite with its weights; ``predict`` is batched over all requested tracks."""

    def __init__(
        self, model: MTRLite, lanes: np.ndarray, n_neighbours: int = 24, n_lanes: int = 48
    ):
        self.model = model.eval()
        self.lanes = lanes
        self.n_neighbours = n_neighbours
        self.n_lanes = n_lanes

    @staticmethod
    def save(model: MTRLite, path: str | Path, meta: dict | None = None) -> None:
        """Write ``model`` in the checkpoint format :meth:`load` reads (weights, intention
        points and a free-form ``meta`` record of how it was trained)."""
        torch.save(
            {"state_dict": model.state_dict(), "intentions": model.intentions, "meta": meta or {}},
            Path(path),
        )

    @classmethod
    def load(cls, lanes: np.ndarray, path: str | Path = WEIGHTS) -> LearnedPredictor:
        blob = load_checkpoint(path, "prediction", "conductor train prediction")

        def build() -> MTRLite:
            model = MTRLite(blob["intentions"].numpy(), MTRConfig())
            model.load_state_dict(blob["state_dict"])
            return model

        return cls(build_from(path, "prediction", build), lanes)

    def batch(self, states: np.ndarray, valid: np.ndarray, rows: np.ndarray) -> Batch:
        """Agent-centric inputs for tracks ``rows`` given all tracks' states."""
        b = len(rows)
        target = np.zeros((b, HISTORY, AGENT_FEATURES), np.float32)
        neighbours = np.zeros((b, self.n_neighbours, HISTORY, AGENT_FEATURES), np.float32)
        lanes = np.zeros((b, self.n_lanes, LANE_POINTS, LANE_FEATURES), np.float32)
        origin = np.zeros((b, 3))
        current = states[:, -1]
        for i, r in enumerate(rows):
            o = np.array([current[r, 0], current[r, 1], current[r, 2]])
            origin[i] = o
            target[i] = agent_features(states[r], valid[r], o, 0.1)
            others = np.array([k for k in range(len(states)) if k != r], dtype=np.int64)
            if others.size:
                d = np.hypot(current[others, 0] - o[0], current[others, 1] - o[1])
                pick = others[np.argsort(d)[: self.n_neighbours]]
                neighbours[i, : len(pick)] = agent_features(states[pick], valid[pick], o, 0.1)
            if len(self.lanes):
                near = nearest_lanes(self.lanes, o[:2], self.n_lanes)
                lanes[i, : len(near)] = lane_features(self.lanes[near], o)
        return Batch(
            target,
            neighbours,
            lanes,
            np.zeros((b, self.model.cfg.future_steps, 2), np.float32),
            np.zeros((b, self.model.cfg.future_steps), bool),
            origin,
            current[rows, 3],
        )

    def warm_up(self, agents: int = 8) -> None:
        """One batched pass on dummy agents (first-call costs stay out of measurements)."""
        states = np.zeros((agents, HISTORY, 6))
        states[:, :, 0] = np.arange(agents)[:, None] * 10.0
        states[:, :, 3] = 5.0
        states[:, :, 4:6] = (4.5, 1.9)
        self.predict_batch(self.batch(states, np.ones((agents, HISTORY), bool), np.arange(agents)))

    @torch.inference_mode()
    def predict_batch(self, batch: Batch) -> tuple[np.ndarray, np.ndarray]:
        """(B, 6, T, 2) agent-frame modes and (B, 6) probabilities."""
        traj, logits = self.model(to_tensors(batch))
        probs = torch.softmax(logits, dim=-1).numpy()
        c = self.model.cfg
        return endpoint_nms(traj[..., :2].numpy(), probs, c.modes, c.nms_distance)

    def predict(
        self,
        tracks: Tracks,
        states: np.ndarray,
        valid: np.ndarray,
        rows: np.ndarray,
        t_origin: float,
    ) -> Forecast:
        """Six-mode forecasts for tracks ``rows`` (locale frame)."""
        rows = np.asarray(rows, dtype=np.int64)
        if rows.size == 0:
            steps = self.model.cfg.future_steps
            return Forecast(
                np.zeros(0, np.int64),
                np.zeros((0, 6, steps, 2), np.float32),
                np.zeros((0, 6), np.float32),
                np.zeros(0, np.int8),
                t_origin,
            )
        batch = self.batch(states, valid, rows)
        modes, probs = self.predict_batch(batch)
        world = np.stack([from_agent_frame(modes[i], batch.origin[i]) for i in range(len(rows))])
        return Forecast(
            track_ids=tracks.ids[rows].astype(np.int64),
            trajectories=world.astype(np.float32),
            probabilities=probs.astype(np.float32),
            source=np.full(len(rows), PredictionSource.FRESH, np.int8),
            t_origin=t_origin,
        )
