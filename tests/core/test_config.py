from dataclasses import dataclass, field
from enum import Enum
from typing import Literal

import pytest

from conductor.core.config import from_dict, load_toml, to_dict
from conductor.core.errors import ConfigError
from conductor.sim.config import SimConfig


class Mode(Enum):
    FAST = "fast"
    SLOW = "slow"


@dataclass(frozen=True)
class Inner:
    rate: float = 1.0
    sizes: tuple[int, ...] = (1, 2)


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    kind: Literal["a", "b"] = "a"
    mode: Mode = Mode.FAST
    limit: int | None = None
    inner: Inner = field(default_factory=Inner)


def test_defaults_and_overrides():
    cfg = from_dict(Outer, {"kind": "b", "mode": "slow", "inner": {"rate": 2, "sizes": [3]}})
    assert cfg == Outer(kind="b", mode=Mode.SLOW, inner=Inner(rate=2.0, sizes=(3,)))
    assert isinstance(cfg.inner.rate, float)


@pytest.mark.parametrize(
    "data, message",
    [
        ({"nme": "x"}, "unknown key"),
        ({"inner": {"rat": 1}}, r"\[inner\] unknown key"),
        ({"kind": "c"}, "not one of"),
        ({"mode": "medium"}, "not one of"),
        ({"inner": {"rate": "fast"}}, "expected a number"),
        ({"limit": 1.5}, "expected an integer"),
        ({"inner": 3}, "expected a table"),
    ],
)
def test_rejects_bad_values(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(Outer, data)


def test_sim_config_round_trip_through_dict():
    cfg = SimConfig()
    assert from_dict(SimConfig, to_dict(cfg)) == cfg


def test_load_toml(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('name = "y"\n[inner]\nrate = 3.5\n')
    assert load_toml(Outer, path) == Outer(name="y", inner=Inner(rate=3.5))
    path.write_text("name = \n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_toml(Outer, path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_toml(Outer, tmp_path / "missing.toml")


def test_invalid_ranges_are_config_errors():
    with pytest.raises(ConfigError, match="cav_share"):
        from_dict(SimConfig, {"traffic": {"cav_share": 1.5}})


def test_load_toml_over_a_base(tmp_path):
    path = tmp_path / "o.toml"
    path.write_text("[inner]\nrate = 9\n")
    base = Outer(name="base", inner=Inner(rate=1.0, sizes=(7,)))
    assert load_toml(Outer, path, base=base) == Outer(name="base", inner=Inner(9.0, (7,)))
    path.write_text("[inner]\nspeed = 9\n")
    with pytest.raises(ConfigError, match="unknown key"):
        load_toml(Outer, path, base=base)


def test_budgeted_loop_schedule_and_stop():
    from conductor.core.budget import lr_scale, run_budgeted
    from conductor.core.clock import FakeClock

    assert lr_scale(0.0) == 0.0 and lr_scale(0.03) > 0.99 > lr_scale(0.5)
    assert lr_scale(1.0) == pytest.approx(0.02)
    clock = FakeClock()
    scales = []

    def step(scale):
        scales.append(scale)
        clock.advance(6.0)  # each step takes 6 s of a 1-minute budget
        return 1.0

    saved = []
    losses = run_budgeted(
        step, 1.0, 100, checkpoint=saved.append, checkpoint_every_s=20.0, clock=clock
    )
    assert len(losses) == 11 and scales[0] == 0.0 and saved == [4, 8]
    assert run_budgeted(step, 10.0, 3, clock=clock) == [1.0, 1.0, 1.0]


_POISON = [
    float("nan"), float("inf"), -float("inf"), -1, 0, 10**30, -(10**30), 1e300, "x", "",
    True, [], [1, 2], {}, {"a": 1}, None, 0.5, 7, -0.0,
]  # fmt: skip


def _leaves(data, path=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(data, list) and data and isinstance(data[0], dict):
        for i, v in enumerate(data):
            yield from _leaves(v, (*path, i))
    else:
        yield path


def test_config_loader_fuzz_only_config_errors():
    """Any one leaf of a valid simulator config replaced by a poison value either loads
    to a config that passes its own checks or raises ConfigError, nothing else."""
    import copy

    import numpy as np

    from conductor.sim.presets import LOCALE_A, LOCALE_B

    rng = np.random.default_rng(18)
    outcomes = {"loaded": 0, "rejected": 0}
    for base in (LOCALE_A, LOCALE_B):
        data = to_dict(base)
        leaves = list(_leaves(data))
        for _ in range(1500):
            mutated = copy.deepcopy(data)
            for _ in range(int(rng.integers(1, 4))):
                *parents, leaf = leaves[int(rng.integers(len(leaves)))]
                target = mutated
                for p in parents:
                    target = target[p]
                target[leaf] = copy.deepcopy(_POISON[int(rng.integers(len(_POISON)))])
            try:
                cfg = from_dict(SimConfig, mutated)
            except ConfigError:
                outcomes["rejected"] += 1
                continue
            outcomes["loaded"] += 1
            assert from_dict(SimConfig, to_dict(cfg)) == cfg  # a loaded config is whole
    assert outcomes["rejected"] > outcomes["loaded"] > 0


def test_toml_bytes_fuzz_only_config_errors(tmp_path):
    import numpy as np

    from conductor.core.mutate import mutations

    valid = (
        b"[traffic]\nwarmup_s = 20.0\ncav_share = 0.4\n[rsu_lidar]\nchannels = 16\n"
        b"azimuth_steps = 256\n[geometry]\nrotation_deg = 15.0\nlanes_per_direction = 1\n"
    )
    path = tmp_path / "fuzz.toml"
    for _, data in mutations([valid], np.random.default_rng(7), 1500):
        path.write_bytes(data)
        try:
            load_toml(SimConfig, path)
        except ConfigError:
            pass
