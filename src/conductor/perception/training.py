"""Training WorldFusion on simulator recordings.

Each step takes one recorded frame, the RSU plus a random subset of up to
``max_cavs`` cooperating CAVs, and sums two losses (as the official Where2comm):
the fused loss in the RSU frame and every agent's single-agent loss in its own
frame. Targets are the objects with at least ``min_points`` LiDAR returns from the
agents concerned. Losses: sigmoid focal (α 0.25, γ 2) on objectness, smooth-L1
(β 1/9) on residuals with the sin-difference trick for yaw, cross-entropy on the
direction bin and the class. Half the steps send the full maps (no PSM mask) so the
fused head learns early, before the PSMs are meaningful.

Sensor-yaw augmentation: in a share of the steps every agent's sweep is rotated
about its sensor's vertical axis by its own random yaw, and its pose turned back by
the same yaw, so the scene in the locale frame is unchanged while the grid each
agent (and the RSU-frame fusion canvas) sees it in is rotated. Without it the RSU
detector only ever sees the training layouts at one orientation and localises
poorly on intersections at other angles. With the ``"locale"`` canvas
(``perception.canvas``) every sweep is turned to the locale's axes by its reported
yaw, and the augmentation turns all grids by one common yaw instead.

Pose-error and delay augmentation (on top of the world's own localization error and
sweep asynchrony): in ``pose_aug_share`` of the steps each CAV's reported pose gets
an extra error of σ ~ U(0, ``pose_aug_max_sigma``) metres per axis and as many
degrees of yaw (the robustness sweep's pairing); in ``delay_aug_share`` of the steps
the CAVs' scans come from 1..``delay_aug_max_frames`` frames earlier in the same run
(labels stay the current frame's, as at the edge, where a late message is fused
into the update of now). Together they let the fusion learn to lean on the RSU where
a contributor's map disagrees with it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from conductor.core.budget import run_budgeted
from conductor.core.contracts import Frame
from conductor.core.errors import ConfigError
from conductor.core.geometry import invert_pose, pose_matrix, transform_boxes, yaw_of
from conductor.perception import anchors as anchor_ops
from conductor.perception.canvas import turn_sensor
from conductor.perception.codec import select_cells
from conductor.perception.grid import ground_aligned
from conductor.perception.model import WorldFusion


@dataclass(frozen=True)
class TrainConfig:
    minutes: float = 60.0
    max_steps: int = 100_000
    lr: float = 2e-3
    weight_decay: float = 1e-4
    max_cavs: int = 4
    min_points: int = 3
    reg_weight: float = 2.0
    dir_weight: float = 0.2
    class_weight: float = 0.2
    single_weight: float = 1.0
    full_map_share: float = 0.5
    yaw_aug_share: float = 0.5  # steps whose sensors are turned by a random yaw
    pose_aug_share: float = 0.3  # steps whose CAVs report an extra pose error
    pose_aug_max_sigma: float = 0.5  # m per axis (and degrees of yaw)
    delay_aug_share: float = 0.25  # steps whose CAV scans are older than the RSU's
    delay_aug_max_frames: int = 3
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("full_map_share", "yaw_aug_share", "pose_aug_share", "delay_aug_share"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1]")
        if not 0.0 <= self.pose_aug_max_sigma <= 5.0:
            raise ConfigError("pose_aug_max_sigma must be in [0, 5] m")
        if not 0 <= self.delay_aug_max_frames <= 10:
            raise ConfigError("delay_aug_max_frames must be in [0, 10]")


def sensor_turns(
    canvas: str, reported: list[np.ndarray], rng: np.random.Generator, share: float
) -> np.ndarray | None:
    """The yaw each agent's sweep is turned by in one step (None: not turned).

    ``"sensor"`` canvas: in ``share`` of the steps every agent by its own random yaw.
    ``"locale"`` canvas: every agent by its reported yaw (its grid takes the locale's
    axes, as at inference), plus in ``share`` of the steps one random yaw common to
    all, so the grids stay aligned with each other while the scene turns in them.
    """
    if canvas == "sensor":
        return rng.uniform(-np.pi, np.pi, len(reported)) if rng.uniform() < share else None
    common = float(rng.uniform(-np.pi, np.pi)) if rng.uniform() < share else 0.0
    return np.array([yaw_of(r) + common for r in reported])


def frame_targets(
    model: WorldFusion, frame: Frame, agent_cols: list[int], frame_pose: np.ndarray, min_points: int
) -> anchor_ops.Targets:
    """Targets in the ground-aligned grid at ``frame_pose`` for the agents' union."""
    gt = frame.gt
    seen = gt.visible_points[:, agent_cols].sum(axis=1) >= min_points
    boxes = transform_boxes(invert_pose(ground_aligned(frame_pose)), gt.boxes[seen])
    h = model.config.grid.half_extent
    inside = (np.abs(boxes[:, 0]) < h) & (np.abs(boxes[:, 1]) < h)
    return anchor_ops.assign(
        model.anchors,
        boxes[inside],
        gt.classes[seen][inside].astype(np.int64),
        model.config.anchors,
    )


