"""The command line: one-line errors with exit status 2, tables, JSON, pictures."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from conductor.cli import main
from conductor.closedloop.planner import PlannerConfig

SMALL = """
[traffic]
warmup_s = 20.0
[rsu_lidar]
channels = 16
azimuth_steps = 256
[cav_lidar]
channels = 16
azimuth_steps = 256
"""


@pytest.fixture
def small_toml(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL)
    return path


def _one_line_error(capsys, argv, fragment):
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own checks (choices, types)
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert fragment in err
    return err


def test_unknown_preset(capsys):
    err = _one_line_error(capsys, ["simulate", "--preset", "locale-z", "--stats"], "locale-z")
    assert "choose from 'locale-a', 'locale-b', 'sweep'" in err


def test_negative_duration(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--seconds", "-1", "--stats"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "number >= 0" in err and "\n" not in err


def test_precision_outside_the_unit_interval(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", "detection", "--precision", "1.5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "within [0, 1]" in err and "\n" not in err


def test_nothing_to_do(capsys):
    _one_line_error(capsys, ["simulate", "--preset", "locale-a"], "nothing to do")


def test_unwritable_output_folder(capsys, tmp_path, small_toml):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    _one_line_error(
        capsys,
        [
            "simulate",
            "--seconds",
            "0.1",
            "--config",
            str(small_toml),
            "--world",
            "ideal",
            "--out",
            str(blocker / "x"),
        ],
        "cannot write",
    )
    _one_line_error(capsys, ["simulate", "--seconds", "0.1", "--out", str(blocker)], "not a folder")


def test_bad_config_override(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[traffic]\nspeed = 3\n")
    _one_line_error(capsys, ["simulate", "--stats", "--config", str(bad)], "unknown key")


def test_simulate_record_view_and_json(capsys, tmp_path, small_toml):
    out = tmp_path / "rec"
    stats = tmp_path / "stats.json"
    argv = [
        "simulate",
        "--preset",
        "locale-b",
        "--seconds",
        "0.3",
        "--seed",
        "2",
        "--config",
        str(small_toml),
        "--world",
        "ideal",  # the small LiDAR: the realistic world's Pandar64 needs 64 channels
        "--out",
        str(out),
        "--stats",
        "--json",
        str(stats),
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "cooperating agents N, mean" in printed and "RSU occlusion" in printed
    payload = json.loads(stats.read_text())
    assert payload["summary"]["frames"] == 3
    assert 0 <= payload["summary"]["rsu_occlusion_pct"] <= 100
    png = tmp_path / "bev.png"
    assert main(["view", str(out), "--frame", "2", "--out", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # A damaged frame is reported in one line, not a traceback.
    frame = out / "frames" / "000001.npz"
    frame.write_bytes(b"not a zip")
    _one_line_error(capsys, ["view", str(out), "--frame", "1", "--out", str(png)], "corrupt")
    _one_line_error(capsys, ["view", str(tmp_path), "--frame", "0"], "not a recording")


def test_sweep_simulates_several_locales(capsys, tmp_path, small_toml):
    stats = tmp_path / "sweep.json"
    argv = [
        "simulate",
        "--preset",
        "sweep",
        "--locales",
        "2",
        "--seconds",
        "0.2",
        "--lidar",
        "rsu",
        "--config",
        str(small_toml),
        "--world",
        "ideal",
        "--json",
        str(stats),
    ]
    assert main(argv) == 0
    payload = json.loads(stats.read_text())
    assert len(payload["locales"]) == 2 and payload["summary"]["frames"] == 4
    _one_line_error(
        capsys, ["simulate", "--preset", "locale-a", "--locales", "2", "--stats"], "only applies"
    )


def test_eval_tracking_prints_mota_per_sequence(capsys, tmp_path):
    out = tmp_path / "trk.json"
    assert main(["eval", "tracking", "--seconds", "1", "--seeds", "3,4", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "MOTA" in printed and "locale-a-s3" in printed
    figures = json.loads(out.read_text())
    rows = figures["sequences"]
    assert len(rows) == 2 and all(-1.0 <= r["mota"] <= 1.0 for r in rows)
    assert figures["tracker_gate"] == "time" and figures["tracker_confirm"] == "streak"
    assert figures["tracker_lateral"] == "ellipse"
    _one_line_error(capsys, ["eval", "tracking", "--seeds", "x"], "--seeds")
    _one_line_error(capsys, ["eval", "tracking", "--tracker-gate", "wide"], "--tracker-gate")
    _one_line_error(capsys, ["eval", "nothing"], "invalid choice: 'nothing'")


def test_network_table_and_bad_tables(capsys, tmp_path):
    out = tmp_path / "net.json"
    assert main(["network", "table", "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "36.50" in printed and "0.372" in printed
    assert "uplink" in json.loads(out.read_text())
    bad = tmp_path / "bad.csv"
    bad.write_text("n,payload_bytes,mean_ms,p95_ms,prr\n4,1000,10,9,0.9\n")
    _one_line_error(capsys, ["network", "table", "--table", str(bad)], "mean < p95")
    _one_line_error(capsys, ["network", "calibrate", "--backend", "omnet"], "--backend")
    _one_line_error(capsys, ["network", "calibrate", "--n", "4,x"], "--n must be integers")


def test_the_readme_demo_runs_through_the_installed_command(tmp_path):
    """What ``make demo`` runs, a second long, through the installed entry point."""
    exe = Path(sys.executable).parent / "conductor"
    out = tmp_path / "demo"
    summary_json = tmp_path / "demo.json"
    argv = [str(exe), "demo", "--out", str(out), "--seconds", "1", "--json", str(summary_json)]
    argv += ["--hindsight"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "static-all" in done.stdout and "joint" in done.stdout
    assert (out / "bev.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "joint.csv").read_text().count("\n") >= 2
    summary = json.loads(summary_json.read_text())
    assert summary == json.loads((out / "summary.json").read_text())
    joint, static = summary["policies"]["joint"], summary["policies"]["static-all"]
    assert joint["updates"] >= 5 and static["updates"] >= 5
    assert joint["k_cav_mean"] < static["k_cav_mean"]  # Joint filters, Static-all fuses all
    assert summary["threads"] == 2 and summary["timing"] == "modelled"
    assert summary["profile"] == "paper-a10" and "joint-paper" in summary["policies"]
    assert "stage times modelled from paper-a10" in " ".join(done.stdout.split())
    hind = summary["hindsight"]  # --hindsight: fixed K_cav runs beside the controller
    fixed = hind["fixed"]
    assert {"fixed-0", "static-all"} <= set(fixed) and hind["best_fixed"] in fixed
    assert fixed[hind["best_fixed"]]["compliance_pct"] == 100.0
    ref = fixed[hind["best_fixed"]]["det_rsu_occluded_recall"]
    assert hind["shortfall"]["joint"] == pytest.approx(ref - joint["det_rsu_occluded_recall"])
    assert "below the best compliant fixed K_cav" in done.stdout


def test_the_demo_refuses_to_plan_an_a10_on_this_machines_clock(capsys):
    assert main(["demo", "--timing", "measured", "--seconds", "1"]) == 2
    assert "--profile local" in capsys.readouterr().err


def test_help_names_every_choice_and_default(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "{static-all,random,oracle," in text and "{measured,modelled}" in text
    assert "(default: joint)" in text and "(default: 130.0)" in text
    assert "`" not in text


@pytest.mark.slow
def test_run_writes_a_per_update_log(tmp_path, capsys):
    log = tmp_path / "run.csv"
    argv = ["run", "--preset", "locale-b", "--seconds", "0.5", "--log", str(log)]
    assert main(argv) == 0
    assert log.read_text().count("\n") >= 3
    _one_line_error(capsys, ["run", "--policy", "greedy"], "invalid choice: 'greedy'")


def test_the_realistic_world_simulates_records_and_reads_back(capsys, tmp_path):
    small = tmp_path / "small.toml"
    small.write_text(SMALL.replace("channels = 16", 'channels = 16\nvertical_layout = "uniform"'))
    out = tmp_path / "rec"
    argv = ["simulate", "--preset", "locale-a", "--seconds", "0.2", "--world", "realistic",
            "--config", str(small), "--out", str(out), "--stats"]  # fmt: skip
    assert main(argv) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["sensor_effects"]["model"] == "realistic"
    assert meta["config"]["vehicle_shapes"] == "detailed"
    from conductor.sim.recording import Recording

    frame = Recording(out).frame(1)
    cavs = [s for s in frame.agents[1:]]
    assert cavs and all(s.localized is not None for s in cavs)
    assert any(s.cloud.t_sense < frame.t for s in cavs)  # unsynchronised sweeps
    capsys.readouterr()
    _one_line_error(capsys, ["simulate", "--world", "dreamy"], "invalid choice: 'dreamy'")
    # the realistic world's 64-channel layout refuses a 16-channel override, in one line
    _one_line_error(capsys, ["simulate", "--seconds", "0.1", "--world", "realistic", "--stats",
                             "--config", str(tmp_path / "small.toml").replace("small", "no")],
                    "no.toml")  # fmt: skip
    plain = tmp_path / "plain.toml"
    plain.write_text(SMALL)
    _one_line_error(capsys, ["simulate", "--seconds", "0.1", "--world", "realistic", "--stats",
                             "--config", str(plain)], "64 channels")  # fmt: skip


def test_a_warm_start_keeps_the_whole_training_chain_on_record(tmp_path):
    from conductor.cli.train import warm_start_record

    first = {"minutes": 85.0, "steps": 3329, "seed": 0}
    second = {
        **first,
        "steps": 3100,
        "seed": 1,
        "init": warm_start_record(first, tmp_path / "a.pt"),
    }
    record = warm_start_record(second, tmp_path / "b.pt")
    assert record["from"] == "b.pt"
    assert [(c["file"], c["steps"], c["seed"]) for c in record["chain"]] == [
        ("a.pt", 3329, 0),
        ("b.pt", 3100, 1),
    ]


@pytest.mark.parametrize("world", ["ideal", "realistic"])
def test_closedloop_run_writes_its_log_and_summary(tmp_path, capsys, world):
    out = tmp_path / "cl"
    assert main(["closedloop", "run", "--load", "0", "--seed", "2", "--out", str(out),
                 "--no-animation", "--world", world,
                 "--json", str(tmp_path / "s.json")]) == 0  # fmt: skip
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["world"] == world
    assert summary["min_track_score"] == PlannerConfig.min_track_score
    assert summary["success"] is True and summary["collision"] is False
    assert summary["threat_first_known_s"] <= summary["first_brake_s"]
    log = (out / "ltap-clear-0-oracle-s2.csv").read_text().splitlines()
    assert log[0].startswith("t,ego_s,ego_speed,accel,brake")
    assert len(log) == summary["ticks"] + 1
    assert "success" in capsys.readouterr().out


def test_closedloop_bad_matrix_options_are_one_line_errors(capsys):
    _one_line_error(capsys, ["closedloop", "matrix", "--methods", "late,psychic"], "psychic")
    _one_line_error(capsys, ["closedloop", "matrix", "--visibilities", "foggy"], "foggy")
    _one_line_error(capsys, ["closedloop", "matrix", "--loads", "40"], "load")
    _one_line_error(capsys, ["closedloop", "run", "--min-track-score", "1.2"], "1.2")
    _one_line_error(capsys, ["closedloop", "run", "--min-track-score", "high"], "high")
    _one_line_error(capsys, ["closedloop", "matrix", "--seeds", "1-x"], "LO-HI")
    _one_line_error(capsys, ["closedloop", "matrix", "--seeds", "9-0"], "1..1000")
    _one_line_error(capsys, ["closedloop", "sweep", "--delays", "0-5000:0"], "--delays")


def test_integer_lists_read_lists_ranges_and_stepped_ranges():
    from conductor.cli.options import int_list

    assert int_list("100-103") == [100, 101, 102, 103]
    assert int_list("0-1000:250") == [0, 250, 500, 750, 1000]
    assert int_list("4,12") == [4, 12]


def test_the_oracle_sweeps_inflection_is_where_success_falls_through_half():
    from conductor.cli.closedloop import inflection

    assert inflection([0, 100, 200, 300], [1.0, 1.0, 0.6, 0.2]) == pytest.approx(225.0)
    assert inflection([0, 100], [1.0, 0.9]) is None


def test_progress_lines_print_each_phase_end_and_at_most_one_line_a_minute_between():
    from conductor.cli.output import ProgressLines

    now = [0.0]
    lines = ProgressLines(every_s=60.0, clock=lambda: now[0])
    got = []
    for t, done in ((0.0, 1), (30.0, 2), (61.0, 3), (90.0, 4), (95.0, 5)):
        now[0] = t
        got.append(lines.line("closed loop", done, 5))
    assert got == [
        "closed loop: 1/5 (0.0 min)", None, "closed loop: 3/5 (1.0 min)", None,
        "closed loop: 5/5 (1.6 min)",
    ]  # fmt: skip


def test_eval_crops_detections_at_the_radius_its_runs_score_within():
    """``--config`` can widen the locale; the detection crop follows it, and runs of
    different radii are refused rather than scored against one of them."""
    from dataclasses import replace

    from conductor.cli.evaluate import _locale_radius
    from conductor.cli.output import CliError
    from conductor.perception.dataset import validation_runs

    runs = validation_runs("sweep", (0, 1), 1.0)
    assert _locale_radius(runs) == runs[0].config.geometry.locale_radius
    wide = [
        replace(
            r, config=replace(r.config, geometry=replace(r.config.geometry, locale_radius=95.0))
        )
        for r in runs
    ]
    assert _locale_radius(wide) == 95.0
    with pytest.raises(CliError, match="different radii"):
        _locale_radius([runs[0], wide[1]])
