import math

import pytest

from conductor.closedloop.matrix import Task, cell_figures, run_matrix
from conductor.core.errors import ConfigError


def _summary(
    seed, success, collision=False, false_brakes=0, speed=6.0, ttc=2.0, aoi=150.0, distractor=0
):
    return {
        "distractor_brakes": distractor,
        "seed": seed,
        "success": success,
        "collision": collision,
        "false_brakes": false_brakes,
        "mean_speed": speed,
        "reference_speed": 7.0,
        "min_ttc_s": ttc,
        "aoi_p95_ms": aoi,
        "threat_first_known_s": 1.0,
    }


def test_cell_figures_count_each_failure_mode():
    runs = [
        _summary(0, True),
        _summary(1, False, collision=True, ttc=0.0),
        _summary(2, False, false_brakes=3, distractor=2),
        _summary(3, False, speed=3.0, ttc=math.inf, aoi=None),
    ]
    fig = cell_figures(runs)
    assert fig["success"] == 0.25 and fig["runs"] == 4
    assert (fig["collisions"], fig["false_brake_runs"], fig["slow_runs"]) == (1, 1, 1)
    assert fig["distractor_brake_runs"] == 1
    assert fig["min_ttc_median_s"] == 2.0 and fig["min_ttc_worst_s"] == 0.0
    # one near miss among conflict-free runs is the cell's worst, not its median
    calm = cell_figures([_summary(s, True, ttc=math.inf) for s in range(3)] + runs[1:2])
    assert calm["min_ttc_median_s"] == math.inf and calm["min_ttc_worst_s"] == 0.0
    assert fig["aoi_p95_median_ms"] == 150.0 and fig["seeds"] == [0, 1, 2, 3]


def test_the_matrix_returns_each_tasks_runs_in_task_order_whatever_the_workers():
    tasks = [
        Task("ltap", "clear", 0, seed, ("oracle",), oracle_delay_ms=delay)
        for seed, delay in ((0, 0.0), (1, 5000.0))
    ]
    done = []
    results = run_matrix(tasks, workers=2, on_done=lambda t, r: done.append(t.seed))
    assert done == [0, 1]
    assert [r[0]["seed"] for r in results] == [0, 1]
    assert results[0][0]["success"] and results[1][0]["collision"]  # 5 s late: blind
    assert results == run_matrix(tasks, workers=1)
    with pytest.raises(ConfigError):
        run_matrix(tasks, workers=0)


def test_a_cached_matrix_resumes_from_the_tasks_an_earlier_run_finished(tmp_path, monkeypatch):
    import numpy as np

    from conductor.closedloop import matrix, task_cache

    ran = []

    def fake(task):
        ran.append(task.seed)
        if task.seed == 2 and len(ran) == 3:
            raise KeyboardInterrupt  # the first run stops at its third task
        return [{**_summary(task.seed, True, ttc=math.inf), "method": m,
                 "mean_speed": np.float64(6.5), "collision": np.bool_(False)}
                for m in task.methods]  # fmt: skip

    monkeypatch.setattr(matrix, "run_task", fake)
    tasks = [Task("ltap", "clear", 4, s, ("late", "joint")) for s in range(4)]
    with pytest.raises(KeyboardInterrupt):
        run_matrix(tasks, cache_dir=tmp_path)
    assert ran == [0, 1, 2] and len(list(tmp_path.glob("*.json"))) == 2
    heard: list[int] = []
    done = run_matrix(tasks, cache_dir=tmp_path, on_cached=heard.append)
    assert ran == [0, 1, 2, 2, 3]  # only the tasks not yet finished run again
    assert heard == [2]  # the two the first run finished were read back
    assert [[r["method"] for r in runs] for runs in done] == [["late", "joint"]] * 4
    assert done[0][0]["min_ttc_s"] == math.inf and done[0][0]["mean_speed"] == 6.5
    # every task cached: no worker pool starts, nothing runs
    assert run_matrix(tasks, workers=2, cache_dir=tmp_path) == done and len(ran) == 5
    # another option of the same cell and seed is another task; a damaged entry is a miss
    other = [Task("ltap", "clear", 4, 0, ("late", "joint"), planner="authors")]
    run_matrix(other, cache_dir=tmp_path)
    assert ran[-1] == 0
    task_cache.entry_path(tmp_path, tasks[1]).write_text('{"key": "x", "runs": [')
    run_matrix(tasks[:2], cache_dir=tmp_path)
    assert ran[-1] == 1 and ran.count(1) == 2
    # and an entry written by other code is never read
    monkeypatch.setattr(task_cache, "package_hash", lambda: "changed")
    run_matrix(tasks[:1], cache_dir=tmp_path)
    assert ran.count(0) == 3
