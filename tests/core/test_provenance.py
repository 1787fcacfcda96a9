import json
from datetime import date

from conductor.core.provenance import provenance


def test_provenance_names_date_machine_and_threads():
    p = json.loads(json.dumps(provenance()))  # what a benchmark writes
    assert p["date"] == date.today().isoformat()
    assert p["machine"] and p["cpus"] >= 1 and p["torch_threads"] >= 1
