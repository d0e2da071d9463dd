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
  with it (its belief is centred on the noisy fix). Its readings are the fix (x, y) with σ and
  the depth with σ_z, for controllers that keep their own belief.
- :class:`AcousticSensor`: what a float under an ice shelf has. Moored sound sources at known
  positions (RAFOS-style one-way travel times, turned into ranges): every ``fix_period_s`` each
  source within ``max_range_m`` is heard unless it drops out (probability
  ``dropout_probability``), its range in error by N(0, (σ_0 + κ·r)²) (a constant part and a
  part growing with the range r); a pressure depth every decision, N(0, σ_z²); and a contact
  when the vehicle is held at the ice base or on the sea bed (within ``contact_tolerance_m``
  of the truth's ceiling or floor); at release, the ship's position fix (σ ``release_sigma_m``).
  Otherwise it gives no position estimate of its own (x, y are NaN):
  only controllers with their own belief (``guidance.particles``) fly with it. Draws come from
  the vehicle's ``Stream.ACOUSTIC`` stream: errors at step 2k, drop-outs at 2k + 1 of its k-th
  decision.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from icenav.config import PARTICLE_POLICIES, LocalisationConfig
from icenav.guidance.base import Observation, Readings
from icenav.streams import Stream, VehicleStreams


@runtime_checkable
class Sensor(Protocol):
    """A sensing model for a batch of vehicles.

    ``copy.copy(sensor)`` must give a sensor whose ``reset`` and ``observe`` leave the
    original's batch untouched (``reset`` binds new per-batch state), as for controllers.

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
        readings = Readings.none(x.size)
        readings.fix_x[live], readings.fix_y[live] = estimate[0, live], estimate[1, live]
        readings.fix_sigma_m[live] = self.localisation.sigma_x_m
        readings.depth_z[live] = estimate[2, live]
        readings.depth_sigma_m[live] = self.localisation.sigma_z_m
        return Observation(time_s=np.array(t), x=estimate[0], y=estimate[1], z=estimate[2],
                           readings=readings)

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


class AcousticSensor:
    """Acoustic ranges, pressure depth and contacts (see the module docstring).

    Attributes:
        geometry: the truth's navigable water (for contacts with its ceiling and floor).
        sources_xy: (k, 2) positions of the sound sources, local m.
        fix_period_s: time between acoustic fixes, s (ranges at the decisions that fall due).
        range_sigma_m: σ_0, the constant part of a range error, m.
        range_sigma_per_m: κ, the part per metre of range.
        max_range_m: sources farther than this are not heard, m.
        dropout_probability: chance that a source in range is not heard at a fix.
        depth_sigma_m: σ_z of the pressure depth, m.
        contact_tolerance_m: a vehicle within this of its column's ceiling (floor) touches the
            ice base (the sea bed), m.
        release_sigma_m: σ of the position fix at release (the ship's), per axis, m; the
            only fix the sensor gives.
    """

    name = "acoustic"

    def __init__(self, geometry, sources_xy, *, fix_period_s: float = 4 * 3600.0,
                 range_sigma_m: float = 500.0, range_sigma_per_m: float = 0.005,
                 max_range_m: float = 100_000.0, dropout_probability: float = 0.1,
                 depth_sigma_m: float = 1.0, contact_tolerance_m: float = 0.5,
                 release_sigma_m: float = 50.0):
        self.geometry = geometry
        self.sources_xy = np.asarray(sources_xy, dtype=np.float64).reshape(-1, 2)
        self.fix_period_s = float(fix_period_s)
        self.range_sigma_m = float(range_sigma_m)
        self.range_sigma_per_m = float(range_sigma_per_m)
        self.max_range_m = float(max_range_m)
        self.dropout_probability = float(dropout_probability)
        self.depth_sigma_m = float(depth_sigma_m)
        self.contact_tolerance_m = float(contact_tolerance_m)
        self.release_sigma_m = float(release_sigma_m)

    def reset(self, streams: VehicleStreams) -> None:
        """Start a batch: no fix yet; counters to zero."""
        self._streams = streams
        self._draws = np.zeros(streams.n, dtype=np.int64)
        self._last_fix = np.full(streams.n, -np.inf)
        self.heard = 0
        self.dropped = 0
        self.out_of_range = 0
        self.contacts = 0

    def observe(self, t, x, y, z) -> Observation:
        x, y, z = (np.asarray(a, dtype=np.float64) for a in (x, y, z))
        t = np.broadcast_to(np.asarray(t, dtype=np.float64), x.shape)
        n, k = x.size, self.sources_xy.shape[0]
        readings = Readings.none(n, k)
        running = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
        live = np.flatnonzero(running)
        for step in np.unique(self._draws[live]):  # vehicles of a batch decide together
            rows = live[self._draws[live] == step]
            streams = self._streams.subset(rows)
            # decision d: errors at step 2d, drop-outs at 2d + 1 (independent counter blocks)
            xi = streams.normal(Stream.ACOUSTIC, 2 * int(step), k + 3)
            if step == 0:  # released by the ship: its position fix
                readings.fix_x[rows] = x[rows] + self.release_sigma_m * xi[:, k + 1]
                readings.fix_y[rows] = y[rows] + self.release_sigma_m * xi[:, k + 2]
                readings.fix_sigma_m[rows] = self.release_sigma_m
            heard = streams.uniform(Stream.ACOUSTIC, 2 * int(step) + 1, k) >= \
                self.dropout_probability
            readings.depth_z[rows] = z[rows] + self.depth_sigma_m * xi[:, k]
            readings.depth_sigma_m[rows] = self.depth_sigma_m
            due = t[rows] - self._last_fix[rows] >= self.fix_period_s * (1 - 1e-9)
            distance = np.hypot(x[rows, None] - self.sources_xy[None, :, 0],
                                y[rows, None] - self.sources_xy[None, :, 1])
            in_range = distance <= self.max_range_m
            use = due[:, None] & in_range & heard
            sigma = self.range_sigma_m + self.range_sigma_per_m * distance
            readings.ranges_m[rows] = np.where(use, distance + sigma * xi[:, :k], np.nan)
            readings.range_sigma_m[rows] = np.where(use, sigma, np.nan)
            self._last_fix[rows[due]] = t[rows[due]]
            self.heard += int(use.sum())
            self.dropped += int((due[:, None] & in_range & ~heard).sum())
            self.out_of_range += int((due[:, None] & ~in_range).sum())
        self._draws[live] += 1
        if live.size:
            _, ceiling, floor = self.geometry.bounds_at(x[live], y[live])
            contact = np.where(z[live] >= ceiling - self.contact_tolerance_m, 1,
                               np.where(z[live] <= floor + self.contact_tolerance_m, -1, 0))
            readings.contact[live] = contact
            self.contacts += int(np.count_nonzero(contact))
        nan = np.full(n, np.nan)
        return Observation(time_s=np.array(t), x=nan, y=nan.copy(),
                           z=np.where(running, readings.depth_z, np.nan), readings=readings,
                           running=running)

    def diagnostics(self) -> dict[str, int | float | str]:
        return {"model": self.name, "sources": int(self.sources_xy.shape[0]),
                "ranges_heard": self.heard, "ranges_dropped": self.dropped,
                "ranges_out_of_range": self.out_of_range, "contacts": self.contacts}


#: Policies whose knowledge is perfect (the paper's reference policies and the MDP).
PERFECT_KNOWLEDGE_POLICIES = ("uncontrolled", "depth_fraction", "mdp")


def sensor_for(policy: str, localisation: LocalisationConfig | None = None, *,
               geometry=None, sources_xy: np.ndarray | None = None) -> Sensor:
    """The sensing model the experiment flies ``policy`` (a ``POLICY_NAMES`` name) with: a
    perfect sensor for the perfect-knowledge policies, the Gaussian fix for QMDP, and for the
    particle-belief policies the model ``localisation.sensing`` names (acoustic: in the truth's
    ``geometry``, the sources at ``sources_xy`` (k, 2), local m of the truth)."""
    if policy in PERFECT_KNOWLEDGE_POLICIES:
        return PerfectSensor()
    if policy == "qmdp":
        return GaussianFixSensor(localisation)
    if policy in PARTICLE_POLICIES:
        localisation = localisation or LocalisationConfig()
        if localisation.sensing == "gaussian_fix":
            return GaussianFixSensor(localisation)
        if geometry is None or sources_xy is None:
            raise ValueError("sensor_for: the acoustic model needs the truth's geometry and "
                             "the source positions")
        acoustic = localisation.acoustic
        return AcousticSensor(geometry, sources_xy, fix_period_s=acoustic.fix_period_s,
                              range_sigma_m=acoustic.range_sigma_m,
                              range_sigma_per_m=acoustic.range_sigma_per_km / 1000.0,
                              max_range_m=acoustic.max_range_km * 1000.0,
                              dropout_probability=acoustic.dropout_probability,
                              depth_sigma_m=localisation.depth_sigma_m,
                              release_sigma_m=acoustic.release_sigma_m)
    raise ValueError(f"sensor_for: unknown policy {policy!r}")
