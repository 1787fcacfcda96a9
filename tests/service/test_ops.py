"""Endpoints stay on the loopback; JSON logs parse; the stop flag bounds every loop."""

import io
import json
import time

import pytest

from conductor.core.errors import ConfigError
from conductor.service.ops import JsonLog, StopFlag, check_endpoint


@pytest.mark.parametrize("ok", ["tcp://127.0.0.1:5555", "tcp://localhost:1", "ipc:///tmp/x"])
def test_loopback_endpoints_pass(ok):
    assert check_endpoint(ok) == ok


@pytest.mark.parametrize(
    "bad", ["tcp://0.0.0.0:5555", "tcp://*:5555", "tcp://127.0.0.1", "udp://127.0.0.1:5",
            "tcp://127.0.0.1:0", "tcp://127.0.0.1:99999", "nonsense"],
)  # fmt: skip
def test_wildcards_and_malformed_endpoints_are_refused(bad):
    with pytest.raises(ConfigError):
        check_endpoint(bad, allow_remote=True)


def test_a_remote_host_needs_an_explicit_allowance():
    with pytest.raises(ConfigError, match="allow-remote"):
        check_endpoint("tcp://10.0.0.5:5555")
    assert check_endpoint("tcp://10.0.0.5:5555", allow_remote=True)


def test_json_log_lines_parse_and_quiet_keeps_warnings_and_the_summary():
    out = io.StringIO()
    log = JsonLog("edge", out, level="quiet")
    log("cycle", k=1)
    log("reject", warn=True, reason="forged", t=float("nan"))
    log("summary", published=3, shares=(0.5, float("inf")))
    lines = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [r["event"] for r in lines] == ["reject", "summary"]
    assert lines[0]["t"] is None and lines[1]["shares"] == [0.5, None]
    assert all(r["component"] == "edge" for r in lines)


def test_the_stop_flag_ends_at_its_deadline_or_when_set():
    flag = StopFlag(0.05, install=False)
    assert not flag
    t = time.monotonic()
    assert flag.wait(5.0) and time.monotonic() - t < 1.0
    other = StopFlag(None, install=False)
    other.set()
    assert other and other.wait(5.0)
