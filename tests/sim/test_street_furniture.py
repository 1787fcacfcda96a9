"""Street furniture: where it stands, what it blocks, and that it is never an object."""

from dataclasses import replace

import numpy as np
import pytest

from conductor.core.errors import ConfigError
from conductor.sim.config import FurnitureConfig, SensorEffectsConfig
from conductor.sim.ids import FURNITURE_ID_BASE, PARKED_ID_BASE
from conductor.sim.locale_map import carriageway_half_width
from conductor.sim.presets import LOCALE_A
from conductor.sim.street_furniture import FURNITURE_KINDS, build_furniture

STREET = FurnitureConfig(tree_spacing=12.0, light_spacing=30.0, signs=True, wall_share=0.5)


def _locale():
    from conductor.sim.simulator import LocaleSimulator

    return LocaleSimulator(LOCALE_A, 4, lidar="rsu").locale


def test_furniture_stands_beside_the_road_never_on_it():
    locale = _locale()
    boxes, ids = build_furniture(locale, STREET, np.random.default_rng(0))
    kinds = {k: int((ids == v).sum()) for k, v in FURNITURE_KINDS.items()}
    assert kinds["trunk"] == kinds["canopy"] > 20 and kinds["pole"] > 5 and kinds["sign"] == 8
    assert kinds["wall"] + kinds["hedge"] > 5
    curb = carriageway_half_width(locale.config)
    rel = boxes[:, :2] - locale.centre[:2]
    lateral = np.min(np.abs(rel[:, 0:1] * locale.arms[:, 1] - rel[:, 1:2] * locale.arms[:, 0]), 1)
    low = ids != FURNITURE_KINDS["canopy"]  # canopies may overhang the parking strip
    assert (lateral[low] >= curb).all()
    canopy = boxes[ids == FURNITURE_KINDS["canopy"]]
    assert (canopy[:, 2] - canopy[:, 5] / 2 >= 3.0 - 1e-5).all()  # clear of the sidewalk
    none = build_furniture(locale, FurnitureConfig(), np.random.default_rng(0))
    assert none[0].shape == (0, 7) and none[1].shape == (0,)


def test_trees_hide_objects_from_the_rsu_and_are_not_objects():
    from conductor.sim.simulator import LocaleSimulator

    plain = LocaleSimulator(LOCALE_A, 4).step()
    wooded = LocaleSimulator(replace(LOCALE_A, furniture=STREET), 4).step()
    np.testing.assert_array_equal(plain.gt.ids, wooded.gt.ids)  # same objects
    assert wooded.gt.rsu_occluded.sum() > plain.gt.rsu_occluded.sum()
    hits = wooded.agents[0].cloud.hit_id
    clutter = (hits >= FURNITURE_ID_BASE) & (hits < PARKED_ID_BASE)
    assert clutter.sum() > 100
    assert not np.isin(hits[clutter], wooded.gt.ids).any()


def test_foliage_and_signs_are_bright_in_the_near_infrared():
    from conductor.sim.sensor_effects import SensorEffects

    fx = SensorEffects(SensorEffectsConfig(model="realistic"), _locale(), np.random.SeedSequence(1))
    xy = np.random.default_rng(0).uniform(-50, 50, (500, 2))
    for kind, lo, hi in (("canopy", 0.35, 0.65), ("sign", 0.8, 1.0), ("trunk", 0.1, 0.4)):
        rho = fx.reflectivity(np.full(500, FURNITURE_KINDS[kind], np.int32), xy)
        assert lo < rho.mean() < hi, kind


def test_bad_spacings_are_refused():
    with pytest.raises(ConfigError):
        FurnitureConfig(tree_spacing=1.0)
    with pytest.raises(ConfigError):
        FurnitureConfig(wall_share=2.0)


def test_walkers_move_along_the_sidewalks_and_turn_back_at_the_ends():
    from conductor.sim.walkers import build_walkers

    config = replace(STREET, pedestrians_per_100m=5.0, cyclists_per_100m=2.0, curb_height=0.15)
    walkers = build_walkers(_locale(), config, np.random.default_rng(3))
    kinds = set(walkers.ids.tolist())
    assert kinds == {FURNITURE_KINDS["pedestrian"], FURNITURE_KINDS["cyclist"]}
    b0, b1 = walkers.boxes(10.0), walkers.boxes(10.1)
    v = walkers.velocities(10.0)
    moved = (b1[:, :2] - b0[:, :2]) / 0.1
    turning = np.linalg.norm(moved - v[:, :2], axis=1) > 1e-3  # at an end of the walk
    assert turning.mean() < 0.1
    np.testing.assert_allclose(moved[~turning], v[~turning, :2], atol=1e-3)
    speed = np.linalg.norm(v[:, :2], axis=1)
    ped = walkers.ids == FURNITURE_KINDS["pedestrian"]
    assert 1.0 <= speed[ped].min() and speed[ped].max() <= 1.6 and speed[~ped].min() >= 4.0
    np.testing.assert_allclose(b0[:, 2] - b0[:, 5] / 2, 0.15, atol=1e-6)  # on the sidewalk
    # over a long time each stays on its walk: between the corner and the locale's end
    many = np.stack([walkers.boxes(t)[:, :2] for t in np.arange(0, 600, 7.0)])
    along = np.einsum("twk,wk->tw", many - walkers.base[None], walkers.direction)
    assert along.min() >= walkers.start - 1e-6
    assert along.max() <= walkers.start + walkers.length + 1e-6


def test_walkers_and_curbs_in_the_scene_are_clutter_not_objects():
    from conductor.sim.simulator import LocaleSimulator

    busy = replace(STREET, pedestrians_per_100m=5.0, cyclists_per_100m=2.0, curb_height=0.15)
    config = replace(LOCALE_A, furniture=busy)
    sim = LocaleSimulator(config, 4)
    frame = sim.step()
    hits = np.concatenate([s.cloud.hit_id for s in frame.agents])
    for kind in ("pedestrian", "curb"):
        assert (hits == FURNITURE_KINDS[kind]).sum() > 0, kind
    assert not np.isin(list(FURNITURE_KINDS.values()), frame.gt.ids).any()
