import numpy as np

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import policy
from conductor.edge.pipeline import EdgePipeline
from conductor.eval.metrics import centre_recall
from conductor.eval.run_locale import run_frames, summarize, write_log
from conductor.network.aoi import AoIModel
from conductor.perception.encoded import encode_frames


def test_run_logs_every_update_with_aoi_terms(scene, tmp_path):
    frames, _, model, predictor = scene
    pipe = EdgePipeline(model, predictor, PAPER_A10, policy("joint"))
    rows = run_frames(pipe, encode_frames(model, frames), AoIModel(), np.random.default_rng(0))
    assert 1 <= len(rows) <= len(frames)  # a cycle whose RSU packet is lost publishes nothing
    for r in rows:
        # The AoI is at least the age of the fused inputs when the edge finished with them.
        assert r.aoi_ms >= r.aoi_backbone_ms + r.aoi_uplink_ms + r.edge_ms
        assert 0 <= r.aoi_consume_ms < 50.0 and r.aoi_serdes_ms == 6.0
        assert r.fresh + r.cached + r.linear + r.stationary == r.tracks
    s = summarize(rows, 130.0)
    assert 0 <= s["compliance_pct"] <= 100 and s["updates"] == len(rows)
    path = tmp_path / "log.csv"
    write_log(rows, path)
    assert path.read_text().count("\n") == len(rows) + 1


def test_centre_recall_splits_line_of_sight_and_point_count_flags(scene):
    from dataclasses import replace

    frame = scene[0][0]
    gt = frame.gt
    m = len(gt.ids)
    assert m >= 3
    boxes = np.zeros_like(gt.boxes)
    boxes[:, 0] = np.arange(m) * 10.0 - 5.0 * m  # spread out along x, inside the grid
    boxes[:, 3:6] = (4.5, 1.9, 1.6)
    occluded = np.zeros(m, bool)
    occluded[:2] = True  # objects 0 and 1: line of sight blocked
    hidden = np.zeros(m, bool)
    hidden[1] = True  # object 1 also gives the RSU no return
    gt = replace(
        gt,
        boxes=boxes,
        in_locale=np.ones(m, bool),
        visible_points=np.full_like(gt.visible_points, 5),
        rsu_occluded=occluded,
        rsu_occluded_points=hidden,
    )
    frame = replace(frame, gt=gt)
    found = boxes[[0, 2]] + np.array([1.0, 0.5, 0, 0, 0, 0, 0], np.float32)  # 1.1 m off
    total, occ, hid, n, n_occ, n_hid = centre_recall(found, frame, half_extent=1e3)
    assert (n, n_occ, n_hid) == (m, 2, 1)
    assert total == 2 / m and occ == 0.5 and hid == 0.0
    none = centre_recall(np.zeros((0, 7)), frame, half_extent=1e3)
    assert none[:3] == (0.0, 0.0, 0.0)
