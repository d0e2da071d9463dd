"""Sensing models: what a vehicle knows of its own state, made from the truth.

The simulator advances true positions; at every decision it hands the truth of the vehicles
still under way to a sensing model, and only the model's :class:`~icenav.guidance.base.
Observation` reaches the controller. So no controller can use the truth unless its sensor gives
it exactly.

- :class:`PerfectSensor`: the estimate is the true position. The paper's perfect-knowledge
  policies (uncontrolled drift, constant depth fraction, MDP) fly with it, as in the paper.
- :class:`GaussianFixSensor`: the paper's localisation model, a position fix every decision,
  estimate = truth + fix error, per axis with standard deviation σ (``LocalisationConfig``):

  - ``"independent"``: every decision draws a fresh error, e_k = σ ξ_k;
  - ``"correlated"``: a first-order autoregression sampled at the decisions,
    e_k = ρ_k e_{k−1} + σ √(1 − ρ_k²) ξ_k with ρ_k = exp(−Δt_k / T_c), Δt_k the time since the
    vehicle's previous fix and T_c = ``correlation_time_s``; the first fix is e_0 = σ ξ_0, so
    the error is stationary with variance σ² at every fix (an Ornstein–Uhlenbeck error).

  ξ_k are standard normals from the vehicle's ``Stream.FIX_ERROR`` stream at draw k (the k-th
  decision of that vehicle), so the errors do not depend on how vehicles are batched. QMDP flies
  with it (its belief is centred on the noisy fix).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from icenav.config import LocalisationConfig
from icenav.guidance.base import Observation
from icenav.streams import Stream, VehicleStreams


@runtime_checkable
class Sensor(Protocol):
    """A sensing model for a batch of vehicles.

    Attributes:
        name: a short label (recorded in the diagnostics).
    """

    name: str

    def reset(self, streams: VehicleStreams) -> None:
        """Start a batch of vehicles with their random streams."""

    def observe(self, t: np.ndarray, x: np.ndarray, y: np.ndarray,
                z: np.ndarray) -> Observation:
        """What the vehicles know at model times t (s) when their true positions are x, y, z
        (local m, z negative down); NaN marks a vehicle no longer under way."""

    def diagnostics(self) -> dict[str, int | float | str]:
        """The model and its counters since ``reset``."""


class PerfectSensor:
    """The vehicle knows its true position exactly."""

    name = "perfect"

    def reset(self, streams: VehicleStreams) -> None:
        """Stateless: nothing to reset."""

    def observe(self, t, x, y, z) -> Observation:
        return Observation(time_s=np.array(t, dtype=np.float64), x=np.array(x, dtype=np.float64),
                           y=np.array(y, dtype=np.float64), z=np.array(z, dtype=np.float64))

    def diagnostics(self) -> dict[str, int | float | str]:
        return {"model": self.name}


class GaussianFixSensor:
    """A Gaussian position fix every decision (see the module docstring).

    Attributes:
        localisation: σ per axis, the noise model and its correlation time.
        sigma: (3,) σ along x, y, z, m.
    """

    name = "gaussian_fix"

    def __init__(self, localisation: LocalisationConfig | None = None):
        self.localisation = localisation or LocalisationConfig()
        self.sigma = np.array([self.localisation.sigma_x_m, self.localisation.sigma_y_m,
                               self.localisation.sigma_z_m])

    def reset(self, streams: VehicleStreams) -> None:
        """Start a batch: no fix taken yet."""
        self._streams = streams
        n = streams.n
        self._draws = np.zeros(n, dtype=np.int64)
        self._error = np.zeros((n, 3))
        self._last_time = np.full(n, np.nan)

    def observe(self, t, x, y, z) -> Observation:
        x, y, z = (np.asarray(a, dtype=np.float64) for a in (x, y, z))
        t = np.broadcast_to(np.asarray(t, dtype=np.float64), x.shape)
        estimate = np.full((3, x.size), np.nan)
        live = np.flatnonzero(np.isfinite(x) & np.isfinite(y) & np.isfinite(z))
        if live.size:
            error = self.fix_errors(live, t[live])
            estimate[:, live] = np.stack([x[live], y[live], z[live]]) + error.T
        return Observation(time_s=np.array(t), x=estimate[0], y=estimate[1], z=estimate[2])

    def fix_errors(self, index: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Errors (len(index), 3) of the next fix of vehicles ``index`` at times t (s), m."""
        index = np.asarray(index, dtype=np.int64)
        errors = np.empty((index.size, 3))
        draws = self._draws[index]
        # All vehicles of a batch decide together, so they share the draw counter; group anyway.
        for step in np.unique(draws):
            rows = draws == step
            sub = index[rows]
            xi = self._streams.subset(sub).normal(Stream.FIX_ERROR, int(step), 3)
            fresh = xi * self.sigma
            if self.localisation.noise_model == "correlated" and step > 0:
                dt = np.asarray(t, dtype=np.float64)[rows] - self._last_time[sub]
                rho = np.exp(-dt / self.localisation.correlation_time_s)[:, None]
                fresh = rho * self._error[sub] + np.sqrt(1.0 - rho**2) * fresh
            errors[rows] = fresh
        self._error[index] = errors
        self._last_time[index] = t
        self._draws[index] += 1
        return errors

    def diagnostics(self) -> dict[str, int | float | str]:
        loc = self.localisation
        return {"model": self.name, "noise_model": loc.noise_model,
                "sigma_m": f"{loc.sigma_x_m:g}/{loc.sigma_y_m:g}/{loc.sigma_z_m:g}"}


#: Policies whose knowledge is perfect (the paper's reference policies and the MDP).
PERFECT_KNOWLEDGE_POLICIES = ("uncontrolled", "depth_fraction", "mdp")


def sensor_for(policy: str, localisation: LocalisationConfig | None = None) -> Sensor:
    """The sensing model the experiment flies ``policy`` (a ``POLICY_NAMES`` name) with: a
    perfect sensor for the perfect-knowledge policies, the Gaussian fix for QMDP."""
    if policy in PERFECT_KNOWLEDGE_POLICIES:
        return PerfectSensor()
    if policy == "qmdp":
        return GaussianFixSensor(localisation)
    raise ValueError(f"sensor_for: unknown policy {policy!r}")
