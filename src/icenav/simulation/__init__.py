"""Monte Carlo simulation of buoyancy-controlled vehicles in the cavity's full flow record."""

from icenav.simulation.integrate import (
    INTEGRATORS,
    InternalStep,
    internal_step,
    max_horizontal_speed,
)
from icenav.simulation.montecarlo import Domain, simulate, start_time_window
from icenav.simulation.outcomes import OUTCOME_MEANINGS, Outcome, Rollouts
from icenav.simulation.vehicle import VehicleDynamics, relative_vertical_speed

__all__ = [
    "Domain", "INTEGRATORS", "InternalStep", "OUTCOME_MEANINGS", "Outcome", "Rollouts",
    "VehicleDynamics", "internal_step", "max_horizontal_speed", "relative_vertical_speed",
    "simulate", "start_time_window",
]
