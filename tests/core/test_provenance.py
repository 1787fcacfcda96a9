import json
from datetime import date

from conductor.core.provenance import provenance, write_figures


def test_provenance_names_date_machine_and_threads():
    before = date.today().isoformat()
    p = json.loads(json.dumps(provenance()))  # what a benchmark writes
    after = date.today().isoformat()  # the call may straddle midnight
    assert p["date"] in {before, after}
    assert p["machine"] and p["cpus"] >= 1 and p["torch_threads"] >= 1 and p["blas_threads"] >= 0


def test_write_figures_puts_provenance_first_and_writes_json(tmp_path):
    path = tmp_path / "bench.json"
    out = write_figures(path, {"rows": [{"k": 1, "ms": 0.5}]})
    assert list(out)[:5] == ["date", "machine", "cpus", "torch_threads", "blas_threads"]
    assert json.loads(path.read_text()) == out
    assert write_figures(None, {"x": 1.0})["x"] == 1.0  # no path: nothing written
