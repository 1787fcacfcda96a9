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
