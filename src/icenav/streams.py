"""Counter-based random streams of the vehicles, used by the simulator and by sensing models.

Random numbers are counter-based (Philox4x32-10, Salmon et al. 2011, "Parallel random numbers:
as easy as 1, 2, 3"): each number is a pure function of (experiment key, vehicle id, stream,
step, block), so a vehicle draws the same numbers whichever batch it is simulated in and in
whatever order the batches run. The key comes from ``np.random.SeedSequence(seed)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
from numba import njit, prange

# Philox4x32 constants (Random123).
_M0 = np.uint64(0xD2511F53)
_M1 = np.uint64(0xCD9E8D57)
_W0 = np.uint64(0x9E3779B9)
_W1 = np.uint64(0xBB67AE85)
_LOW32 = np.uint64(0xFFFFFFFF)
_SHIFT32 = np.uint64(32)
_TWO_POW_M53 = 2.0**-53


class Stream(IntEnum):
    """Independent random streams of a vehicle (the third counter word's high half)."""

    START_TIME = 0  #: the release time within the record
    FIX_ERROR = 1  #: position-fix errors of the sensing models
    PARTICLES = 2  #: a vehicle's particle filter (its moves, restarts and resampling)
    ACOUSTIC = 3  #: the acoustic sensing model (range errors, drop-outs, pressure depth)
    LOOKAHEAD = 4  #: the belief lookahead's predicted moves and readings


@njit(cache=True)
def philox4x32_10(c0, c1, c2, c3, k0, k1):
    """Philox4x32 with 10 rounds: four 32-bit counter words and two key words (as uint64
    holding 32-bit values) to four pseudo-random 32-bit words."""
    for r in range(10):
        if r > 0:
            k0 = (k0 + _W0) & _LOW32
            k1 = (k1 + _W1) & _LOW32
        p0 = _M0 * c0
        p1 = _M1 * c2
        hi0, lo0 = p0 >> _SHIFT32, p0 & _LOW32
        hi1, lo1 = p1 >> _SHIFT32, p1 & _LOW32
        c0, c1, c2, c3 = hi1 ^ c1 ^ k0, lo1, hi0 ^ c3 ^ k1, lo0
    return c0, c1, c2, c3


@njit(cache=True, inline="always")
def _unit_interval(a, b):
    """A double in (0, 1) from two 32-bit words (53 random bits, centred on the 2^-53 grid)."""
    bits = ((a >> np.uint64(5)) << np.uint64(26)) | (b >> np.uint64(6))
    return (float(bits) + 0.5) * _TWO_POW_M53


@njit(cache=True, parallel=True)
def _draw(ids, stream, step, count, k0, k1, normal):
    """(n, count) uniforms in (0, 1) or standard normals (Box–Muller), two per Philox block;
    the vehicles in parallel (each number is a pure function of its counter)."""
    n = ids.shape[0]
    out = np.empty((n, count))
    n_blocks = (count + 1) // 2
    for p in prange(n):
        c0 = ids[p] & _LOW32
        c1 = ids[p] >> _SHIFT32
        for block in range(n_blocks):
            c3 = (np.uint64(stream) << np.uint64(16)) | np.uint64(block)
            r0, r1, r2, r3 = philox4x32_10(c0, c1, np.uint64(step), c3, k0, k1)
            u0 = _unit_interval(r0, r1)
            u1 = _unit_interval(r2, r3)
            if normal:
                radius = np.sqrt(-2.0 * np.log(u0))
                v0 = radius * np.cos(2.0 * np.pi * u1)
                v1 = radius * np.sin(2.0 * np.pi * u1)
            else:
                v0, v1 = u0, u1
            out[p, 2 * block] = v0
            if 2 * block + 1 < count:
                out[p, 2 * block + 1] = v1
    return out


def experiment_key(seed: int | np.random.Generator) -> tuple[int, int]:
    """The two 32-bit Philox key words of an experiment seed (via ``SeedSequence``), or drawn
    once from a generator."""
    if isinstance(seed, np.random.Generator):
        words = seed.integers(0, 2**32, size=2, dtype=np.uint64)
    else:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise TypeError(f"seed must be a non-negative int or a numpy Generator, got {seed!r}")
        words = np.random.SeedSequence(int(seed)).generate_state(2, np.uint32)
    return int(words[0]), int(words[1])


@dataclass(frozen=True)
class VehicleStreams:
    """Per-vehicle counter-based random numbers.

    Attributes:
        key: the experiment's two 32-bit Philox key words.
        vehicle_ids: (n,) global index of each vehicle in the experiment (uint64); a vehicle's
            numbers depend on its id, never on its place in a batch.
    """

    key: tuple[int, int]
    vehicle_ids: np.ndarray

    @classmethod
    def from_seed(cls, seed: int | np.random.Generator, vehicle_ids) -> VehicleStreams:
        ids = np.asarray(vehicle_ids)
        if ids.ndim != 1 or (ids.size and (not np.issubdtype(ids.dtype, np.integer)
                                           or ids.min() < 0)):
            raise ValueError("vehicle_ids must be a 1-D array of non-negative integers, "
                             f"got {ids!r}")
        return cls(experiment_key(seed), np.ascontiguousarray(ids, dtype=np.uint64))

    @property
    def n(self) -> int:
        return int(self.vehicle_ids.size)

    def subset(self, index) -> VehicleStreams:
        """The streams of some of the vehicles (same numbers as in the full batch)."""
        return VehicleStreams(self.key, np.ascontiguousarray(self.vehicle_ids[index]))

    def _check(self, stream: int, step: int, count: int) -> None:
        if not (0 <= int(stream) < 2**16 and 0 <= int(step) < 2**32 and 0 < count < 2**17):
            raise ValueError(f"random draw out of range: stream {stream} (0..65535), step "
                             f"{step} (0..2^32-1), count {count} (1..131071)")

    def uniform(self, stream: int, step: int, count: int = 1) -> np.ndarray:
        """(n, count) uniform numbers in (0, 1) of draw ``step`` of ``stream``."""
        self._check(stream, step, count)
        return _draw(self.vehicle_ids, int(stream), int(step), int(count),
                     np.uint64(self.key[0]), np.uint64(self.key[1]), False)

    def normal(self, stream: int, step: int, count: int = 1) -> np.ndarray:
        """(n, count) standard normal numbers of draw ``step`` of ``stream``."""
        self._check(stream, step, count)
        return _draw(self.vehicle_ids, int(stream), int(step), int(count),
                     np.uint64(self.key[0]), np.uint64(self.key[1]), True)
