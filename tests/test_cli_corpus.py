"""A corpus of bad command lines: every one must end with one line on stderr and exit
status 2: no traceback, no hang, no silently accepted nonsense."""

import json
import signal
from pathlib import Path

import numpy as np

from conductor.cli import main

BAD_NUMBERS = ["-1", "nan", "inf", "-inf", "1e400", "x", ""]
BAD_INTS = ["-1", "0.5", "x", "", "1e3"]
BAD_SEEDS = ["-1", str(2**32), "x", "1.5"]

# Per-file TOML overrides of the simulator config: each is invalid.
BAD_TOML = {
    "not_utf8": b"[traffic]\ncav_share = 0.5 # \xff\xfe\n",
    "nested": ("x = " + "[" * 5000 + "]" * 5000).encode(),
    "nested_tables": ("x = " + "{a = " * 3000 + "1" + "}" * 3000).encode(),
    "channels": b"[rsu_lidar]\nchannels = 100000\n",
    "azimuth": b"[cav_lidar]\nazimuth_steps = 10000000\n",
    "zero_cycle": (
        b"[traffic]\ngreen_s = 0.0\nyellow_s = 0.0\nall_red_s = 0.0\nleft_green_s = 0.0\n"
    ),
    "rotation_nan": b"[geometry]\nrotation_deg = nan\n",
    "warmup_inf": b"[traffic]\nwarmup_s = inf\n",
    "warmup_huge": b"[traffic]\nwarmup_s = 1e12\n",
    "parking_lots": b"[geometry]\nparking_lots = 100000\n",
    "speed_nan": b"[traffic]\nspeed_limit = nan\n",
    "speed_negative": b"[traffic]\nspeed_limit = -5.0\n",
    "max_cavs": b"[traffic]\nmax_cavs = 1000000\n",
    "green_negative": b"[traffic]\ngreen_s = -20.0\n",
    "fleet_empty": b"[traffic]\nfleet = []\n",
    "fleet_size": (
        b'[[traffic.fleet]]\nname = "car"\nlength = -4.0\nwidth = 1.9\nheight = 1.5\nshare = 1.0\n'
    ),
    "big_int": b"[geometry]\nbuildings_per_corner = 100000000000000000000000\n",
    "wrong_type": b'[traffic]\ncav_share = "half"\n',
    "unknown_key": b"[traffic]\nwarp_speed = 9\n",
    "bad_toml": b"[traffic\n",
    "table_type": b"traffic = 3\n",
    "arrival": b"[traffic]\narrival_rate = 1e9\n",
    "frame_rate": b"frame_rate = 1e9\n",
    "layout_seed": b"[geometry]\nlayout_seed = -3\n",
}


def _recordings(root: Path) -> dict[str, Path]:
    """Broken recording folders, one defect each."""
    out = {}

    def folder(name, meta, index=None, files=None):
        d = root / name
        (d / "frames").mkdir(parents=True)
        (d / "meta.json").write_text(meta if isinstance(meta, str) else json.dumps(meta))
        if index is not None:
            (d / "index.jsonl").write_text(index)
        for fname, data in (files or {}).items():
            (d / fname).write_bytes(data)
        out[name] = d

    good_meta = {"format": "conductor-recording", "version": 999}
    folder("meta_list", "[1, 2, 3]")
    folder("meta_garbage", "{not json")
    folder("meta_nested", "[" * 100000 + "]" * 100000)
    folder("wrong_version", good_meta)
    root.joinpath("not_a_folder").write_text("x")
    out["not_a_folder"] = root / "not_a_folder"
    out["missing"] = root / "missing"
    return out


def _valid_recording(tmp_path: Path) -> Path:
    folder = tmp_path / "rec"
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(
        "[traffic]\nwarmup_s = 5.0\n[rsu_lidar]\nchannels = 8\nazimuth_steps = 64\n"
        "[cav_lidar]\nchannels = 8\nazimuth_steps = 64\n"
    )
    argv = ["simulate", "--seconds", "0.2", "--out", str(folder), "--config", str(cfg)]
    assert main([*argv, "--world", "ideal"]) == 0  # the tiny LiDAR: the realistic has 64 channels
    return folder


def _damaged_copies(good: Path, root: Path) -> dict[str, Path]:
    """Copies of a valid recording with one defect each in the index or a frame."""
    import shutil

    index = (good / "index.jsonl").read_text().splitlines()
    first = json.loads(index[0])
    cases = {
        "index_number": "42",
        "index_no_file": json.dumps({"frame": 0}),
        "index_absolute": json.dumps({**first, "file": "/etc/passwd"}),
        "index_dotdot": json.dumps({**first, "file": "../../outside.npz"}),
        "index_dotdot_inner": json.dumps({**first, "file": "frames/../../x.npz"}),
        "index_garbage": "{nope",
    }
    out = {}
    for name, line in cases.items():
        d = root / name
        shutil.copytree(good, d)
        (d / "index.jsonl").write_text(line + "\n")
        out[name] = d
    garbage = root / "frame_garbage"
    shutil.copytree(good, garbage)
    (garbage / first["file"]).write_bytes(b"PK\x03\x04 garbage")
    out["frame_garbage"] = garbage
    link = root / "frame_symlink"
    shutil.copytree(good, link)
    (link / first["file"]).unlink()
    (link / first["file"]).symlink_to("/etc/hostname")
    out["frame_symlink"] = link
    bomb = root / "frame_bomb"
    shutil.copytree(good, bomb)
    np.savez_compressed(bomb / first["file"], big=np.zeros(300_000_000, np.uint8))
    out["frame_bomb"] = bomb
    return out


