"""Per-vehicle outcomes as integer status codes, how a position ends a flight (the domain and
the end regions, tested per point in compiled code), and the record of a batch of rollouts."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numba import njit

from icenav.ocean.geometry import Geometry, column_at
from icenav.ocean.regions import Region


class Outcome(IntEnum):
    """How a vehicle's rollout ended (stored as int8 in arrays)."""

    RUNNING = 0
    REACHED = 1  #: entered an end region
    SWEPT = 2  #: carried out of the domain or far into open water (to sea)
    GROUNDED = 3  #: carried into a column that is not navigable (wall, grounding line)
    TIMEOUT = 4  #: still under way at the horizon


OUTCOME_MEANINGS = {o: o.name.lower() for o in Outcome}

_RUNNING, _SWEPT, _GROUNDED = int(Outcome.RUNNING), int(Outcome.SWEPT), int(Outcome.GROUNDED)


class EndingView(NamedTuple):
    """What a compiled kernel needs to tell how a position ends a flight (``point_ending``):
    the wet columns' bounding box (local m), the columns' west and south faces (local m), the
    sea and the ice-free wet columns (ny, nx), and a box (xmin, xmax, ymin, ymax, zmin, zmax;
    local m, z negative down) holding each end region (r, 6; ``Region.bounds``)."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float
    xg: np.ndarray
    yg: np.ndarray
    sea: np.ndarray
    open_water: np.ndarray
    region_bounds: np.ndarray


@njit(cache=True, inline="always")
def point_ending(view, x, y, z, ok):
    """(outcome, candidate) of a position (local m) whose column is navigable where ``ok``:
    SWEPT in a sea column, or outside the wet bounding box next to open water (the outermost
    column it left by is ice-free); else GROUNDED where not ``ok``; else RUNNING. ``candidate``:
    navigable and inside some end region's box, where the caller's exact test
    (``Domain.region_at``) decides, and a region reached there wins over SWEPT."""
    candidate = False
    if ok:
        bounds = view.region_bounds
        for r in range(bounds.shape[0]):
            if (bounds[r, 0] <= x <= bounds[r, 1] and bounds[r, 2] <= y <= bounds[r, 3]
                    and bounds[r, 4] <= z <= bounds[r, 5]):
                candidate = True
                break
    nx, ny = view.xg.shape[0], view.yg.shape[0]
    j, i = column_at(view.xg, view.yg, nx, ny, x, y)
    swept = view.sea[j, i]
    if not swept and (x < view.xmin or x > view.xmax or y < view.ymin or y > view.ymax):
        j, i = column_at(view.xg, view.yg, nx, ny, min(max(x, view.xmin), view.xmax),
                         min(max(y, view.ymin), view.ymax))
        swept = view.open_water[j, i]
    if swept:
        return _SWEPT, candidate
    if not ok:
        return _GROUNDED, candidate
    return _RUNNING, candidate


@njit(cache=True, error_model="numpy")
def _point_endings(view, x, y, z, ok):
    """``point_ending`` of every point of flat x, y, z, ok: (outcome int8, candidate bool)."""
    n = x.shape[0]
    outcome = np.empty(n, dtype=np.int8)
    candidate = np.empty(n, dtype=np.bool_)
    for p in range(n):
        outcome[p], candidate[p] = point_ending(view, x[p], y[p], z[p], ok[p])
    return outcome, candidate


class Domain:
    """Where a flight ends: out at sea, out of the model's domain through open water, out of
    navigable water, or in an end region. Leaving the wet columns' bounding box where the
    outermost water is ice-covered (a closed cavity's wall) is no way out to sea: such a vehicle
    is grounded.

    Attributes:
        box: (xmin, xmax, ymin, ymax) of the wet columns' centres, local m.
        sea: (ny, nx) ice-free wet columns farther than the margin from the ice front.
        open_water: (ny, nx) ice-free wet columns (through which a vehicle can leave the box).
        regions: the end regions, in order (the first holding a point wins).
        view: the ``EndingView`` of all of it, for compiled kernels.
    """

    def __init__(self, geometry: Geometry, sea_margin_km: float,
                 regions: Sequence[Region] = ()):
        self.geometry = geometry
        grid = geometry.grid
        jj, ii = np.nonzero(geometry.wet)
        self.box = (float(grid.xc[ii.min()]), float(grid.xc[ii.max()]),
                    float(grid.yc[jj.min()]), float(grid.yc[jj.max()]))
        self.sea = geometry.sea(sea_margin_km * 1000.0)
        self.open_water = geometry.wet & ~geometry.ice
        self.regions = list(regions)
        bounds = np.array([region.bounds(geometry) for region in self.regions],
                          dtype=np.float64).reshape(-1, 6)
        self.view = EndingView(*self.box, *(np.ascontiguousarray(faces, dtype=np.float64)
                                            for faces in (grid.xg, grid.yg)),
                               np.ascontiguousarray(self.sea),
                               np.ascontiguousarray(self.open_water), bounds)

    def swept(self, x, y) -> np.ndarray:
        """Whether points (x, y) are in a sea column, or outside the wet bounding box next to
        open water (the outermost column they left by is ice-free water)."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64),
                                   np.asarray(y, dtype=np.float64))
        flat = np.ascontiguousarray(x).ravel()
        outcome, _ = _point_endings(self.view, flat, np.ascontiguousarray(y).ravel(),
                                    np.zeros(flat.size), np.ones(flat.size, dtype=np.bool_))
        return (outcome == Outcome.SWEPT).reshape(x.shape)

    def region_at(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Index of the first end region holding each navigable point (−1: none;
        ``Region.holds``)."""
        index = np.full(x.size, -1, dtype=np.int64)
        for r, region in enumerate(self.regions):
            free = index < 0
            free[free] = region.holds(self.geometry, x[free], y[free], z[free])
            index[free] = r
        return index

    def classify(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, ok: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """(outcome int8, region index int64, −1 for none) of flat points whose column is
        navigable where ``ok``, their depth held within it there: REACHED in an end region
        (the first listed wins), else as ``point_ending``."""
        outcome, candidate = _point_endings(self.view, *(np.ascontiguousarray(a, dtype=np.float64)
                                                         for a in (x, y, z)),
                                            np.ascontiguousarray(ok, dtype=np.bool_))
        index = np.full(x.size, -1, dtype=np.int64)
        points = np.flatnonzero(candidate)
        index[points] = self.region_at(x[points], y[points], z[points])
        outcome[index >= 0] = Outcome.REACHED
        return outcome, index

#: Diagnostics that count events over a batch (``Rollouts.diagnostics``): merged batches add
#: them; every other entry must agree.
ADDITIVE_DIAGNOSTICS = ("controller_decisions", "controller_fallback_decisions",
                        "controller_no_probability_decisions", "controller_filter_restarts",
                        "controller_changed_decisions",
                        "sensor_ranges_heard", "sensor_ranges_dropped",
                        "sensor_ranges_out_of_range", "sensor_contacts")

#: The per-vehicle arrays of ``Rollouts`` (first axis: vehicles).
ROW_FIELDS = ("status", "start_time_s", "end_time_s", "arrival_time_s", "region_index",
              "energy_j", "track_time_s", "track_x", "track_y", "track_z", "track_target_z",
              "track_estimate_x", "track_estimate_y")


@dataclass
class Rollouts:
    """A batch of simulated vehicles under one policy.

    Attributes:
        policy: name of the policy.
        status: (n,) int8 final ``Outcome`` codes.
        start_time_s: (n,) model time of release, s.
        end_time_s: (n,) model time the rollout ended (arrival, loss or horizon), s.
        arrival_time_s: (n,) time from release to reaching an end region, s (NaN if not reached).
        region_index: (n,) index of the end region reached, −1 if none.
        energy_j: (n,) energy used (hotel load plus ascent), J.
        track_time_s: (n, n_obs) elapsed time since release of each record of the true
            track, s (NaN after the rollout ended).
        track_x, track_y, track_z: (n, n_obs) true positions (the simulator's ground truth, not
            what the vehicle knew), local metres, z negative down (NaN after the rollout ended);
            the last valid entry is the final position.
        track_target_z: (n, n_obs) commanded depth at each record, m (NaN when uncontrolled).
        track_estimate_x, track_estimate_y: (n, n_obs) the horizontal position the vehicle
            steered by at each decision record (its controller's own estimate, or the
            observation it was handed), local m; NaN where it commanded nothing (uncontrolled)
            and at records that are not decisions (the final one).
        diagnostics: how the batch was run (integrator, internal step, the controller's own
            counters such as QMDP fallbacks with prefix ``controller_``, the sensing model's
            with ``sensor_``); JSON-ready scalars.
    """

    policy: str
    status: np.ndarray
    start_time_s: np.ndarray
    end_time_s: np.ndarray
    arrival_time_s: np.ndarray
    region_index: np.ndarray
    energy_j: np.ndarray
    track_time_s: np.ndarray
    track_x: np.ndarray
    track_y: np.ndarray
    track_z: np.ndarray
    track_target_z: np.ndarray
    track_estimate_x: np.ndarray
    track_estimate_y: np.ndarray
    diagnostics: dict[str, float | int | str] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return int(self.status.size)

    def take(self, rows) -> Rollouts:
        """The rollouts of vehicles ``rows`` (indices, in that order); same diagnostics."""
        return Rollouts(policy=self.policy, diagnostics=dict(self.diagnostics),
                        **{name: getattr(self, name)[rows] for name in ROW_FIELDS})

    @classmethod
    def concatenate(cls, parts: Sequence[Rollouts]) -> Rollouts:
        """One ``Rollouts`` from batches of the same policy, rows in the given order.

        Diagnostics: the counters of ``ADDITIVE_DIAGNOSTICS`` are added, the other entries
        (the integrator, the step, ...) must be the same in every batch.
        """
        if not parts:
            raise ValueError("Rollouts.concatenate: no batches")
        first = parts[0]
        if any(p.policy != first.policy for p in parts):
            raise ValueError(f"Rollouts.concatenate: mixed policies {[p.policy for p in parts]}")
        diagnostics = dict(first.diagnostics)
        for part in parts[1:]:
            if part.diagnostics.keys() != diagnostics.keys():
                raise ValueError("Rollouts.concatenate: batches report different diagnostics")
            for key, value in part.diagnostics.items():
                if key in ADDITIVE_DIAGNOSTICS:
                    diagnostics[key] += value
                elif value != diagnostics[key]:
                    raise ValueError(f"Rollouts.concatenate: diagnostic {key!r} differs between "
                                     f"batches ({diagnostics[key]!r} and {value!r})")
        return cls(policy=first.policy, diagnostics=diagnostics,
                   **{name: np.concatenate([getattr(p, name) for p in parts], axis=0)
                      for name in ROW_FIELDS})

    def final_positions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, z) of each vehicle's last recorded position."""
        valid = np.isfinite(self.track_x)
        last = np.where(valid.any(axis=1), valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1),
                        0)
        rows = np.arange(self.n)
        return self.track_x[rows, last], self.track_y[rows, last], self.track_z[rows, last]

    def estimate_errors(self) -> np.ndarray:
        """(n, n_obs) horizontal distance between the position steered by and the true one at
        each decision record, m (NaN where there is no estimate)."""
        return np.hypot(self.track_estimate_x - self.track_x, self.track_estimate_y - self.track_y)
