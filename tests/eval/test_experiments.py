"""Every experiment of the reproduction at a tiny size: shapes and invariants."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conductor.eval.experiments import EXPERIMENTS, experiment
from conductor.eval.experiments.cliff import crossing
from conductor.eval.experiments.report import write_report
from conductor.eval.experiments.result import gap_closure, seed_bootstrap_gap_closure
from conductor.eval.experiments.runner import run_experiments
from conductor.eval.experiments.size import Size
from conductor.sim.config import CAV_LIDAR, RSU_LIDAR
from conductor.sim.presets import LOCALE_A, LOCALE_B


def _coarse(cfg, max_cavs):
    return replace(
        cfg,
        traffic=replace(cfg.traffic, warmup_s=30.0, max_cavs=max_cavs),
        rsu_lidar=replace(RSU_LIDAR, channels=16, azimuth_steps=384),
        cav_lidar=replace(CAV_LIDAR, channels=16, azimuth_steps=384),
    )


TINY = Size(
    "tiny",
    frames_a=4,
    frames_b=4,
    sweep_locales=2,
    sweep_frames=3,
    random_repeats=1,
    selector_seeds=2,
    warmup=1,
    cliff_k=(0, 2, 4),
    selector_k=(0, 1, 4),
    ablation_k=4,
    beyond_k=(1,),
    controller_frames=16,
    slowdown_at=12,
    closedloop_seeds=1,
    closedloop_geometries=("ltap",),
    closedloop_cells=(("clear", 0),),
    closedloop_methods=("oracle",),
    oracle_seeds=1,
    oracle_delays_ms=(0, 3000),
    oracle_stale_delays_ms=(0, 3000),
    config_a=_coarse(LOCALE_A, 6),
    config_b=_coarse(LOCALE_B, 5),
    sweep_config=_coarse(LOCALE_B, 3),
)


@pytest.fixture(scope="module")
def cells_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cells")


@pytest.fixture(scope="module")
def results(cells_cache):
    return run_experiments(list(EXPERIMENTS), TINY, "paper-a10", cells_cache, workers=1)


def test_a_rerun_reads_the_closed_loops_finished_tasks_back(results, cells_cache, monkeypatch):
    from conductor.closedloop import matrix
    from conductor.eval.experiments.closed_loop import tasks

    kept = list((cells_cache / "closed-loop").glob("*.json"))
    assert len(kept) == sum(map(len, tasks(TINY)))  # every matrix and sweep task

    def never(task):
        raise AssertionError(f"{task} ran again")

    monkeypatch.setattr(matrix, "run_task", never)
    heard: list[tuple[str, int, int]] = []
    again = run_experiments(
        ["closed_loop"], TINY, "paper-a10", cells_cache, workers=1,
        on_progress=lambda *p: heard.append(p),
    )  # fmt: skip
    assert ("closed loop, read from the cache", len(kept), len(kept)) in heard
    assert again["closed_loop"].summary == results["closed_loop"].summary
    assert again["closed_loop"].rows == results["closed_loop"].rows


def test_the_controller_studies_compare_like_with_like(results):
    hind = results["controller_hindsight"]
    cells = {r["cell"] for r in hind.rows}
    assert {"joint", "joint-paper", "static-all", "fixed-0", "fixed-12", "fixed-all"} <= cells
    assert not any(r["best_fixed"] for r in hind.rows if not r["cell"].startswith("fixed"))
    best = [r for r in hind.rows if r["best_fixed"]]
    assert len(best) <= 1 and all(r["compliance"] >= 1.0 for r in best)
    assert all(abs(r["below_best"]) < 1e-12 for r in best)
    stress = results["network_stress"].summary
    # Once it has 5 deliveries, the adaptive target buys back a longer network tail.
    assert stress["stressed_network_deadline_mean_ms"] < stress["calm_network_deadline_mean_ms"]
    assert stress["stressed_fixed_deadline_mean_ms"] == pytest.approx(130.0)
    tenant = results["co_tenant"]
    errors = [r["cost_error"] for r in tenant.rows if r["policy"] == "joint"]
    assert len(errors) == 16 and max(errors[:12]) < 1e-9  # modelled times: an exact model
    assert errors[12] == pytest.approx(0.5 / 1.5)  # the first slowed update: a surprise
    assert errors[-1] < errors[12] / 2  # ... then absorbed


def test_the_closed_loop_reports_its_matrix_and_the_oracle_sweep(results):
    """The ego on a fresh Oracle world model succeeds; 3 s late it does not, so the
    sweep's success falls through 0.5 between the two delays."""
    cl = results["closed_loop"]
    assert cl.summary["ltap_clear_0_oracle_success"] == 1.0
    from conductor.closedloop.planner import DEFAULT_PLANNER, PlannerConfig

    # the report names the planner it ran and its confidence cut
    cut = PlannerConfig().min_track_score
    assert any(DEFAULT_PLANNER in n and f"below {cut}" in n for n in cl.notes)
    matrix_rows = [r for r in cl.rows if r["kind"] == "matrix"]
    assert matrix_rows and {r["planner"] for r in matrix_rows} == {DEFAULT_PLANNER}

    for planner, infix in ((DEFAULT_PLANNER, "oracle"), ("authors-stale", "oracle_stale")):
        sweep = {
            r["delay_ms"]: r["success"]
            for r in cl.rows
            if r["kind"] == "oracle-sweep" and r["planner"] == planner
        }
        assert sweep == {0: 1.0, 3000: 0.0}
        assert 0.0 < cl.summary[f"ltap_{infix}_inflection_ms"] < 3000.0
        assert cl.paper[f"ltap_{infix}_inflection_ms"] == 300.0


