"""The buoyancy-controlled vehicle: vertical control law, equations of motion, energy.

Horizontally the vehicle moves with the water. Vertically it moves with the water plus a
buoyancy-driven speed c relative to it (z up, m/s)::

    dz/dt = w + c,    c = clip((z_target − z)/τ − w, −descent_rate, +ascent_rate)

with τ = ``VehicleConfig.depth_time_constant_s``. The vehicle asks for the net vertical speed
(z_target − z)/τ, so it settles exponentially on the target and then holds it against the
vertical current w (c = −w) as long as |w| is within its rates; a stronger current, or a target
further than τ·rate, gives the rate-limited speed w ± rate. Without a target (NaN, uncontrolled)
the vehicle is neutrally buoyant: c = 0, dz/dt = w.

Targets are clipped to the depth rating at each decision, and during a step to the local
ceiling (a vehicle asked to rise above the ice base presses against it without pumping any
further; one asked to sink below the sea bed rests on it at no cost).

Energy used: hotel_power · elapsed time + ascent_energy_j_per_m · (metres of buoyancy-driven
ascent relative to the water, ∫ max(c, 0) dt). Descent is free.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from icenav.config import VehicleConfig


def clip_to_rating(target: np.ndarray, vehicle: VehicleConfig) -> np.ndarray:
    """Commanded depths no deeper than the depth rating (NaN, uncontrolled, kept)."""
    target = np.asarray(target, dtype=np.float64)
    return np.where(np.isnan(target), np.nan, np.maximum(target, -vehicle.depth_rating_m))


@njit(cache=True, inline="always")
def buoyancy_speed(z, w, target, time_constant_s, descent_rate_m_s, ascent_rate_m_s):
    """Buoyancy-driven vertical speed c relative to the water (m/s, positive up) of a vehicle
    at depth z (m) in vertical current w (m/s, up) steered to ``target`` (m; NaN: 0)."""
    if np.isnan(target):
        return 0.0
    desired = (target - z) / time_constant_s
    return min(max(desired - w, -descent_rate_m_s), ascent_rate_m_s)


def energy_used(elapsed_s: np.ndarray, ascent_m: np.ndarray,
                vehicle: VehicleConfig) -> np.ndarray:
    """Energy (J) for ``elapsed_s`` of hotel load and ``ascent_m`` of relative ascent."""
    return vehicle.hotel_power_w * np.asarray(elapsed_s) + (
        vehicle.ascent_energy_j_per_m * np.asarray(ascent_m))
