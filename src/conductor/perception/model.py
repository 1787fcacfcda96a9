"""WorldFusion: the contributor encoder and the edge fusion + detection, composed.

Contributor side (per agent, own frame): points → pillars → PFN → BEV backbone →
features; heads on those features give the agent's PSM (and its own detections for
late fusion); a 1×1 compressor and the codec make the uplink message.
Edge side: decode → decompress → warp into the RSU grid (features, PSM and mask in
one resampling) → confidence-aware attention fusion → heads → decode + rotated NMS
→ boxes in the locale frame.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from conductor.core.checkpoint import build_from, load_checkpoint
from conductor.core.contracts import AgentKind, AgentScan, Detections, FeatureMessage, PointCloud
from conductor.core.errors import ConductorError, ConfigError
from conductor.core.geometry import invert_pose, transform_boxes
from conductor.perception import anchors as anchor_ops
from conductor.perception import codec
from conductor.perception.box_refine import RefineConfig, refine_boxes, refine_mode
from conductor.perception.canvas import check_canvas, on_lattice, to_locale_axes
from conductor.perception.codec import CodecLimits
from conductor.perception.fusion import (
    WARP_SAMPLINGS,
    OnlineAttention,
    attention_fuse,
    confidence_logit,
    pairwise_theta,
    warp,
)
from conductor.perception.grid import BevGrid, ground_aligned
from conductor.perception.networks import (
    BevBackbone,
    ChannelCompressor,
    ChannelDecompressor,
    DetectionHeads,
    NetConfig,
    PillarFeatureNet,
    scatter_batch,
)
from conductor.perception.nms import rotated_nms
from conductor.perception.pillars import Pillars, pillarize
from conductor.perception.sparse_fusion import SparseFusion
from conductor.sim.presets import DEFAULT_WORLD

WEIGHTS_DIR = Path(__file__).parent / "weights"
# The shipped weights per simulated world (each trained on that world's sensor).
WEIGHTS_FILES = {"ideal": "worldfusion.pt", "realistic": "worldfusion-realistic.pt"}


def weights_for(world: str) -> Path:
    """The shipped weights file of ``world``."""
    if world not in WEIGHTS_FILES:
        raise ConfigError(f"no shipped perception weights for world {world!r}")
    return WEIGHTS_DIR / WEIGHTS_FILES[world]


DEFAULT_WEIGHTS = weights_for(DEFAULT_WORLD)
ENCODER_DTYPES = ("fp32", "bf16")
# how far from PSM evidence at least as confident as itself an uplinked box's centre may
# lie (codec.CodecLimits.box_support_m): 1.7x the farthest of 8,637 honest boxes on six
# dev locales (2.3 m), about three PSM cells (decisions/2026-12-25-box-support.md)
BOX_SUPPORT_M = 4.0


def native_bf16() -> bool:
    """Whether this CPU runs bf16 convolutions natively (oneDNN: AVX512-BF16 or AMX)."""
    return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())


def resolve_encoder_dtype(dtype: str) -> str:
    """``dtype``, with "auto" resolved: bf16 where this CPU has native bf16 kernels
    (AVX512-BF16 or AMX; elsewhere bf16 is emulated and slower than fp32), else fp32."""
    if dtype == "auto":
        return "bf16" if native_bf16() else "fp32"
    if dtype not in ENCODER_DTYPES:
        raise ConfigError(f"encoder dtype must be auto, fp32 or bf16, not {dtype!r}")
    return dtype


@dataclass(frozen=True)
class PerceptionConfig:
    grid: BevGrid = field(default_factory=BevGrid)
    net: NetConfig = field(default_factory=NetConfig)
    anchors: anchor_ops.AnchorConfig = field(default_factory=anchor_ops.AnchorConfig)
    codec: codec.CodecConfig = field(default_factory=codec.CodecConfig)
    score_threshold: float = 0.2
    nms_iou: float = 0.15
    max_detections: int = 200
    fusion_chunk: int = 3  # agents per streaming-attention chunk (dense fusion)
    # "sparse": decompress, warp and attend on the carried cells only (perception.
    # sparse_fusion); "dense": whole maps, chunk by chunk. The same function.
    fusion: str = "sparse"
    # The axes each agent rasterises in (perception.canvas): "sensor" (its own) or
    # "locale" (turned by its reported yaw). A property of the weights: ``load`` takes
    # it from the checkpoint's record (checkpoints without one are "sensor").
    canvas: str = "sensor"
    # The contributor backbone's arithmetic at inference: "fp32", or "bf16" (autocast,
    # channels-last activations; ≈ 2× on CPUs with AVX512-BF16 or AMX, features within
    # ≈ 1 % of fp32's; decisions/2026-12-24-bf16-encoder.md). Not a property of the
    # weights: set it on a loaded model with ``WorldFusion.set_encoder_dtype``. Training
    # and everything after the backbone (heads, codec, the edge) stay fp32.
    encoder_dtype: str = "fp32"
    # How the edge resamples each contributor's map on the RSU grid (fusion.WARP_SAMPLINGS):
    # "bilinear", as the shipped weights were trained, or "nearest".
    warp_sampling: str = "bilinear"
    # Whether each contributor rasterises on the locale's lattice of output cells (axes a
    # quarter turn of the locale's, centre on a whole cell: perception.canvas.on_lattice),
    # so the edge's warp moves whole cells; False: the grid centred on the sensor.
    lattice: bool = False
    # Each contributor uplinks its own detections with its features (codec version 3),
    # and the edge moves each fused box towards the fused contributors' boxes of the
    # same object (perception.box_refine; decisions/2026-12-25-box-refinement.md).
    # False / False: the fused map's own boxes, as the paper and wave 1.
    uplink_boxes: bool = True
    refine_boxes: bool = True
    refine: RefineConfig = field(default_factory=RefineConfig)
    # the edge leaves out an uplinked box whose centre lies farther than this from
    # the sender's own PSM evidence at least as confident as the box (codec.
    # CodecLimits.box_support_m; decisions/2026-12-25-box-support.md); None: no check
    box_support_m: float | None = BOX_SUPPORT_M

    def __post_init__(self) -> None:
        check_canvas(self.canvas)
        reach = self.box_support_m
        if reach is not None and not (np.isfinite(reach) and reach > 0):
            raise ConfigError(f"PerceptionConfig.box_support_m must be None or > 0, got {reach}")
        if self.warp_sampling not in WARP_SAMPLINGS:
            raise ConfigError(
                f"PerceptionConfig.warp_sampling must be one of {', '.join(WARP_SAMPLINGS)}, "
                f"not {self.warp_sampling!r}"
            )
        if self.encoder_dtype not in ENCODER_DTYPES:
            raise ConfigError(
                f"PerceptionConfig.encoder_dtype must be one of {', '.join(ENCODER_DTYPES)}, "
                f"not {self.encoder_dtype!r}"
            )
        if self.fusion not in ("sparse", "dense"):
            raise ConfigError(
                f"PerceptionConfig.fusion must be 'sparse' or 'dense', not {self.fusion!r}"
            )

    @property
    def codec_limits(self) -> CodecLimits:
        """The messages this model's edge accepts: its own grid, its codec's cell cap."""
        return CodecLimits(
            channels=self.net.compressed_channels,
            anchors=len(self.anchors.yaws),
            side=self.grid.out_size,
            max_cells=self.codec.max_cells,
            max_boxes=self.max_detections,
            cell_m=self.grid.out_cell,
            box_support_m=self.box_support_m,
        )


def uplinked_boxes(decoded: list[codec.Decoded], poses: list[np.ndarray]) -> list[Detections]:
    """Each message's own boxes in the locale frame."""
    out = []
    for d, pose in zip(decoded, poses, strict=True):
        boxes = transform_boxes(ground_aligned(pose), d.boxes[:, :7]).astype(np.float32)
        labels = d.boxes[:, 8].astype(np.int8)
        out.append(Detections(boxes, d.boxes[:, 7].copy(), labels, 0.0))
    return out