def test_the_closed_loops_tasks_carry_its_world_lattice_and_planner():
    from conductor.eval.experiments.closed_loop import tasks

    matrix, sweep = tasks(TINY)
    assert {(t.world, t.lattice) for t in matrix} == {("ideal", False)}
    matrix, sweep = tasks(replace(TINY, closedloop_world="realistic", closedloop_lattice=True))
    assert matrix and sweep
    assert {(t.world, t.lattice) for t in matrix} == {("realistic", True)}
    assert {t.world for t in sweep} == {"realistic"}  # the Oracle needs no lattice
    default_sweep_planners = {t.planner for t in sweep}
    matrix, sweep = tasks(replace(TINY, closedloop_planner="signal-aware-cv-stale"))
    assert {t.planner for t in matrix} == {"signal-aware-cv-stale"}
    assert {t.planner for t in sweep} == default_sweep_planners  # each sweep keeps its own


@pytest.mark.parametrize(
    "change",
    [
        {"closedloop_planner": "sgnal-aware-cv"},
        {"closedloop_methods": ("late", "jiont")},
        {"closedloop_geometries": ("roundabout",)},
        {"closedloop_cells": (("foggy", 4),)},
        {"closedloop_cells": (("clear", -1),)},
        {"closedloop_world": "mars"},
        {"closedloop_box_refine": "sometimes"},
        {"box_refine": "sometimes"},
        {"closedloop_encoder_dtype": "int8"},
    ],
)
def test_a_size_naming_what_no_closed_loop_run_can_do_is_refused_when_built(change):
    from conductor.core.errors import ConfigError

    with pytest.raises(ConfigError, match="Size 'tiny'"):
        replace(TINY, **change)


def test_the_open_loop_runs_the_refinement_its_size_names(tmp_path):
    """``box_refine`` reaches the scenarios: with "off" the contributors uplink no boxes
    and the edge's boxes are the fused map's own; the encodings are cached apart."""
    from conductor.eval.edge_setup import shipped_perception
    from conductor.eval.experiments.cells import CellSpec, encode_scenario, run_cell

    sizes = {mode: replace(TINY, frames_a=2, box_refine=mode) for mode in ("on", "off")}
    scenarios = {mode: size.locale_a() for mode, size in sizes.items()}
    assert all(sc.box_refine == mode for mode, sc in scenarios.items())
    assert all(s.box_refine == "off" for s in sizes["off"].sweep() + sizes["off"].locale_b())
    assert scenarios["on"].key != scenarios["off"].key
    frames = {mode: encode_scenario(sc, tmp_path) for mode, sc in scenarios.items()}
    model = shipped_perception(scenarios["on"].world)
    boxes = {
        mode: sum(len(model.decode(m.payload).boxes) for f in fr for m in f.messages)
        for mode, fr in frames.items()
    }
    assert boxes["on"] > 0 and boxes["off"] == 0
    assert len(list(tmp_path.iterdir())) == 2  # one cached encoding each
    assert model.config.refine_boxes  # the shipped model itself kept its options
    for sc in scenarios.values():  # each cell replays its own cached encoding
        assert len(run_cell(CellSpec(sc, "static-all"), tmp_path).rows) == 2
    assert len(list(tmp_path.iterdir())) == 2