def _cases(tmp_path: Path) -> list[list[str]]:
    (tmp_path / "garbage.json").write_text("{not json")
    (tmp_path / "list.json").write_text("[1, 2]")
    (tmp_path / "garbage.pt").write_bytes(b"\x80\x04 not a checkpoint")
    (tmp_path / "garbage.csv").write_bytes(b"\xff\xfe,,,\n1,2\n")
    cases: list[list[str]] = []
    for v in BAD_NUMBERS:
        cases += [
            ["simulate", "--seconds", v, "--stats"],
            ["demo", "--seconds", v],
            ["run", "--seconds", v],
            ["run", "--deadline", v],
            ["view", str(tmp_path), "--extent", v],
            ["train", "perception", "--minutes", v],
            ["network", "calibrate", "--payload", v],
            ["eval", "detection", "--precision", v],
        ]
    for v in BAD_INTS:
        cases += [
            ["profile", "--frames", v],
            ["reproduce", "--workers", v],
            ["demo", "--threads", v],
            ["view", str(tmp_path), "--frame", v],
            ["train", "prediction", "--steps", v],
            ["eval", "detection", "--k", v],
        ]
    for v in BAD_SEEDS:
        for cmd in (["simulate", "--stats"], ["demo"], ["run"], ["profile"], ["reproduce"]):
            cases.append([*cmd, "--seed", v])
        cases.append(["reproduce", "--selector-seed", v])
    for name, body in BAD_TOML.items():
        path = tmp_path / f"{name}.toml"
        path.write_bytes(body)
        cases += [
            ["simulate", "--stats", "--seconds", "0.1", "--config", str(path)],
            ["run", "--seconds", "0.1", "--config", str(path)],
        ]
    cases += [
        ["simulate", "--preset", "nowhere"],
        ["simulate", "--config", str(tmp_path / "missing.toml")],
        ["simulate", "--seconds", "0.1", "--out", str(tmp_path / "garbage.json" / "rec")],
        ["view", str(tmp_path), "--out", str(tmp_path / "bev.badext")],
        ["run", "--policy", "nope"],
        ["run", "--recording", str(tmp_path / "missing")],
        ["run", "--profile", str(tmp_path / "missing.json"), "--seconds", "0.1"],
        ["run", "--profile", str(tmp_path / "garbage.json"), "--seconds", "0.1"],
        ["run", "--profile", str(tmp_path / "list.json"), "--seconds", "0.1"],
        ["eval", "detection", "--weights", str(tmp_path / "garbage.pt"), "--seconds", "0.1"],
        ["eval", "detection", "--seeds", "1,x"],
        ["eval", "detection", "--seeds", "-4"],
        ["eval", "nothing"],
        ["network", "table", "--table", str(tmp_path / "garbage.csv")],
        ["network", "calibrate", "--rb", "0"],
        ["reproduce", "--only", "nope"],
        ["reproduce", "--profile", str(tmp_path / "garbage.json")],
        ["profile", "--preset", "nowhere"],
        ["demo", "--timing", "sometimes"],
        ["unknown-command"],
        [],
    ]
    for folder in _recordings(tmp_path / "recs").values():
        cases += [["view", str(folder)], ["run", "--recording", str(folder), "--seconds", "0.1"]]
    return cases


def _exit_code(argv) -> int:
    def hang(*_):
        raise TimeoutError(f"{argv} did not finish within 60 s")

    previous = signal.signal(signal.SIGALRM, hang)
    signal.alarm(60)
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def _check(capsys, argv) -> str | None:
    """None when ``argv`` failed cleanly; else what went wrong."""
    try:
        code = _exit_code(argv)
    except BaseException as exc:  # a traceback for the user
        return f"{argv}: {type(exc).__name__}: {exc}"
    err = capsys.readouterr().err.strip()
    if code != 2:
        return f"{argv}: exit status {code}"
    if not err.startswith("conductor: error:") or "\n" in err:
        return f"{argv}: not one error line: {err[:300]!r}"
    return None


def test_bad_command_lines_fail_with_one_line(tmp_path, capsys):
    cases = _cases(tmp_path)
    assert len(cases) > 160
    failures = [f for f in (_check(capsys, argv) for argv in cases) if f]
    assert not failures, "\n".join(failures)


def test_damaged_recordings_fail_with_one_line(tmp_path, capsys):
    good = _valid_recording(tmp_path)
    assert main(["view", str(good), "--out", str(tmp_path / "ok.png")]) == 0
    capsys.readouterr()
    failures = []
    for name, folder in _damaged_copies(good, tmp_path / "damaged").items():
        problem = _check(capsys, ["view", str(folder), "--out", str(tmp_path / f"{name}.png")])
        if problem:
            failures.append(problem)
    assert not failures, "\n".join(failures)
