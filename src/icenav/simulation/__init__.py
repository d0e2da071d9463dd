"""Monte Carlo simulation of buoyancy-controlled vehicles in the cavity's full flow record, and
the sensing models between the true state and the controllers."""

from icenav.simulation.integrate import INTEGRATORS, internal_step
from icenav.simulation.montecarlo import decision_count, simulate, start_time_window
from icenav.simulation.outcomes import OUTCOME_MEANINGS, Outcome, Rollouts
from icenav.simulation.sensing import GaussianFixSensor, PerfectSensor, Sensor, sensor_for

__all__ = ["INTEGRATORS", "OUTCOME_MEANINGS", "GaussianFixSensor", "Outcome", "PerfectSensor",
           "Rollouts", "Sensor", "decision_count", "internal_step", "sensor_for", "simulate",
           "start_time_window"]
