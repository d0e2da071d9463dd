"""Sensing models: the paper's Gaussian fix errors (independent and AR(1)), and the guarantee that
a controller only ever sees what its sensor gives it, never the simulator's truth."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from icenav.config import ExperimentConfig, LocalisationConfig, PlannerConfig, VehicleConfig
from icenav.guidance import Observation
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.simulation import GaussianFixSensor, PerfectSensor, sensor_for, simulate
from icenav.streams import VehicleStreams

DAY = 86400.0
HOUR = 3600.0


def test_independent_fix_errors():
    loc = LocalisationConfig(noise_model="independent")
    errors = GaussianFixSensor(loc)
    n = 20_000
    errors.reset(VehicleStreams.from_seed(2, np.arange(n)))
    first = errors.fix_errors(np.arange(n), np.zeros(n))
    second = errors.fix_errors(np.arange(n), np.full(n, 3600.0))
    sig = np.array([loc.sigma_x_m, loc.sigma_y_m, loc.sigma_z_m])
    np.testing.assert_allclose(first.std(axis=0) / sig, 1.0, atol=4 * np.sqrt(0.5 / n))
    for axis in range(3):
        assert abs(np.corrcoef(first[:, axis], second[:, axis])[0, 1]) < 4 / np.sqrt(n)


def test_correlated_fix_errors_are_a_stationary_autoregression():
    loc = LocalisationConfig(noise_model="correlated", correlation_time_s=DAY)
    errors = GaussianFixSensor(loc)
    n = 20_000
    errors.reset(VehicleStreams.from_seed(3, np.arange(n)))
    dt = 4 * 3600.0
    fixes = [errors.fix_errors(np.arange(n), np.full(n, k * dt)) for k in range(3)]
    rho = np.exp(-dt / DAY)
    sig = np.array([loc.sigma_x_m, loc.sigma_y_m, loc.sigma_z_m])
    for axis in range(3):
        assert np.corrcoef(fixes[1][:, axis], fixes[2][:, axis])[0, 1] == pytest.approx(
            rho, abs=4 * (1 - rho**2) / np.sqrt(n))
        assert fixes[2][:, axis].std() / sig[axis] == pytest.approx(1.0, abs=4 * np.sqrt(0.5 / n))


class Recorder:
    """A controller that keeps every observation it is handed and commands no depth."""

    name = "recorder"

    def reset(self, n, streams):
        self.seen: list[Observation] = []

    def command(self, observation: Observation) -> np.ndarray:
        self.seen.append(observation)
        return np.full(observation.n, np.nan)


def fly(sensor, n=6, seed=4):
    """``n`` vehicles drifting east at 2 cm/s under flat ice for one day (6 decisions of 4 h)."""
    hfac = np.ones((10, 30, 30))
    hfac[0] = 0.0
    ds = make_dataset(shape=(10, 30, 30), spacing=(20.0, 1000.0, 1000.0),
                      times=np.array([0.0, 10 * DAY]), u=lambda x, y, z, t: 0.02 + 0 * x,
                      hfac_c=hfac)
    recorder = Recorder()
    rollouts = simulate(Cavity(ds), recorder, start_xyz=(5000.0, 15000.0, -90.0), n=n,
                        regions=[], vehicle=VehicleConfig(),
                        planner=PlannerConfig(decision_period_s=4 * HOUR),
                        experiment=ExperimentConfig(horizon_days=1.0, seed=seed),
                        sensor=sensor, progress=False)
    return recorder.seen, rollouts


def test_a_controller_sees_the_sensor_estimate_not_the_truth():
    loc = LocalisationConfig(sigma_x_m=500.0, sigma_y_m=500.0, sigma_z_m=3.0)
    seen, rollouts = fly(GaussianFixSensor(loc))
    assert len(seen) == 6 and all(isinstance(o, Observation) for o in seen)
    assert {f.name for f in dataclasses.fields(Observation)} == {"time_s", "x", "y", "z"}
    # the same fix errors, drawn afresh from the vehicles' streams
    reference = GaussianFixSensor(loc)
    reference.reset(VehicleStreams.from_seed(4, np.arange(6)))
    for k, observation in enumerate(seen):
        truth = np.stack([rollouts.track_x[:, k], rollouts.track_y[:, k],
                          rollouts.track_z[:, k]], axis=1)
        np.testing.assert_array_equal(observation.time_s,
                                      rollouts.start_time_s + k * 4 * HOUR)
        given = np.stack([observation.x, observation.y, observation.z], axis=1)
        error = reference.fix_errors(np.arange(6), observation.time_s)
        np.testing.assert_allclose(given - truth, error, rtol=0, atol=1e-9)
        assert np.all(np.abs(given - truth)[:, :2] > 1e-3)  # never the truth itself
    diagnostics = rollouts.diagnostics
    assert diagnostics["sensor_model"] == "gaussian_fix"
    assert diagnostics["sensor_sigma_m"] == "500/500/3"


def test_a_perfect_sensor_gives_the_truth():
    seen, rollouts = fly(PerfectSensor())
    for k, observation in enumerate(seen):
        np.testing.assert_array_equal(observation.x, rollouts.track_x[:, k])
        np.testing.assert_array_equal(observation.z, rollouts.track_z[:, k])
    assert rollouts.diagnostics["sensor_model"] == "perfect"
    seen_default, _ = fly(None)  # simulate's default sensor is the perfect one
    np.testing.assert_array_equal(seen_default[-1].x, seen[-1].x)


def test_ended_vehicles_are_observed_as_nan():
    sensor = GaussianFixSensor()
    sensor.reset(VehicleStreams.from_seed(0, np.arange(3)))
    x = np.array([1.0, np.nan, 3.0])
    observation = sensor.observe(np.zeros(3), x, x, -x)
    assert np.isnan(observation.x[1]) and np.isfinite(observation.x[[0, 2]]).all()
    np.testing.assert_array_equal(observation.live, [True, False, True])


def test_each_policy_has_its_sensing_model():
    assert all(isinstance(sensor_for(name), PerfectSensor)
               for name in ("uncontrolled", "depth_fraction", "mdp"))
    assert isinstance(sensor_for("qmdp"), GaussianFixSensor)
    with pytest.raises(ValueError, match="unknown policy"):
        sensor_for("pomcp")
