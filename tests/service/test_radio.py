"""The delay line releases in arrival order and never grows past its capacity."""

import threading

import numpy as np

from conductor.service.radio import DelayLine, DownlinkRadio, UplinkRadio


def test_items_come_out_in_release_order_only_once_due():
    line: DelayLine[str] = DelayLine(10)
    for item, t in (("c", 3.0), ("a", 1.0), ("b", 2.0), ("a2", 1.0)):
        assert line.push(item, t)
    assert line.pop_ready(0.5) == []
    assert [i for _, i in line.pop_ready(2.0)] == ["a", "a2", "b"]
    assert [i for _, i in line.pop_ready(9.0)] == ["c"] and len(line) == 0


def test_a_full_line_drops_and_counts_instead_of_growing():
    line: DelayLine[int] = DelayLine(3)
    results = [line.push(i, float(i)) for i in range(5)]
    assert results == [True, True, True, False, False]
    assert line.dropped["backlog_full"] == 2 and len(line) == 3
    assert not line.push(9, float("nan")) and line.dropped["non_finite_release"] == 1


def test_concurrent_pushes_lose_nothing_below_capacity():
    line: DelayLine[int] = DelayLine(10_000)

    def push(base):
        for i in range(1000):
            line.push(base + i, float(i))

    threads = [threading.Thread(target=push, args=(k * 1000,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(i for _, i in line.pop_ready(1e9)) == list(range(4000))


def test_the_radio_draws_delays_and_losses_and_can_be_switched_off():
    rng = np.random.default_rng(0)
    up = UplinkRadio(rng)
    delays = [up.delay_s(24, 15000, False) for _ in range(2000)]
    got = np.array([d for d in delays if d is not None])
    assert 0.005 < np.median(got) < 0.2 and len(got) < 2000  # some are lost
    assert UplinkRadio(rng, enabled=False).delay_s(24, 15000, False) == 0.0
    assert UplinkRadio(rng, rsu_wired=True).delay_s(24, 15000, True) == 0.0
    down = [DownlinkRadio(rng).delay_s(13000) for _ in range(200)]
    assert all(d is not None and 0.0 < d < 0.1 for d in down)