def test_the_hindsight_reference_is_the_best_compliant_fixed_configuration():
    from conductor.eval.experiments.controller_hindsight import best_compliant

    figures = {"fixed-0": (1.0, 0.70), "fixed-4": (1.0, 0.90), "fixed-8": (0.99, 0.95)}
    assert best_compliant(figures) == "fixed-4"  # fixed-8 recalls more but misses updates
    figures["fixed-6"] = (1.0, float("nan"))  # nothing occluded to find: no reference
    assert best_compliant(figures) == "fixed-4"
    assert best_compliant({"fixed-12": (0.5, 0.99)}) is None


def test_every_experiment_returns_rows_and_a_summary(results):
    assert set(results) == set(EXPERIMENTS)
    for name, res in results.items():
        assert res.name == name and res.rows, name
        assert all(isinstance(v, float) for v in res.summary.values()), name
        assert set(res.paper) <= set(res.summary), name


def test_compliance_and_recall_lie_in_the_unit_interval(results):
    for row in results["cross_scale_compliance"].rows:
        assert 0.0 <= row["compliance"] <= 1.0
    for row in results["mechanism_ablation"].rows:
        assert 0.0 <= row["envelope"] <= 1.0
        assert 0.0 <= row["recall"] <= 1.0
    for row in results["network_sensitivity"].rows:
        assert 0.0 <= row["compliance"] <= 1.0


def test_oracle_recalls_at_least_as_much_as_random_on_the_same_frames(results):
    rows = results["selector_quality"].rows
    by = {(r["selector"], r["k_cav"]): r["recall"] for r in rows}
    for k in TINY.selector_k:
        assert by[("oracle", k)] >= by[("random", k)] - 1e-9
    # With no CAV every selector fuses the RSU alone: one and the same result.
    assert by[("oracle", 0)] == pytest.approx(by[("random", 0)])
    assert by[("occlusion-aware", 0)] == pytest.approx(by[("random", 0)])


def test_selector_quality_pools_the_locale_b_seeds(results):
    summary = results["selector_quality"].summary
    assert summary["locale_b_seeds"] == TINY.selector_seeds
    checked = 0
    for key in ("gap_closed_k4", "eq2_gap_closed_k4", "shadow_gap_closed_k4"):
        assert key.replace("_k4", "_hidden_k4") in summary  # the point-count flag too
        pooled = summary[key]
        if not np.isfinite(pooled):
            continue
        # Resamples that draw both seeds reproduce the pooled closure, so the 90 %
        # interval is finite and holds it; the per-seed range is ordered.
        low, high = summary[f"{key}_ci_lo"], summary[f"{key}_ci_hi"]
        assert low <= pooled <= high
        low, high = summary[f"{key}_seed_min"], summary[f"{key}_seed_max"]
        assert low <= high
        checked += 1
    assert checked >= 1  # the tiny locale-b seeds do have a random -> oracle gap
    for row in results["selector_quality"].rows:  # no RSU return: a subset's recall
        h = row["rsu_hidden_recall"]
        assert np.isnan(h) or 0.0 <= h <= 1.0


def test_aoi_decomposition_sums_to_the_total(results):
    dec = [r for r in results["aoi"].rows if r["part"] == "decomposition"]
    assert {r["policy"] for r in dec} == {"static-all", "prediction-only", "joint", "joint-paper"}
    for r in dec:
        terms = sum(r[f"{t}_ms"] for t in experiment("aoi").TERMS)
        assert terms == pytest.approx(r["aoi_mean_ms"], rel=1e-9)


def test_cliff_grows_with_k_and_its_fusion_follows_the_profile(results):
    rows = results["deadline_cliff"].rows
    ks = [r["k_cav"] for r in rows]
    assert ks == sorted(ks) and len(ks) >= 2
    # Static fusion of more CAVs costs more, and the updates' age follows: the cliff's
    # shape (the AoI through the network draws of the messages each update fused).
    fuse = [r["fuse_ms"] for r in rows]
    assert fuse == sorted(fuse) and fuse[-1] > fuse[0]
    assert rows[-1]["aoi_mean_ms"] > rows[0]["aoi_mean_ms"]
    assert rows[-1]["edge_mean_ms"] > rows[0]["edge_mean_ms"]


