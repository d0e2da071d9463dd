"""Counter-based random streams: Philox4x32-10 against the Random123 known answers, streams
that depend on the vehicle id and not its place in a batch, and their statistics."""

from __future__ import annotations

import numpy as np
import pytest

from icenav.streams import Stream, VehicleStreams, experiment_key, philox4x32_10


@pytest.mark.parametrize(("counter", "key", "expected"), [
    # Random123 tests/kat_vectors, "philox4x32 10": counter[4] key[2] -> result[4]
    ((0, 0, 0, 0), (0, 0), (0x6627E8D5, 0xE169C58D, 0xBC57AC4C, 0x9B00DBD8)),
    ((0xFFFFFFFF,) * 4, (0xFFFFFFFF,) * 2, (0x408F276D, 0x41C83B0E, 0xA20BC7C6, 0x6D5451FD)),
    ((0x243F6A88, 0x85A308D3, 0x13198A2E, 0x03707344), (0xA4093822, 0x299F31D0),
     (0xD16CFE09, 0x94FDCCEB, 0x5001E420, 0x24126EA1)),
])
def test_philox_known_answers(counter, key, expected):
    words = philox4x32_10(*(np.uint64(c) for c in counter), *(np.uint64(k) for k in key))
    assert tuple(int(w) for w in words) == expected


def test_streams_depend_on_vehicle_id_not_batch_position():
    full = VehicleStreams.from_seed(7, np.arange(10))
    part = VehicleStreams.from_seed(7, np.array([8, 3, 5]))
    for stream, step in ((Stream.START_TIME, 0), (Stream.FIX_ERROR, 4)):
        np.testing.assert_array_equal(part.normal(stream, step, 3),
                                      full.normal(stream, step, 3)[[8, 3, 5]])
        np.testing.assert_array_equal(full.subset([2, 9]).uniform(stream, step, 5),
                                      full.uniform(stream, step, 5)[[2, 9]])
    a = full.normal(Stream.FIX_ERROR, 0, 3)
    assert not np.array_equal(a, full.normal(Stream.FIX_ERROR, 1, 3))  # next step
    assert not np.array_equal(a, full.normal(Stream.START_TIME, 0, 3))  # other stream
    assert not np.array_equal(a, VehicleStreams.from_seed(8, np.arange(10)).normal(1, 0, 3))


def test_stream_statistics():
    streams = VehicleStreams.from_seed(0, np.arange(40_000))
    u = streams.uniform(Stream.START_TIME, 0, 1)[:, 0]
    assert 0 < u.min() and u.max() < 1
    se = 1 / np.sqrt(12 * u.size)
    assert abs(u.mean() - 0.5) < 4 * se
    z = streams.normal(Stream.FIX_ERROR, 3, 3)
    assert np.all(np.abs(z.mean(axis=0)) < 4 / np.sqrt(z.shape[0]))
    assert np.all(np.abs(z.var(axis=0) - 1) < 4 * np.sqrt(2 / z.shape[0]))
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 4 / np.sqrt(z.shape[0])


def test_experiment_key():
    assert experiment_key(5) == tuple(int(w) for w in
                                      np.random.SeedSequence(5).generate_state(2, np.uint32))
    assert experiment_key(np.random.default_rng(1)) == experiment_key(np.random.default_rng(1))
    with pytest.raises(TypeError, match="seed"):
        experiment_key(-1)
    with pytest.raises(ValueError, match="vehicle_ids"):
        VehicleStreams.from_seed(0, np.array([0.5]))