def points_ground_aligned(cloud: PointCloud, pose: np.ndarray) -> np.ndarray:
    """(N, 3) points of ``cloud`` in the agent's ground-aligned frame."""
    to_ground = invert_pose(ground_aligned(pose)) @ pose
    xyz = cloud.xyz.astype(np.float64)
    return (xyz @ to_ground[:3, :3].T + to_ground[:3, 3]).astype(np.float32)


@dataclass
class AgentOutput:
    """One contributor's forward pass (tensors keep their graph when training)."""

    features: torch.Tensor  # (C, H, W)
    heads: dict[str, torch.Tensor]  # single-agent heads, batch dim of 1
    compressed: torch.Tensor  # (c, H, W)
    # the heads' boxes in the grid's frame, once ``WorldFusion.message`` has decoded them
    # for the uplink (``WorldFusion.agent_detections`` reuses them)
    local: Detections | None = None

    def psm(self) -> np.ndarray:
        """(A, H, W) objectness probabilities."""
        return torch.sigmoid(self.heads["cls"][0]).detach().cpu().numpy()


class WorldFusion(nn.Module):
    """The whole perception model; ``encode_*`` run on contributors, ``fuse`` on the edge."""

    def __init__(self, config: PerceptionConfig | None = None) -> None:
        super().__init__()
        self.config = config or PerceptionConfig()
        self.meta: dict = {}  # the checkpoint's training record, after ``load``
        cfg = self.config.net
        self.pfn = PillarFeatureNet(cfg.pillar_channels)
        self.backbone = BevBackbone(cfg)
        self.heads = DetectionHeads(cfg)
        self.compressor = ChannelCompressor(cfg)
        self.decompressor = ChannelDecompressor(cfg)
        # β of the fusion's confidence term: logits <f_rsu, f_k>/√C + β·logit ψ_k
        self.confidence_weight = nn.Parameter(torch.tensor(1.0))
        self._anchors = anchor_ops.make_anchors(self.config.grid, self.config.anchors)

    @property
    def anchors(self) -> np.ndarray:
        return self._anchors

    # ------------------------------------------------------------------ contributor
    def pillarize(self, cloud: PointCloud, pose: np.ndarray) -> Pillars:
        return pillarize(points_ground_aligned(cloud, pose), cloud.intensity, self.config.grid)

    def encode_batch(self, pillars: list[Pillars]) -> torch.Tensor:
        """(K, C, H, W) features of K agents' pillars (one backbone batch)."""
        grid = self.config.grid
        feats = torch.from_numpy(np.concatenate([p.features for p in pillars]))
        counts = torch.from_numpy(np.concatenate([p.counts for p in pillars]))
        pf = (
            self.pfn(feats, counts)
            if len(feats)
            else feats.new_zeros(0, self.pfn.linear.out_features)
        )
        if self.config.encoder_dtype == "bf16" and not torch.is_grad_enabled():
            # scattered straight into channels-last memory, and back to fp32 NCHW in one copy
            canvas = scatter_batch(pf, pillars, grid.size, channels_last=True)
            with torch.autocast("cpu", dtype=torch.bfloat16):
                out = self.backbone(canvas)
            return out.to(torch.float32, memory_format=torch.contiguous_format)
        return self.backbone(scatter_batch(pf, pillars, grid.size))

    def set_encoder_dtype(self, dtype: str) -> WorldFusion:
        """This model, its contributor backbone running in ``dtype`` at inference
        (``PerceptionConfig.encoder_dtype``, or "auto": see ``resolve_encoder_dtype``;
        ConfigError for an unknown one)."""
        self.config = replace(self.config, encoder_dtype=resolve_encoder_dtype(dtype))
        return self

    def set_warp_sampling(self, sampling: str) -> WorldFusion:
        """This model, its edge resampling contributor maps with ``sampling``
        (``PerceptionConfig.warp_sampling``; ConfigError for an unknown one)."""
        self.config = replace(self.config, warp_sampling=sampling)
        return self

    def set_lattice(self, lattice: bool) -> WorldFusion:
        """This model, its contributors rasterising on the locale's lattice or not
        (``PerceptionConfig.lattice``)."""
        self.config = replace(self.config, lattice=bool(lattice))
        return self

    def set_box_refine(self, mode: str) -> WorldFusion:
        """This model, its contributors uplinking their own boxes and its edge refining
        the fused boxes with them by the rule ``mode`` names ("on", "add"), or
        neither ("off"; ``PerceptionConfig.uplink_boxes``, ``refine_boxes``, ``refine``;
        ConfigError for another)."""
        rule = refine_mode(mode)
        on = rule is not None
        self.config = replace(
            self.config, uplink_boxes=on, refine_boxes=on, refine=rule or self.config.refine
        )
        return self

    def with_options(
        self,
        *,
        encoder_dtype: str | None = None,
        warp_sampling: str | None = None,
        lattice: bool | None = None,
        box_refine: str | None = None,
    ) -> WorldFusion:
        """A view of this model with those inference options (None: as this model has
        it), sharing its weights and leaving this model as it was. A shipped model is
        one object per process (``eval.edge_setup.shipped_perception``), so whoever
        wants other options takes a view instead of calling the ``set_*`` methods on it,
        which would change them for every later user."""
        view = copy.copy(self)  # a new config slot; the same submodules and parameters
        if encoder_dtype is not None:
            view.set_encoder_dtype(encoder_dtype)
        if warp_sampling is not None:
            view.set_warp_sampling(warp_sampling)
        if lattice is not None:
            view.set_lattice(lattice)
        if box_refine is not None:
            view.set_box_refine(box_refine)
        return view

    def encode_agent(self, cloud: PointCloud, pose: np.ndarray) -> AgentOutput:
        features = self.encode_batch([self.pillarize(cloud, pose)])[0]
        return AgentOutput(features, self.heads(features[None]), self.compressor(features[None])[0])

    def message_of(self, scan: AgentScan) -> tuple[FeatureMessage, AgentOutput]:
        """The uplink message of one agent's scan, at the pose the agent reports."""
        return self.message(scan.agent.agent_id, scan.agent.kind, scan.cloud, scan.reported_pose)

    @torch.inference_mode()
    def message(
        self, agent_id: int, kind: AgentKind, cloud: PointCloud, pose: np.ndarray
    ) -> tuple[FeatureMessage, AgentOutput]:
        """The uplink message of one contributor (and its forward pass, for late fusion).

        With the ``"locale"`` canvas the sweep is first turned to the locale's axes by
        ``pose``, and with ``lattice`` its grid is put on the locale's lattice; the
        message then carries the pose of that grid."""
        if self.config.canvas == "locale":
            cloud, pose = to_locale_axes(cloud, pose)
        if self.config.lattice:
            cloud, pose = on_lattice(cloud, pose, self.config.grid.out_cell)
        out = self.encode_agent(cloud, pose)
        boxes = None
        if self.config.uplink_boxes:
            own = out.local = self.local_detections(out.heads)
            boxes = np.column_stack([own.boxes, own.scores, own.labels.astype(np.float32)])
        payload = codec.encode(out.compressed.numpy(), out.psm(), self.config.codec, boxes)
        return FeatureMessage(agent_id, kind, cloud.t_sense, pose, payload), out

    # ------------------------------------------------------------------ edge
    def decode(self, payload: bytes) -> codec.Decoded:
        """One uplink payload, checked against this model's grid (CodecError if not)."""
        return codec.decode(payload, self.config.codec_limits)

    @torch.inference_mode()
    def fuse_decoded(
        self, decoded: list[codec.Decoded], poses: list[np.ndarray], rsu_pose: np.ndarray
    ) -> torch.Tensor:
        """(C, H, W) fused features in the RSU grid; ``decoded[0]`` must be the RSU.

        ``config.fusion`` "sparse": agent by agent on the cells each message carries
        (``SparseFusion``); "dense": streams over chunks of ``config.fusion_chunk``
        whole maps (decompress, warp, online-softmax attention). Both keep memory
        and per-agent cost flat in K.
        """
        if self.config.fusion == "sparse":
            grid = self.config.grid
            sparse = SparseFusion(
                self.decompressor, self.confidence_weight, self.config.warp_sampling
            )
            for d, pose in zip(decoded, poses, strict=True):
                sparse.add(d, pairwise_theta(pose, rsu_pose, grid))
            return sparse.result()
        chunk = max(1, self.config.fusion_chunk)
        attention = OnlineAttention()
        for start in range(0, len(decoded), chunk):
            part = decoded[start : start + chunk]
            comp = torch.from_numpy(np.stack([d.features for d in part]))
            mask = torch.from_numpy(np.stack([d.mask for d in part])).float()
            psm = torch.from_numpy(np.stack([d.confidence for d in part]))
            feats = self.decompressor(comp) * mask[:, None]
            attention.add(
                *self._warp_agents(feats, mask, psm, poses[start : start + chunk], rsu_pose)
            )
        return attention.result()

    def fuse_maps(
        self,
        feats: torch.Tensor,
        mask: torch.Tensor,
        psm: torch.Tensor,
        poses: list[np.ndarray],
        rsu_pose: np.ndarray,
    ) -> torch.Tensor:
        """Batched fusion (training): (K, C, H, W) maps, (K, H, W) masks and PSMs
        (max over anchors) -> (C, H, W)."""
        return attention_fuse(*self._warp_agents(feats, mask, psm, poses, rsu_pose))

    def _warp_agents(
        self,
        feats: torch.Tensor,
        mask: torch.Tensor,
        psm: torch.Tensor,
        poses: list[np.ndarray],
        rsu_pose: np.ndarray,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Warped features, validity and confidence bias on the RSU grid (one resampling)."""
        grid = self.config.grid
        thetas = torch.from_numpy(np.stack([pairwise_theta(p, rsu_pose, grid) for p in poses]))
        stacked = warp(
            torch.cat([feats, psm[:, None], mask[:, None]], dim=1),
            thetas,
            self.config.warp_sampling,
        )
        c = feats.shape[1]
        bias = self.confidence_weight * confidence_logit(stacked[:, c])
        return stacked[:, :c], stacked[:, c + 1] > 0.5, bias

    @torch.inference_mode()
    def perceive(self, messages: list[FeatureMessage], t_sense: float) -> Detections:
        """What the edge detects fusing ``messages`` (RSU first): fusion, detection and
        the box refinement; raises CodecError on a bad payload."""
        decoded = self._decoded_rsu_first(messages)
        poses = [m.pose for m in messages]
        fused = self.fuse_decoded(decoded, poses, poses[0])
        found = self.detect(fused, poses[0], t_sense)
        return self.refined(found, decoded, poses, [m.t_sense for m in messages])

    @torch.inference_mode()
    def fuse(self, messages: list[FeatureMessage]) -> torch.Tensor:
        """Decode and fuse messages (RSU first); raises CodecError on a bad payload."""
        decoded = self._decoded_rsu_first(messages)
        return self.fuse_decoded(decoded, [m.pose for m in messages], messages[0].pose)

    def _decoded_rsu_first(self, messages: list[FeatureMessage]) -> list[codec.Decoded]:
        if not messages or messages[0].kind != AgentKind.RSU:
            raise ConductorError("fusion needs the RSU's message first")
        return [self.decode(m.payload) for m in messages]

    @torch.inference_mode()
    def detect(self, features: torch.Tensor, frame_pose: np.ndarray, t_sense: float) -> Detections:
        """Boxes in the locale frame from (C, H, W) features of the grid at ``frame_pose``."""
        heads = self.heads(features[None])
        return self.decode_heads(heads, frame_pose, t_sense)

    def refined(
        self,
        detections: Detections,
        decoded: list[codec.Decoded],
        poses: list[np.ndarray],
        t_senses: Sequence[float] | None = None,
    ) -> Detections:
        """``detections`` of the map fused from ``decoded`` (sent at ``poses``, sensed at
        ``t_senses``; default: at ``detections.t_sense``), each box moved towards the
        boxes those contributors uplinked (``config.refine``); unchanged when
        ``config.refine_boxes`` is off or no contributor sent boxes."""
        if not self.config.refine_boxes:
            return detections
        ages = None if t_senses is None else [t - detections.t_sense for t in t_senses]
        sent = uplinked_boxes(decoded, poses)
        return refine_boxes(detections, sent, self.config.refine, ages)

    def decode_heads(
        self, heads: dict[str, torch.Tensor], frame_pose: np.ndarray, t_sense: float
    ) -> Detections:
        """Boxes in the locale frame from the heads of the grid at ``frame_pose``."""
        return _to_locale(self.local_detections(heads), frame_pose, t_sense)

    def agent_detections(
        self, out: AgentOutput, frame_pose: np.ndarray, t_sense: float
    ) -> Detections:
        """One contributor's own boxes in the locale frame (its forward pass ``out``, its
        grid at ``frame_pose``): what ``decode_heads`` gives, reusing the boxes
        ``message`` already decoded for the uplink when it did."""
        if out.local is None:
            return self.decode_heads(out.heads, frame_pose, t_sense)
        return _to_locale(out.local, frame_pose, t_sense)

    def local_detections(self, heads: dict[str, torch.Tensor]) -> Detections:
        """Boxes in the grid's ground-aligned frame (what a contributor uplinks)."""
        cfg = self.config
        scores = torch.sigmoid(heads["cls"][0]).numpy().reshape(-1)  # (A*H*W,)
        keep = np.nonzero(scores > cfg.score_threshold)[0]
        if keep.size > 4 * cfg.max_detections:
            keep = keep[np.argsort(-scores[keep])[: 4 * cfg.max_detections]]
        # only the kept (anchor, cell) pairs are read: a whole-map argmax cost ~3 ms
        a, h, w = heads["cls"][0].shape
        anchor = torch.from_numpy(keep // (h * w))
        cell = torch.from_numpy(keep % (h * w))
        reg = heads["reg"][0].reshape(a, 7, h * w)[anchor, :, cell].numpy()
        direction = heads["dir"][0].reshape(a, 2, h * w)[anchor, :, cell].argmax(dim=1).numpy()
        kind = heads["kind"][0].reshape(a, -1, h * w)[anchor, :, cell].argmax(dim=1).numpy()
        boxes = anchor_ops.decode(reg, self._anchors.reshape(-1, 7)[keep], direction)
        kept = rotated_nms(boxes, scores[keep], cfg.nms_iou)[: cfg.max_detections]
        return Detections(
            boxes[kept].astype(np.float32),
            scores[keep][kept].astype(np.float32),
            kind[kept].astype(np.int8),
            0.0,
        )

    @torch.inference_mode()
    def warm_up(self) -> None:
        """One pass through every edge-side module, so first-call costs (lazy kernel
        selection, allocations) do not land in a measured update."""
        side = self.config.grid.out_size
        c = self.config.net.compressed_channels
        blank = codec.Decoded.from_dense(
            np.zeros((c, side, side), np.float32),
            np.ones((side, side), bool),
            np.zeros((len(self.config.anchors.yaws), side, side), np.float32),
        )
        agents = 2 * max(1, self.config.fusion_chunk) + 1  # full chunks and a remainder
        with torch.inference_mode():
            for _ in range(2):
                fused = self.fuse_decoded([blank] * agents, [np.eye(4)] * agents, np.eye(4))
                self.detect(fused, np.eye(4), 0.0)

    # ------------------------------------------------------------------ weights
    def save(self, path: str | Path, meta: dict | None = None) -> None:
        record = {**(meta or {}), "canvas": self.config.canvas}
        torch.save({"state_dict": self.state_dict(), "meta": record}, path)

    @classmethod
    def load(cls, path: str | Path = DEFAULT_WEIGHTS) -> WorldFusion:
        blob = load_checkpoint(path, "perception", "conductor train perception")

        def build() -> WorldFusion:
            meta = dict(blob.get("meta", {}))
            model = cls(PerceptionConfig(canvas=str(meta.get("canvas", "sensor"))))
            state = dict(blob["state_dict"])
            # Checkpoints from before the confidence term fuse with plain attention (β = 0).
            state.setdefault("confidence_weight", torch.tensor(0.0))
            model.load_state_dict(state)
            model.meta = meta
            return model.eval()

        return build_from(path, "perception", build)


def _to_locale(local: Detections, frame_pose: np.ndarray, t_sense: float) -> Detections:
    """Boxes of a grid's ground-aligned frame at ``frame_pose``, in the locale frame."""
    boxes = transform_boxes(ground_aligned(frame_pose), local.boxes).astype(np.float32)
    return Detections(boxes, local.scores, local.labels, t_sense)
