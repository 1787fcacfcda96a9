"""Seeded fuzzing of both decoders: every mutated message either decodes to a valid
value or raises the decoder's own typed error; nothing else escapes."""

import numpy as np
import pytest

from conductor.edge import wire
from conductor.eval.fuzz_inputs import codec_cases, codec_seeds, wire_cases, wire_seeds
from conductor.perception import codec

LIMITS = codec.CodecLimits(channels=8, anchors=2, side=32, max_cells=400)


def _fuzz_codec(count: int, seed: int) -> dict[str, int]:
    seeds = codec_seeds(LIMITS)
    outcome = {"decoded": 0, "rejected": 0}
    for msg in codec_cases(seeds, np.random.default_rng(seed), count):
        try:
            d = codec.decode(msg, LIMITS)
        except codec.CodecError:
            outcome["rejected"] += 1
            continue
        assert d.shape == (8, 32, 32) and len(d.cells) <= LIMITS.max_cells
        assert np.isfinite(d.values).all() and np.all(np.diff(d.cells) > 0)
        outcome["decoded"] += 1
    return outcome


def _fuzz_wire(count: int, seed: int) -> dict[str, int]:
    seeds = wire_seeds()
    outcome = {"decoded": 0, "rejected": 0}
    for msg in wire_cases(seeds, np.random.default_rng(seed), count):
        try:
            out = wire.deserialize(msg)
        except wire.WireError:
            outcome["rejected"] += 1
            continue
        w = out.world
        assert len(w.tracks) <= wire.WireLimits().max_objects
        assert np.isfinite(w.forecast.trajectories).all()
        assert np.unique(w.tracks.ids).size == len(w.tracks)
        outcome["decoded"] += 1
    return outcome


def test_codec_survives_mutated_messages():
    outcome = _fuzz_codec(4000, seed=18)
    assert outcome["rejected"] > 3000  # the mutations do hit the checks


def test_wire_survives_mutated_messages():
    outcome = _fuzz_wire(4000, seed=18)
    assert outcome["rejected"] > 2000


@pytest.mark.slow
def test_codec_survives_100k_mutated_messages():
    _fuzz_codec(100_000, seed=1818)


@pytest.mark.slow
def test_wire_survives_100k_mutated_messages():
    _fuzz_wire(100_000, seed=1818)