def _focal(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    care = labels >= 0
    target = (labels == 1).float()
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pt = torch.where(target > 0, p, 1 - p)
    alpha = torch.where(target > 0, 0.25, 0.75)
    return (alpha * (1 - pt) ** 2 * ce * care).sum()


def detection_loss(
    heads: dict[str, torch.Tensor], targets: anchor_ops.Targets, cfg: TrainConfig
) -> torch.Tensor:
    """Loss of one sample's heads (batch dim 1) against its targets."""
    labels = torch.from_numpy(targets.labels)
    pos = labels == 1
    n_pos = max(int(pos.sum()), 1)
    loss = _focal(heads["cls"][0], labels) / n_pos
    if pos.any():
        reg = heads["reg"][0].permute(0, 2, 3, 1)[pos]  # (P, 7)
        tgt = torch.from_numpy(targets.reg)[pos]
        diff_yaw = torch.sin(reg[:, 6] - tgt[:, 6])
        reg_err = torch.cat([reg[:, :6] - tgt[:, :6], diff_yaw[:, None]], dim=1)
        loss = (
            loss
            + cfg.reg_weight
            * F.smooth_l1_loss(reg_err, torch.zeros_like(reg_err), beta=1 / 9, reduction="sum")
            / n_pos
        )
        dir_logits = heads["dir"][0].permute(0, 2, 3, 1)[pos]
        loss = loss + cfg.dir_weight * F.cross_entropy(
            dir_logits, torch.from_numpy(targets.direction)[pos]
        )
        kind_logits = heads["kind"][0].permute(0, 2, 3, 1)[pos]
        loss = loss + cfg.class_weight * F.cross_entropy(
            kind_logits, torch.from_numpy(targets.classes)[pos]
        )
    return loss


def perturb_pose(pose: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``pose`` with a Gaussian error of σ metres per horizontal axis and σ degrees of
    yaw (about the sensor's own vertical axis)."""
    dx, dy = rng.normal(0.0, sigma, 2)
    dyaw = np.deg2rad(rng.normal(0.0, sigma))
    out = pose @ pose_matrix(0.0, 0.0, 0.0, float(dyaw))
    out[:2, 3] += (dx, dy)
    return out


def delayed_sources(
    frame: Frame,
    cols: list[int],
    earlier: Callable[[int], Frame | None] | None,
    rng: np.random.Generator,
    cfg: TrainConfig,
) -> list[tuple[Frame, int]]:
    """(frame, column) each chosen agent's scan comes from: the RSU's always the
    current frame; in ``delay_aug_share`` of the steps the CAVs' from one earlier
    frame of the same run (each CAV that was already there then)."""
    sources = [(frame, c) for c in cols]
    if earlier is None or len(cols) < 2 or cfg.delay_aug_max_frames < 1:
        return sources
    if rng.uniform() >= cfg.delay_aug_share:
        return sources
    old = earlier(int(rng.integers(1, cfg.delay_aug_max_frames + 1)))
    if old is None:
        return sources
    where = {s.agent.agent_id: i for i, s in enumerate(old.agents)}
    for i, c in enumerate(cols[1:], start=1):
        j = where.get(frame.agents[c].agent.agent_id)
        if j is not None:
            sources[i] = (old, j)
    return sources


def training_step(
    model: WorldFusion,
    frame: Frame,
    rng: np.random.Generator,
    cfg: TrainConfig,
    earlier: Callable[[int], Frame | None] | None = None,
) -> torch.Tensor:
    """The summed fused + single-agent loss of one frame; ``earlier(d)`` gives the
    frame ``d`` frames before it in the same run (None if there is none), for the
    delay augmentation."""
    n_cav = len(frame.agents) - 1
    k = int(rng.integers(0, min(cfg.max_cavs, n_cav) + 1)) if n_cav else 0
    cols = [0] + sorted((1 + rng.choice(n_cav, size=k, replace=False)).tolist()) if k else [0]
    sources = delayed_sources(frame, cols, earlier, rng, cfg)
    scans = [f.agents[c] for f, c in sources]
    clouds = [s.cloud for s in scans]
    poses = [s.agent.pose for s in scans]  # the truth: each agent's own labels
    reported = [s.reported_pose for s in scans]  # what fusion warps with (pose error)
    if len(cols) > 1 and rng.uniform() < cfg.pose_aug_share:
        sigma = float(rng.uniform(0.0, cfg.pose_aug_max_sigma))
        reported = [reported[0]] + [perturb_pose(r, sigma, rng) for r in reported[1:]]
    turns = sensor_turns(model.config.canvas, reported, rng, cfg.yaw_aug_share)
    if turns is not None:
        turned = [turn_sensor(c, p, float(y)) for c, p, y in zip(clouds, poses, turns, strict=True)]
        # the same turn of the sensor frame, applied to what each agent believes
        reported = [
            r @ invert_pose(p) @ tp for r, p, (_, tp) in zip(reported, poses, turned, strict=True)
        ]
        clouds, poses = [c for c, _ in turned], [p for _, p in turned]
    pillars = [model.pillarize(c, p) for c, p in zip(clouds, poses, strict=True)]
    feats = model.encode_batch(pillars)  # (K, C, H, W)
    single = model.heads(feats)
    loss = feats.new_zeros(())
    for i, ((source, col), pose) in enumerate(zip(sources, poses, strict=True)):
        t = frame_targets(model, source, [col], pose, cfg.min_points)
        heads_i = {key: value[i : i + 1] for key, value in single.items()}
        loss = loss + cfg.single_weight * detection_loss(heads_i, t, cfg) / len(cols)
    comp = model.compressor(feats)
    comp = comp + (comp.half().float() - comp).detach()  # fp16 rounding, straight-through
    side = model.config.grid.out_size
    psm = torch.sigmoid(single["cls"]).detach()
    if rng.uniform() < cfg.full_map_share:
        mask = torch.ones(len(cols), side, side)
    else:
        mask = torch.zeros(len(cols), side * side)
        for i in range(len(cols)):
            mask[i, select_cells(psm[i].numpy(), model.config.codec)] = 1.0
        mask = mask.reshape(len(cols), side, side)
    restored = model.decompressor(comp) * mask[:, None]
    sent_psm = torch.round(psm.max(dim=1).values * 255.0) / 255.0  # the codec's uint8 PSM
    fused = model.fuse_maps(restored, mask, sent_psm, reported, reported[0])
    t_fused = frame_targets(model, frame, cols, poses[0], cfg.min_points)  # the RSU's true grid
    return loss + detection_loss(model.heads(fused[None]), t_fused, cfg)


def train(
    model: WorldFusion,
    frames: Callable[[int], Frame],
    n_frames: int,
    cfg: TrainConfig,
    on_progress: Callable[[int, float], None] | None = None,
    checkpoint: Callable[[int], None] | None = None,
) -> list[float]:
    """Train in place for ``cfg.minutes`` (or ``max_steps``); returns the loss curve."""
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    model.train()

    def step(scale: float) -> float:
        for group in opt.param_groups:
            group["lr"] = cfg.lr * scale
        k = int(rng.integers(n_frames))
        frame = frames(k)

        def earlier(d: int) -> Frame | None:
            if k - d < 0 or frame.index < d:
                return None
            old = frames(k - d)
            return old if old.index == frame.index - d else None

        loss = training_step(model, frame, rng, cfg, earlier)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        return float(loss.detach())

    losses = run_budgeted(step, cfg.minutes, cfg.max_steps, on_progress, checkpoint)
    model.eval()
    return losses
