"""The clairvoyant oracle (``simulation.oracle``) against known answers: the depth path and its
dwell fractions by hand, a uniform current (distance over speed, to one decision period), a
current that reverses in time layer by layer (a clairvoyant vehicle switches layers and keeps
going; no fixed depth arrives; the oracle lies between the bound ∫ max_z u dt and that bound
plus its resolution), an end region out of reach, and the regret of hand-made rollouts; each
time with the oracle's plan flown in the simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from support import make_rollouts

from icenav.config import EndRegionConfig, ExperimentConfig, PlannerConfig, VehicleConfig
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.regions import build_region
from icenav.simulation.oracle import clairvoyant_arrivals, depth_path, dwell_fractions, regret
from icenav.simulation.outcomes import Outcome

HOUR = 3600.0
U = 0.1  # m/s


def test_the_depth_path_follows_the_depth_keeping_law():
    vehicle = VehicleConfig(depth_time_constant_s=1200.0, ascent_rate_m_s=0.1,
                            descent_rate_m_s=0.1)
    # within rate·τ = 120 m: an exponential approach, z(t) = d (1 − exp(−t/τ))
    path = depth_path(np.array([50.0, -50.0]), 4 * HOUR, vehicle, 480)
    t = (np.arange(480) + 0.5) * 30.0
    assert path[:, 0] == pytest.approx(50.0 * (1 - np.exp(-t / 1200.0)), abs=1e-9)
    assert path[:, 1] == pytest.approx(-path[:, 0])
    # 1000 m down: 0.1 m/s until 120 m short of the target, then exponential
    deep = depth_path(np.array([-1000.0]), 4 * HOUR, vehicle, 480)[:, 0]
    ramp = t < 8800.0
    assert deep[ramp] == pytest.approx(-0.1 * t[ramp], abs=0.1 * 30.0)
    assert deep[-1] == pytest.approx(-1000.0 + 120.0 * math.exp(-(14400 - 8800) / 1200),
                                     abs=1.0)


def test_dwell_fractions_share_the_period_along_the_path():
    # a fast loop (τ = 1 s) at 0.01 m/s through 10 m levels: 1000 s per level, exactly
    vehicle = VehicleConfig(depth_time_constant_s=1.0, ascent_rate_m_s=0.01,
                            descent_rate_m_s=0.01)
    dwell = dwell_fractions(5, 10.0, 8000.0, vehicle)
    assert dwell.sum(axis=1) == pytest.approx(np.ones(9))
    stay = dwell[4]
    assert stay[4] == pytest.approx(1.0) and stay.sum() == pytest.approx(1.0)
    down3 = dwell[4 + 3, 4:8]  # three levels deeper: 3000 s of transit, 5000 s at the target
    assert down3 == pytest.approx(np.array([500, 1000, 1000, 5500]) / 8000.0, abs=2e-3)
    up2 = dwell[4 - 2, 2:5][::-1]  # two levels up
    assert up2 == pytest.approx(np.array([500, 1000, 6500]) / 8000.0, abs=2e-3)


def channel(u, times, length_m: float = 40_000.0):
    """A channel along x under ice, 1 km cells, 25 m levels (level 0 dry: ice), 125 m deep."""
    nx = round(length_m / 1000.0)
    hfac = np.ones((5, 5, nx))
    hfac[0] = 0.0
    ds = make_dataset(shape=(5, 5, nx), spacing=(25.0, 1000.0, 1000.0), times=times, u=u,
                      hfac_c=hfac, attrs={"icenav_cyclic": 1})
    return Cavity(ds, cyclic=True)


def oracle_of(cavity, box, start, t0, period_s, horizon_days=10.0, stride_z=25.0):
    planner = PlannerConfig(stride_xy_m=1000.0, stride_z_m=stride_z, decision_period_s=period_s)
    region = build_region(cavity.geometry, EndRegionConfig(name="end", box=box), planner)
    return clairvoyant_arrivals(
        cavity, [region], start, np.asarray(t0, dtype=np.float64), planner=planner,
        vehicle=VehicleConfig(depth_rating_m=500.0),
        experiment=ExperimentConfig(horizon_days=horizon_days), progress=False)


def test_in_a_uniform_current_the_oracle_takes_distance_over_speed():
    cavity = channel(lambda x, y, z, t: U + 0 * (x + y + z + t), np.arange(3) * HOUR)
    result = oracle_of(cavity, (30000.0, 40000.0, 0.0, 5000.0), (2500.0, 2500.0, -62.5),
                       [0.0, 1000.0], 4 * HOUR)
    best = 27500.0 / U  # to the region's face at x = 30 km
    # an arrival counts at the end of the decision period it happens in
    assert np.all((result.arrival_time_s >= best) & (result.arrival_time_s <= best + 4 * HOUR))
    # flown in the simulator, the plan arrives at the internal step it gets there
    assert result.flown_arrival_time_s == pytest.approx(np.full(2, best), abs=1200.0)
    assert result.resolution["stride_z_m"] == 25.0 and result.resolution["states"] > 0


def reversing(x, y, z, t):
    """The water above −62.5 m flows east for the first 24 h of every 48 h and west for the
    next 24 h; the water below does the opposite."""
    sign = np.where(np.mod(t, 48 * HOUR) < 24 * HOUR, 1.0, -1.0)
    return U * sign * np.where(z > -62.5, 1.0, -1.0) + 0 * (x + y)


def test_a_clairvoyant_vehicle_rides_a_current_that_reverses_layer_by_layer():
    cavity = channel(reversing, np.arange(17) * 3 * HOUR)
    period = 1.5 * HOUR
    start = (2500.0, 2500.0, -37.5)
    result = oracle_of(cavity, (32000.0, 40000.0, 0.0, 5000.0), start, [0.0], period)
    # the bound of any depth-only vehicle: moving at the fastest current of its column
    t = np.arange(0.0, 10 * 86400.0, 60.0)
    zs = np.linspace(-25.0, -125.0, 41)
    u, _, _ = cavity.flow.rates(np.full((t.size, zs.size), 2500.0).ravel(),
                                np.full(t.size * zs.size, 2500.0),
                                np.broadcast_to(zs, (t.size, zs.size)).ravel(),
                                np.repeat(t, zs.size))
    covered = np.cumsum(u.reshape(t.size, zs.size).max(axis=1) * 60.0)
    bound = t[np.argmax(covered >= 32000.0 - start[0])] + 60.0
    # by hand: U all the way but for half of each 3-hour ramp between snapshots around a
    # reversal (21–24 h, 45–48 h and 69–72 h before the 86 h it takes)
    assert bound == pytest.approx(29500.0 / U + 3 * 1.5 * HOUR, abs=120.0)
    arrival = float(result.arrival_time_s[0])
    assert bound <= arrival <= bound + 2 * period
    # its plan, flown in the simulator, switches layers too: no faster than the bound
    assert bound <= float(result.flown_arrival_time_s[0]) <= bound + 2 * period
    # no fixed depth gets there: each layer goes back and forth
    assert abs(covered[-1]) > 0
    one_layer = np.cumsum(u.reshape(t.size, zs.size)[:, 4] * 60.0)
    assert one_layer.max() < 32000.0 - start[0]


def test_an_end_region_out_of_reach_is_never_reached():
    cavity = channel(lambda x, y, z, t: U + 0 * (x + y + z + t), np.arange(3) * HOUR)
    result = oracle_of(cavity, (0.0, 2000.0, 0.0, 5000.0), (20500.0, 2500.0, -62.5),
                       [0.0, 500.0, 7200.0], 4 * HOUR)
    assert np.isnan(result.arrival_time_s).all() and not result.reached.any()
    assert np.isnan(result.flown_arrival_time_s).all()


def test_regret_counts_missed_vehicles_time_ratios_and_the_oracle_shortfalls():
    reached, lost = Outcome.REACHED, Outcome.GROUNDED
    batch = make_rollouts("p", [reached, reached, lost, reached, lost],
                          [100.0, 300.0, np.nan, 50.0, np.nan])
    oracle = np.array([80.0, 150.0, 90.0, np.nan, np.nan]) * HOUR
    found = regret(batch, oracle, 4 * HOUR)
    assert found["oracle_reached_fraction"] == pytest.approx(3 / 5)
    assert found["missed_fraction"] == pytest.approx(1 / 5)  # vehicle 2
    assert found["time_ratio_median"] == pytest.approx(np.median([100 / 80, 300 / 150]))
    assert found["beats_oracle"] == 1  # vehicle 3 arrives where the oracle finds no way
    with pytest.raises(ValueError, match="5 vehicles of policy 'p' but 2 oracle"):
        regret(batch, oracle[:2], 4 * HOUR)
