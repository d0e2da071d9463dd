"""Per-vehicle outcomes as integer status codes, and the record of a batch of rollouts."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np


class Outcome(IntEnum):
    """How a vehicle's rollout ended (stored as int8 in arrays)."""

    RUNNING = 0
    REACHED = 1  #: entered an end region
    SWEPT = 2  #: carried out of the domain or far into open water (to sea)
    GROUNDED = 3  #: carried into a column that is not navigable (wall, grounding line)
    TIMEOUT = 4  #: still under way at the horizon


OUTCOME_MEANINGS = {o: o.name.lower() for o in Outcome}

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
