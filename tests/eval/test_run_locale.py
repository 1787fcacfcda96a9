import numpy as np

from conductor.control.cost_model import PAPER_A10
from conductor.control.policy import policy
from conductor.edge.pipeline import EdgePipeline
from conductor.eval.encoded import encode_frames
from conductor.eval.run_locale import run_frames, summarize, write_log
from conductor.network.aoi import AoIModel


def test_run_logs_every_update_with_aoi_terms(scene, tmp_path):
    frames, _, model, predictor = scene
    pipe = EdgePipeline(model, predictor, PAPER_A10, policy("joint"))
    rows = run_frames(pipe, encode_frames(model, frames), AoIModel(), np.random.default_rng(0))
    assert len(rows) == len(frames)
    for r in rows:
        expected = (
            r.aoi_backbone_ms
            + r.aoi_uplink_ms
            + r.edge_ms
            + r.aoi_serdes_ms
            + r.aoi_downlink_ms
            + r.aoi_consume_ms
            + r.aoi_drop_ms
        )
        assert abs(r.aoi_ms - expected) < 1e-6 and r.aoi_serdes_ms == 6.0
        assert r.fresh + r.cached + r.linear + r.stationary == r.tracks
    s = summarize(rows, 130.0)
    assert 0 <= s["compliance_pct"] <= 100 and s["updates"] == len(frames)
    path = tmp_path / "log.csv"
    write_log(rows, path)
    assert path.read_text().count("\n") == len(rows) + 1