def test_prediction_sources_partition_the_scored_forecasts(results):
    rows = results["prediction_by_source"].rows
    assert [r["source"] for r in rows] == ["fresh", "cached", "linear", "stationary"]
    for r in rows:
        for h in ("1s", "3s", "5s"):
            assert r[f"n_{h}"] <= r["n"]
            if r[f"n_{h}"]:
                assert r[f"fde_{h}"] >= 0.0 and r[f"ade_{h}"] >= 0.0


def test_loss_only_lengthens_the_aoi_tail(results):
    res = results["network_sensitivity"]
    assert {r["policy"] for r in res.rows} == {"joint", "joint-paper"}  # side by side
    for policy in ("joint", "joint-paper"):
        rows = {r["variant"]: r for r in res.rows if r["policy"] == policy}
        assert rows["prr=0.85"]["aoi_p95_ms"] >= rows["prr=1.00"]["aoi_p95_ms"] - 1e-9
        assert rows["mbs-40"]["aoi_p95_ms"] > rows["mbs-9"]["aoi_p95_ms"]
    assert "joint-paper_unicast_aoi_p95_ms" in res.summary and "unicast_aoi_p95_ms" in res.summary


def test_beyond_one_locale_reports_every_sweep_locale(results):
    res = results["selection_beyond_one_locale"]
    assert {r["locale"] for r in res.rows} == {s.name for s in TINY.sweep()}
    k = TINY.beyond_k[0]
    assert res.summary[f"stable_locales_k{k}"] + res.summary[f"unstable_locales_k{k}"] == len(
        res.rows
    )


def test_report_writes_markdown_csv_png_and_json(results, tmp_path):
    path = write_report(results, tmp_path, {"size": "tiny"})
    text = path.read_text()
    for res in results.values():
        assert res.title in text
        assert (tmp_path / f"{res.name}.csv").exists()
        assert (tmp_path / f"{res.name}.png").exists()
    assert (tmp_path / "results.json").exists()
    # the closed loop's Oracle-sweep rows name their delay in the markdown table too
    # (its first rows, the matrix's, have no delay column)
    table = text.split(f"## {results['closed_loop'].title}")[1]
    header = next(line for line in table.splitlines() if line.startswith("| kind |"))
    assert "delay_ms" in header and "planner" in header
    sweep_rows = [line for line in table.splitlines() if line.startswith("| oracle-sweep |")]
    assert sweep_rows and all("3000" in r or "| 0 |" in r for r in sweep_rows)


def test_crossing_and_gap_closure_by_hand():
    assert crossing(np.array([0, 10, 20]), np.array([200.0, 280.0, 320.0])) == pytest.approx(15.0)
    assert np.isnan(crossing(np.array([0, 10]), np.array([100.0, 200.0])))
    assert gap_closure(0.354, 0.283, 0.365) == pytest.approx(0.8659, abs=1e-3)
    assert np.isnan(gap_closure(0.3, 0.3, 0.3))


def test_seed_bootstrap_interval_by_hand():
    rng = np.random.default_rng(0)
    same = np.array([0.5, 0.5, 0.5])
    # Seeds that all close the same share: every resample closes it, whatever the weights.
    lo, hi = seed_bootstrap_gap_closure(
        np.full(3, 0.75), same, np.ones(3), np.array([1.0, 5.0, 2.0]), rng
    )
    assert lo == pytest.approx(0.5) and hi == pytest.approx(0.5)
    # One seed closes all of its gap, the other none: the interval spans both ends,
    # and the pooled closure (weights 1 : 1) lies inside it.
    sel, rnd, orc = np.array([1.0, 0.5]), np.array([0.5, 0.5]), np.array([1.0, 1.0])
    lo, hi = seed_bootstrap_gap_closure(sel, rnd, orc, np.ones(2), rng, level=0.99)
    assert lo == pytest.approx(0.0) and hi == pytest.approx(1.0)
    assert lo <= gap_closure(0.75, 0.5, 1.0) <= hi
    # A seed without ground truth weighs nothing; no gap anywhere gives NaN.
    lo, hi = seed_bootstrap_gap_closure(same, same, same, np.ones(3), rng)
    assert np.isnan(lo) and np.isnan(hi)
    lo, hi = seed_bootstrap_gap_closure(same, same, same, np.zeros(3), rng)
    assert np.isnan(lo) and np.isnan(hi)


def test_unknown_experiment_is_a_clear_error():
    from conductor.core.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown experiment"):
        experiment("figure-99")


def test_fig7_draws_a_bar_per_cell_and_method_with_its_min_ttc_and_the_papers_value():
    import matplotlib.pyplot as plt

    from conductor.eval.experiments.figures import _fig7
    from conductor.eval.experiments.result import ExperimentResult

    def row(vis, load, method, success, ttc):
        return {"kind": "matrix", "geometry": "scp", "visibility": vis, "load": load,
                "method": method, "success": success, "min_ttc_median_s": ttc}  # fmt: skip

    rows = [
        row("clear", 4, "late", 1.0, 1.8), row("clear", 4, "joint", 0.9, float("inf")),
        row("occluded", 12, "late", 0.5, 0.7), row("occluded", 12, "joint", 0.8, 1.2),
        {"kind": "matrix", "geometry": "ltap", "visibility": "clear", "load": 4,
         "method": "late", "success": 0.1, "min_ttc_median_s": 9.9},
    ]  # fmt: skip
    res = ExperimentResult("closed_loop", "t", rows, {}, {"scp_occluded_12_joint_success": 0.9})
    fig, ax = plt.subplots()
    _fig7(res, ax, "scp")
    heights = sorted(round(p.get_height(), 2) for p in ax.patches)
    assert heights == [0.5, 0.8, 0.9, 1.0]  # this geometry's four bars only
    assert sorted(t.get_text() for t in ax.texts) == ["0.7", "1.2", "1.8", "–"]
    (paper,) = ax.collections  # the one value the paper states here
    assert paper.get_segments()[0][0][1] == 0.9
    plt.close(fig)


def test_table6_is_each_geometrys_occluded_stressed_cell_and_the_pooled_cmp_row():
    from conductor.closedloop.matrix import Task
    from conductor.eval.experiments.closed_loop import _table6

    size = replace(
        TINY,
        closedloop_geometries=("ltap", "scp", "overtake"),
        closedloop_cells=(("clear", 12), ("occluded", 4), ("occluded", 12)),
        closedloop_methods=("joint", "cmp"),
    )

    def run(method, success, ttc):
        return {"method": method, "success": success, "collision": not success,
                "false_brakes": 0, "mean_speed": 10.0, "reference_speed": 10.0,
                "min_ttc_s": ttc, "aoi_p95_ms": 250.0, "threat_first_known_s": 0.5,
                "seed": 0}  # fmt: skip

    matrix, runs = [], []
    for g in size.closedloop_geometries:
        for vis, load in size.closedloop_cells:
            stressed = (vis, load) == ("occluded", 12)
            matrix.append(Task(g, vis, load, 0, size.closedloop_methods))
            cmp_ok = stressed and g == "ltap"  # the arm succeeds in LTAP/OD's only
            runs.append([run("joint", stressed, 2.0), run("cmp", cmp_ok, 0.4)])
    rows = _table6(size, matrix, runs)
    assert [(r["geometry"], r["method"]) for r in rows] == [
        ("ltap", "joint"), ("ltap", "cmp"), ("scp", "joint"), ("scp", "cmp"),
        ("overtake", "joint"), ("overtake", "cmp"), ("ltap+scp", "cmp"),
    ]  # fmt: skip
    assert all(r["load"] == 12 for r in rows)
    assert [r["success"] for r in rows if r["method"] == "joint"] == [1.0, 1.0, 1.0]
    pooled = rows[-1]
    assert pooled["success"] == 0.5 and pooled["runs"] == 2 and pooled["paper_success"] == 0.48
    assert rows[2]["paper_success"] == 0.9 and rows[2]["paper_min_ttc_s"] == 2.0


def test_a_results_further_tables_are_printed_whole_and_kept_in_the_json(tmp_path):
    import json

    from conductor.eval.experiments.result import ExperimentResult

    rows = [{"i": i} for i in range(45)]
    res = ExperimentResult("demo", "Demo", rows, {}, tables={"Every row": rows})
    text = write_report({"demo": res}, tmp_path, {}).read_text()
    assert "| … 5 more rows in the CSV |" in text  # the rows themselves are cut at 40
    table = text.split("### Every row", 1)[1]
    assert "| 44 |" in table and "more rows" not in table
    blob = json.loads((tmp_path / "results.json").read_text())
    assert blob["results"]["demo"]["tables"]["Every row"][44] == {"i": 44}
