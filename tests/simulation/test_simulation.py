"""The vehicle simulator against known answers: analytic flows, hand-built outcomes, hand-computed
depth keeping and energy, seeds and batch splits."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from support import with_snapshot_cache

from icenav.config import ExperimentConfig, PlannerConfig, VehicleConfig
from icenav.guidance import DepthFraction, Drift
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.regions import Region
from icenav.simulation import Outcome, internal_step, montecarlo, simulate, start_time_window
from icenav.simulation.integrate import max_horizontal_speed
from icenav.simulation.montecarlo import release_batches
from icenav.simulation.outcomes import ROW_FIELDS
from icenav.simulation.vehicle import buoyancy_speed

DAY = 86400.0
HOUR = 3600.0


def ice_cavity(u=None, v=None, w=None, *, shape=(10, 30, 30), spacing=(20.0, 1000.0, 1000.0),
               times=(0.0, 10 * DAY), hfac=None, cyclic=None) -> Cavity:
    """A cavity under a flat ice shelf one level thick (level 0 is ice), 1 km cells."""
    zero = lambda x, y, z, t: 0.0 * x  # noqa: E731
    if hfac is None:
        hfac = np.ones(shape)
        hfac[0] = 0.0
    ds = make_dataset(shape=shape, spacing=spacing, times=np.asarray(times, dtype=float),
                      u=u or zero, v=v or zero, w=w or zero, hfac_c=hfac)
    return Cavity(ds, cyclic=cyclic)


class ConstantTarget:
    """Test controller: the same commanded depth (m) for every vehicle at every decision."""

    name = "constant"

    def __init__(self, target: float):
        self.target = target

    def reset(self, n, streams):
        """Stateless."""

    def command(self, observation):
        return np.full(observation.n, self.target)


#: a depth-keeping τ short enough to settle within 1e-6 m during one 4-h decision
SETTLING_VEHICLE = VehicleConfig(depth_time_constant_s=600.0)


def run(cavity, controller=None, *, start, n=1, regions=(), horizon_days=1.0,
        decision_s=4 * HOUR, integrator="rk4", vehicle=None, seed=0, max_cell_fraction=0.25,
        **kw):
    experiment = ExperimentConfig(horizon_days=horizon_days, integrator=integrator, seed=seed,
                                  rollouts=n, max_cell_fraction=max_cell_fraction)
    return simulate(cavity, controller or Drift(), start_xyz=start, n=n, regions=list(regions),
                    vehicle=vehicle or SETTLING_VEHICLE,
                    planner=PlannerConfig(decision_period_s=decision_s), experiment=experiment,
                    progress=False, **kw)


# ----------------------------------------------------------------------------- advection
@pytest.mark.parametrize("integrator", ["rk4", "euler"])
@pytest.mark.parametrize("sign", [+1.0, -1.0], ids=["forward", "backward"])
def test_uniform_flow_is_exact_across_faces(integrator, sign):
    u0, v0 = sign * 0.1, sign * 0.05
    cavity = ice_cavity(lambda x, y, z, t: u0 + 0 * x, lambda x, y, z, t: v0 + 0 * x)
    start = (15000.0, 15000.0, -90.0)
    r = run(cavity, start=start, horizon_days=0.5, integrator=integrator, start_times=0.0)
    assert r.status[0] == Outcome.TIMEOUT
    t = r.track_time_s[0]
    assert np.allclose(t, np.arange(4) * 4 * HOUR)
    # 4.32 km east and 2.16 km north (or back): the vehicle crosses 4 x faces and 2 y faces
    np.testing.assert_allclose(r.track_x[0], start[0] + u0 * t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(r.track_y[0], start[1] + v0 * t, rtol=0, atol=1e-6)
    np.testing.assert_allclose(r.track_z[0], start[2], rtol=0, atol=1e-9)


OMEGA = 2 * np.pi / DAY  # solid-body rotation, one revolution a day
CENTRE = 15000.0
RADIUS = 5000.0


@functools.cache
def rotation_run(integrator: str):
    cavity = ice_cavity(lambda x, y, z, t: -OMEGA * (y - CENTRE),
                        lambda x, y, z, t: OMEGA * (x - CENTRE))
    # max_cell_fraction 1: the step is the depth time constant (600 s, 144 steps a day)
    return run(cavity, start=(CENTRE + RADIUS, CENTRE, -90.0), horizon_days=1.0,
               integrator=integrator, start_times=0.0, max_cell_fraction=1.0)


ROTATION_TOLERANCES = [
    # integrator, |r/r0 − 1| allowed, position error allowed (m) over one revolution
    pytest.param("rk4", 1e-7, 5e-3, id="rk4"),
    pytest.param("euler", 0.2, 3000.0, id="euler"),
]


@pytest.mark.parametrize(("integrator", "radius_tol", "position_tol"), ROTATION_TOLERANCES)
def test_solid_body_rotation(integrator, radius_tol, position_tol):
    r = rotation_run(integrator)
    t = r.track_time_s[0]
    dx, dy = r.track_x[0] - CENTRE, r.track_y[0] - CENTRE
    error = np.hypot(dx - RADIUS * np.cos(OMEGA * t), dy - RADIUS * np.sin(OMEGA * t))
    assert np.max(np.abs(np.hypot(dx, dy) / RADIUS - 1)) <= radius_tol
    assert error.max() <= position_tol
    dt = r.diagnostics["internal_step_s"]
    steps = np.rint(t / dt)
    h = 1j * OMEGA * dt
    if integrator == "euler":
        # Euler multiplies (x − x0) + i(y − y0) by (1 + iΩdt) per step, exactly.
        discrete = RADIUS * (1 + h) ** steps
        np.testing.assert_allclose(dx, discrete.real, atol=1e-6)
        np.testing.assert_allclose(dy, discrete.imag, atol=1e-6)
    else:
        # RK4's amplification |1 + h + h²/2 + h³/6 + h⁴/24| at h = iΩdt
        gain = abs(1 + h + h**2 / 2 + h**3 / 6 + h**4 / 24)
        np.testing.assert_allclose(np.hypot(dx, dy), RADIUS * gain**steps, rtol=1e-12)


def test_rk4_error_far_below_euler_in_rotation():
    def final_error(r):
        return math.hypot(r.track_x[0, -1] - (CENTRE + RADIUS), r.track_y[0, -1] - CENTRE)

    rk4, euler = final_error(rotation_run("rk4")), final_error(rotation_run("euler"))
    assert euler > 500.0 and rk4 < 1e-5 * euler


@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_flow_linear_in_time_at_coarse_snapshots(integrator):
    """u = a + b·t stored every 12 h: RK4 is exact; Euler lags by b·T·dt/2 (derivation: Euler
    sums dt·(a + b(t0 + k·dt)) over k < N, which is the exact a·T + b(t0·T + T²/2) minus
    b·dt²·N/2 = b·T·dt/2)."""
    a, b = 0.02, 2e-7
    cavity = ice_cavity(lambda x, y, z, t: a + b * t + 0 * x, times=np.arange(7) * 12 * HOUR)
    t0 = 3 * HOUR + 17.0  # between snapshots
    x_start = 3000.0
    r = run(cavity, start=(x_start, 15000.0, -90.0), horizon_days=1.0, integrator=integrator,
            start_times=t0)
    elapsed = r.track_time_s[0]
    exact = x_start + a * elapsed + b * (t0 * elapsed + elapsed**2 / 2)
    dt = r.diagnostics["internal_step_s"]
    expected = exact if integrator == "rk4" else exact - b * elapsed * dt / 2
    np.testing.assert_allclose(r.track_x[0], expected, rtol=0, atol=1e-6)
    if integrator == "euler":
        assert b * elapsed[-1] * dt / 2 > 5.0  # the lag is well resolved


# ----------------------------------------------------------------------------- internal step
def test_internal_step_resolves_the_fastest_current():
    cavity = ice_cavity(lambda x, y, z, t: 0.3 + 0.2 * np.sin(t / DAY) + 0 * x,
                        lambda x, y, z, t: -0.4 + 0 * x, times=np.arange(5) * DAY)
    u_max = float(np.abs(cavity.dataset["U"]).max())
    speed = max_horizontal_speed(cavity)
    assert speed == pytest.approx(math.hypot(u_max, 0.4), rel=1e-12)
    assert max_horizontal_speed(cavity) is speed  # cached
    step = internal_step(cavity, 4 * HOUR, 0.25, 600.0)
    assert step.dt_s * step.steps_per_decision == pytest.approx(4 * HOUR, rel=1e-14)
    assert step.dt_s * speed <= 0.25 * 1000.0 * (1 + 1e-12)
    assert (4 * HOUR / (step.steps_per_decision - 1)) * speed > 0.25 * 1000.0
    slow = internal_step(ice_cavity(), 4 * HOUR, 0.25, 600.0)  # no flow: τ limits the step
    assert slow.dt_s == 600.0 and slow.steps_per_decision == 24


def test_max_speed_scan_is_chunked_for_dask_records():
    cavity = ice_cavity(lambda x, y, z, t: 0.1 * np.cos(t / DAY) + 0 * x,
                        lambda x, y, z, t: 0.05 + 0 * x, times=np.arange(6) * DAY)
    ds = cavity.dataset.chunk({"time": 1})
    lazy = Cavity(ds)
    assert max_horizontal_speed(lazy) == pytest.approx(max_horizontal_speed(cavity), rel=1e-12)


# ----------------------------------------------------------------------------- outcomes
def test_reaching_a_box_records_arrival_and_region_index():
    cavity = ice_cavity(lambda x, y, z, t: 0.1 + 0 * x)
    regions = [Region("elsewhere", 1.0, box=(0, 30000, 25000, 30000)),
               Region("box", 5.0, box=(10000, 12000, 10000, 20000))]
    r = run(cavity, start=(5000.0, 15000.0, -90.0), regions=regions, horizon_days=2.0,
            start_times=0.0)
    dt = r.diagnostics["internal_step_s"]
    arrival = math.ceil(5000.0 / 0.1 / dt) * dt  # end of the first step inside the box
    assert r.status[0] == Outcome.REACHED and r.region_index[0] == 1
    assert r.arrival_time_s[0] == pytest.approx(arrival, abs=1e-6)
    assert r.end_time_s[0] == pytest.approx(arrival, abs=1e-6)
    fx, fy, fz = r.final_positions()
    assert fx[0] == pytest.approx(5000.0 + 0.1 * arrival, abs=1e-6)
    assert r.energy_j[0] == pytest.approx(VehicleConfig().hotel_power_w * arrival, rel=1e-12)
    k = int(arrival // (4 * HOUR))  # recorded at decisions 0..k, final position after them
    assert np.isfinite(r.track_x[0, :k + 2]).all() and np.isnan(r.track_x[0, k + 2:]).all()
    assert r.track_time_s[0, k + 1] == pytest.approx(arrival)


def test_swept_out_of_the_domain_through_open_water():
    shape = (10, 30, 30)
    hfac = np.ones(shape)
    hfac[0, :, :25] = 0.0  # ice over columns 0..24; open water in the last five (within 5 km)
    cavity = ice_cavity(lambda x, y, z, t: 0.2 + 0 * x, shape=shape, hfac=hfac)
    assert not cavity.geometry.sea(5000.0).any()
    r = run(cavity, start=(20000.0, 15000.0, -90.0), horizon_days=2.0, start_times=0.0)
    xmax = cavity.grid.xc[-1]  # wet bounding box: the last column centre
    dt = r.diagnostics["internal_step_s"]
    assert r.status[0] == Outcome.SWEPT
    fx = r.final_positions()[0][0]
    assert xmax < fx <= xmax + 0.2 * dt * 1.001


def test_leaving_the_domain_under_the_ice_is_grounding_not_swept():
    """Regression: in a closed cavity entirely under ice (isomip-like) a vehicle carried past the
    outermost column by a wall was counted as swept to sea."""
    cavity = ice_cavity(lambda x, y, z, t: 0.2 + 0 * x)
    r = run(cavity, start=(20000.0, 15000.0, -90.0), horizon_days=2.0, start_times=0.0)
    assert r.status[0] == Outcome.GROUNDED
    assert r.final_positions()[0][0] > cavity.grid.xc[-1] - 0.5 * 1000.0


def test_swept_to_sea_beyond_the_margin():
    shape = (10, 30, 30)
    hfac = np.ones(shape)
    hfac[0, :, :15] = 0.0  # ice over columns 0..14; open water east of x = 15 km
    cavity = ice_cavity(lambda x, y, z, t: 0.1 + 0 * x, shape=shape, hfac=hfac)
    assert cavity.geometry.ice_front[:, 14].all()
    r = run(cavity, start=(5000.0, 15000.0, -90.0), horizon_days=5.0, start_times=0.0)
    # ice front at column 14 (x = 14.5 km); 'sea' = open columns more than 5 km away: from
    # column 20 (6 km), whose west face is at x = 20 km
    assert r.status[0] == Outcome.SWEPT
    fx = r.final_positions()[0][0]
    dt = r.diagnostics["internal_step_s"]
    assert 20000.0 <= fx < 20000.0 + 0.1 * dt * 1.01


def test_grounded_against_a_wall():
    shape = (10, 30, 30)
    hfac = np.ones(shape)
    hfac[0] = 0.0
    hfac[:, :, 12:15] = 0.0  # a rock wall, full depth, at x = 12..15 km
    cavity = ice_cavity(lambda x, y, z, t: 0.1 + 0 * x, shape=shape, hfac=hfac)
    r = run(cavity, start=(5000.0, 15000.0, -90.0), horizon_days=3.0, start_times=0.0)
    assert r.status[0] == Outcome.GROUNDED
    fx = r.final_positions()[0][0]
    # the column quad becomes non-navigable past the last wet centre (x = 11.5 km); U falls to
    # 0 at the closed face x = 12 km, so the vehicle is caught between them
    assert 11500.0 < fx < 12000.0
    assert r.end_time_s[0] < 3 * DAY


def test_timeout_without_flow():
    cavity = ice_cavity()
    horizon = 0.75  # 4.5 decision periods: the last one is cut short
    r = run(cavity, start=(5000.0, 15000.0, -90.0), n=3, horizon_days=horizon)
    assert (r.status == Outcome.TIMEOUT).all()
    np.testing.assert_allclose(r.end_time_s - r.start_time_s, horizon * DAY)
    assert r.track_time_s.shape == (3, 6)  # 5 decisions and the final record
    np.testing.assert_allclose(r.track_time_s[0], np.r_[np.arange(5) * 4 * HOUR, horizon * DAY])
    np.testing.assert_allclose(r.track_x, 5000.0)
    np.testing.assert_allclose(r.energy_j, VehicleConfig().hotel_power_w * horizon * DAY)
    assert np.isnan(r.arrival_time_s).all() and (r.region_index == -1).all()


def test_start_inside_a_region_is_reached_at_once():
    cavity = ice_cavity(lambda x, y, z, t: 0.1 + 0 * x)
    r = run(cavity, start=(5000.0, 15000.0, -90.0), regions=[Region("here", 1.0)])
    assert r.status[0] == Outcome.REACHED and r.arrival_time_s[0] == 0.0
    assert r.energy_j[0] == 0.0 and np.isnan(r.track_x[0, 1:]).all()


def test_without_an_ice_front_open_water_is_not_sea():
    open_water = Cavity(make_dataset(shape=(10, 30, 30), spacing=(20.0, 1000.0, 1000.0),
                                     times=np.array([0.0, 2 * DAY])))
    assert not open_water.geometry.ice.any()
    r = run(open_water, start=(5000.0, 15000.0, -90.0), horizon_days=0.25)
    assert r.status[0] == Outcome.TIMEOUT


def test_bad_arguments_are_named():
    cavity = ice_cavity()
    with pytest.raises(ValueError, match="start_xyz must be"):
        run(cavity, start=np.zeros((2, 3)), n=3)
    with pytest.raises(ValueError, match=r"start_times\[0\]"):
        run(cavity, start=(5000.0, 15000.0, -90.0), start_times=9.5 * DAY)

    class Broken(ConstantTarget):
        def command(self, observation):
            return np.zeros(1)

    with pytest.raises(ValueError, match="controller 'constant' returned shape"):
        run(cavity, Broken(-50.0), start=(5000.0, 15000.0, -90.0), n=2)


def test_start_outside_navigable_water_is_an_error():
    with pytest.raises(ValueError, match="start_xyz of vehicle 0.*not in navigable water"):
        run(ice_cavity(), start=(5000.0, 15000.0, -5.0))  # inside the ice


# ----------------------------------------------------------------------------- vertical control
W_DOWN = -0.02


def deep_cavity(w_value: float) -> Cavity:
    """1000 m of water under 25 m of ice, uniform vertical current between −50 and −975 m."""
    return ice_cavity(w=lambda x, y, z, t: w_value + 0 * x, shape=(40, 12, 12),
                      spacing=(25.0, 1000.0, 1000.0))


def test_controlled_vehicle_settles_and_holds_against_a_downwelling():
    vehicle = SETTLING_VEHICLE
    cavity = deep_cavity(W_DOWN)
    z0, target = -600.0, -500.0
    r = run(cavity, ConstantTarget(target), start=(6000.0, 6000.0, z0), horizon_days=1 / 3,
            vehicle=vehicle, start_times=0.0)
    np.testing.assert_allclose(r.track_z[0, 1:], target, atol=1e-6)  # held at every decision
    assert np.isfinite(r.track_target_z[0]).all()
    elapsed = DAY / 3
    # c = dz/dt − w > 0 throughout, so ∫c dt = (z_T − z_0) − w·T
    ascent = (target - z0) - W_DOWN * elapsed
    expected = vehicle.hotel_power_w * elapsed + vehicle.ascent_energy_j_per_m * ascent
    assert r.energy_j[0] == pytest.approx(expected, rel=1e-9)


def test_rate_limited_climb_then_exponential_approach():
    vehicle = VehicleConfig()
    cavity = deep_cavity(W_DOWN)
    z0, target = -950.0, -100.0
    r = run(cavity, ConstantTarget(target), start=(6000.0, 6000.0, z0), horizon_days=1 / 3,
            decision_s=HOUR, vehicle=vehicle, start_times=0.0)
    net = W_DOWN + vehicle.ascent_rate_m_s  # 0.08 m/s while the gap exceeds τ·0.08 = 48 m
    limited = (target - z0 - vehicle.depth_time_constant_s * net) / net
    t = r.track_time_s[0]
    early = t <= limited - 600.0
    np.testing.assert_allclose(r.track_z[0, early], z0 + net * t[early], atol=1e-9)
    late = t >= limited
    gap = vehicle.depth_time_constant_s * net * np.exp(-(t[late] - limited)
                                                       / vehicle.depth_time_constant_s)
    # the exponential approach is resolved by steps of τ: a few per cent of the remaining gap
    np.testing.assert_allclose(target - r.track_z[0, late], gap, atol=0.05 * gap[0])


@pytest.mark.parametrize(("w_value", "target", "net"), [
    (-0.15, -300.0, -0.05),  # downwelling stronger than the ascent rate: sinks at w + 0.1
    (+0.15, -700.0, +0.05),  # upwelling stronger than the descent rate: rises at w − 0.1
])
def test_current_beyond_the_rate_limits_wins(w_value, target, net):
    cavity = deep_cavity(w_value)
    z0 = -500.0
    r = run(cavity, ConstantTarget(target), start=(6000.0, 6000.0, z0), horizon_days=1 / 24,
            decision_s=HOUR, start_times=0.0)
    assert r.track_z[0, -1] == pytest.approx(z0 + net * HOUR, abs=1e-9)


def test_uncontrolled_vehicle_moves_with_the_water():
    cavity = deep_cavity(W_DOWN)
    r = run(cavity, start=(6000.0, 6000.0, -500.0), horizon_days=1 / 6, start_times=0.0)
    assert r.track_z[0, -1] == pytest.approx(-500.0 + W_DOWN * 4 * HOUR, abs=1e-9)
    assert np.isnan(r.track_target_z[0]).all()
    assert r.energy_j[0] == pytest.approx(VehicleConfig().hotel_power_w * 4 * HOUR)


def test_depth_rating_and_ceiling_clip_the_target():
    vehicle = SETTLING_VEHICLE.model_copy(update={"depth_rating_m": 300.0})
    r = run(deep_cavity(0.0), ConstantTarget(-800.0), start=(6000.0, 6000.0, -200.0),
            vehicle=vehicle, start_times=0.0, horizon_days=1 / 3)
    np.testing.assert_allclose(r.track_z[0, 1:], -300.0, atol=1e-6)
    np.testing.assert_allclose(r.track_target_z[0], -300.0)
    assert r.energy_j[0] == pytest.approx(vehicle.hotel_power_w * DAY / 3)  # descent is free
    # a target above the ice base: the vehicle rises to the ice (−25 m) and stops pumping there
    r = run(deep_cavity(0.0), ConstantTarget(0.0), start=(6000.0, 6000.0, -200.0),
            vehicle=vehicle, start_times=0.0, horizon_days=1 / 3)
    np.testing.assert_allclose(r.track_z[0, 1:], -25.0, atol=1e-6)
    expected = vehicle.hotel_power_w * DAY / 3 + vehicle.ascent_energy_j_per_m * 175.0
    assert r.energy_j[0] == pytest.approx(expected, rel=1e-9)


def test_contact_with_the_sea_bed_holds_the_vehicle_there():
    r = run(deep_cavity(W_DOWN), start=(6000.0, 6000.0, -960.0), horizon_days=0.5,
            start_times=0.0)
    assert r.status[0] == Outcome.TIMEOUT
    assert r.track_z[0, -1] == pytest.approx(-1000.0, abs=1e-9)
    assert np.nanmin(r.track_z) >= -1000.0


def test_depth_fraction_policy_holds_three_quarters_of_the_column():
    cavity = deep_cavity(W_DOWN)
    r = run(cavity, DepthFraction(cavity.geometry, 0.75), start=(6000.0, 6000.0, -300.0),
            start_times=0.0, horizon_days=1 / 3)
    np.testing.assert_allclose(r.track_z[0, 1:], -25.0 - 0.75 * 975.0, atol=1e-6)


def test_the_buoyancy_speed_is_the_clipped_control_law():
    vehicle = VehicleConfig(depth_time_constant_s=100.0)
    z = np.array([-100.0, -100.0, -100.0, -100.0])
    w = np.array([0.0, -0.05, 0.3, 0.0])
    target = np.array([-90.0, -100.0, -100.0, np.nan])
    speeds = [buoyancy_speed(*point, vehicle.depth_time_constant_s, vehicle.descent_rate_m_s,
                             vehicle.ascent_rate_m_s) for point in zip(z, w, target, strict=True)]
    np.testing.assert_allclose(speeds, [0.1, 0.05, -0.1, 0.0])


# ----------------------------------------------------------------------------- start times, seeds
def time_varying_cavity(days=12.0, cyclic=None) -> Cavity:
    """Eddy plus a drift turning with a 3-day period, snapshots every 6 h for ``days``."""
    omega = 2 * np.pi / (3 * DAY)
    return ice_cavity(lambda x, y, z, t: 0.05 * np.cos(omega * t) - 1e-5 * (y - 15000.0),
                      lambda x, y, z, t: 0.05 * np.sin(omega * t) + 1e-5 * (x - 15000.0),
                      times=np.arange(0, days * DAY, 6 * HOUR), cyclic=cyclic)


def test_random_start_times_lie_in_the_record():
    cavity = time_varying_cavity()
    r = run(cavity, start=(15000.0, 15000.0, -90.0), n=200, horizon_days=1.0, decision_s=DAY)
    first, last = start_time_window(cavity.flow, DAY)
    assert first == 0.0 and last == cavity.flow.t_end - DAY
    assert r.start_time_s.min() >= first and r.start_time_s.max() <= last
    assert r.start_time_s.std() == pytest.approx((last - first) / math.sqrt(12), rel=0.2)


def test_record_shorter_than_the_horizon_needs_cyclic():
    cavity = time_varying_cavity(days=1.0)  # 4 snapshots: 18 h of record
    with pytest.raises(ValueError, match="--cyclic"):
        run(cavity, start=(15000.0, 15000.0, -90.0), horizon_days=1.5)
    looped = time_varying_cavity(days=1.0, cyclic=True)
    assert looped.flow.period == DAY
    r = run(looped, start=(15000.0, 15000.0, -90.0), n=50, horizon_days=1.5, decision_s=DAY)
    assert (r.start_time_s >= 0).all() and (r.start_time_s < DAY).all()
    assert r.start_time_s.max() > 0.75 * DAY  # beyond the last snapshot: the loop is used
    assert (r.status == Outcome.TIMEOUT).all()


def test_same_seed_same_results_different_seed_different_results():
    cavity = time_varying_cavity()
    kw = dict(start=(15000.0, 15000.0, -90.0), n=6, horizon_days=1.0)
    a, b, c = run(cavity, seed=3, **kw), run(cavity, seed=3, **kw), run(cavity, seed=4, **kw)
    for name in ("start_time_s", "track_x", "track_y", "track_z", "energy_j", "status"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.start_time_s, c.start_time_s)
    assert not np.allclose(a.track_x[:, -1], c.track_x[:, -1])
    gen = run(cavity, rng=np.random.default_rng(3), **kw)
    again = run(cavity, rng=np.random.default_rng(3), **kw)
    np.testing.assert_array_equal(gen.track_x, again.track_x)


def test_a_split_batch_gives_identical_per_vehicle_results():
    cavity = time_varying_cavity()
    starts = np.column_stack([np.linspace(12000, 18000, 7), np.full(7, 15000.0),
                              np.linspace(-60, -150, 7)])
    kw = dict(horizon_days=1.0, seed=11)
    whole = run(cavity, DepthFraction(cavity.geometry), start=starts, n=7, **kw)
    parts = [run(cavity, DepthFraction(cavity.geometry), start=starts[ids], n=ids.size,
                 vehicle_ids=ids, **kw) for ids in (np.array([0, 1, 2]), np.arange(3, 7))]
    for name in ("status", "start_time_s", "end_time_s", "energy_j", "track_x", "track_y",
                 "track_z", "track_target_z", "track_time_s"):
        np.testing.assert_array_equal(getattr(whole, name),
                                      np.concatenate([getattr(p, name) for p in parts]))


class PerDecisionDrift(Drift):
    """Drift without the ``uncontrolled`` declaration: flown one decision period per call."""

    uncontrolled = False


@pytest.mark.parametrize("max_steps", [None, 40], ids=["one call", "calls of 40 steps"])
def test_an_uncontrolled_policy_flies_on_through_its_decisions_to_the_bit(monkeypatch,
                                                                           max_steps):
    """Several decision periods per compiled call give the rows of one period at a time:
    vehicles reach a box, leave the domain and time out within the calls, and the last period
    is shorter than the others."""
    if max_steps is not None:
        monkeypatch.setattr(montecarlo.FlightKernel, "max_steps", staticmethod(
            lambda n: max_steps))
    cavity = time_varying_cavity()
    starts = np.column_stack([np.linspace(3000, 27000, 25), np.linspace(27000, 3000, 25),
                              np.linspace(-40, -170, 25)])
    regions = [Region("box", 1.0, box=(14000, 18000, 12000, 18000))]
    kw = dict(start=starts, n=25, regions=regions, horizon_days=2.3, decision_s=3 * HOUR,
              seed=5)
    flown_on, in_turn = run(cavity, Drift(), **kw), run(cavity, PerDecisionDrift(), **kw)
    assert {Outcome.REACHED, Outcome.GROUNDED, Outcome.TIMEOUT} <= set(flown_on.status)
    for name in (*ROW_FIELDS, "track_time_s", "track_x", "track_y", "track_z",
                 "track_target_z", "track_estimate_x", "track_estimate_y"):
        np.testing.assert_array_equal(getattr(flown_on, name), getattr(in_turn, name),
                                      err_msg=name)


def test_a_controller_declared_uncontrolled_may_not_command_a_depth():
    class Liar(ConstantTarget):
        uncontrolled = True

    with pytest.raises(RuntimeError, match="'constant' is declared uncontrolled"):
        run(ice_cavity(), Liar(-100.0), start=(15000.0, 15000.0, -90.0), start_times=0.0)


@pytest.mark.parametrize("cyclic", [False, True])
def test_release_batches_span_what_the_cache_holds(cyclic):
    """A 6-snapshot cache of a 6-hourly record: a group spans 4 intervals (24 h) of release
    times, counted from its first; cyclic times count modulo the 12-day period."""
    cavity = time_varying_cavity(cyclic=cyclic)
    t0 = np.array([0, 30, 10, 24, 25, 100, 49, 12 * 24 + 5]) * HOUR
    if not cyclic:
        t0 = t0[:-1]
    small = with_snapshot_cache(cavity, 6)
    assert small.flow.cache_info().capacity == 6
    got = [b.tolist() for b in release_batches(small.flow, t0)]
    assert got == ([[0, 7, 2, 3], [4, 1, 6], [5]] if cyclic else [[0, 2, 3], [4, 1, 6], [5]])
    whole = release_batches(cavity.flow, t0)  # the record is in memory: one group, as given
    assert len(whole) == 1 and whole[0].tolist() == list(range(t0.size))


def test_release_groups_fly_as_the_whole_record_and_read_it_once(monkeypatch):
    """Rollouts through a 6-snapshot cache equal those on the record in memory, bitwise. The
    release groups fly interleaved in model time, so the record is read once along their way:
    at most the stretch from the first release to the last arrival plus a cache of snapshots,
    however many groups there are. Flown one group after another, each group reads its own
    stretch (about the 4-day horizon): 171 reads against 64 here (9 groups)."""
    cavity = time_varying_cavity(cyclic=True)
    starts = np.column_stack([np.linspace(12000, 18000, 40), np.full(40, 15000.0),
                              np.linspace(-60, -150, 40)])
    kw = dict(start=starts, n=40, horizon_days=4.0, seed=5, max_cell_fraction=1.0,
              vehicle=VehicleConfig())
    want = run(cavity, DepthFraction(cavity.geometry), **kw)
    small = with_snapshot_cache(cavity, 6)
    got = run(small, DepthFraction(small.geometry), **kw)
    for name in ROW_FIELDS:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert got.diagnostics == want.diagnostics
    step = internal_step(cavity, 4 * HOUR, 1.0, VehicleConfig().depth_time_constant_s).dt_s
    groups = release_batches(small.flow, want.start_time_s, step)
    stretch = (np.nanmax(want.end_time_s) - want.start_time_s.min()) / (6 * HOUR)
    loads = small.flow.cache_info().loads
    assert len(groups) >= 6 and loads <= stretch + 6 + 1

    together = montecarlo._Flight.interleave
    in_turn = with_snapshot_cache(cavity, 6)
    monkeypatch.setattr(montecarlo._Flight, "interleave", lambda self, flights, offsets: [
        together(self, [f], [o])[0] for f, o in zip(flights, offsets, strict=True)])
    alone = run(in_turn, DepthFraction(in_turn.geometry), **kw)
    np.testing.assert_array_equal(alone.track_x, want.track_x)
    assert in_turn.flow.cache_info().loads >= 2.5 * loads


def test_rollouts_take_reorders_rows():
    cavity = time_varying_cavity()
    r = run(cavity, start=(15000.0, 15000.0, -90.0), n=4, horizon_days=0.5)
    rows = np.array([2, 0, 3])
    picked = r.take(rows)
    for name in ROW_FIELDS:
        np.testing.assert_array_equal(getattr(picked, name), getattr(r, name)[rows])
    assert picked.n == 3 and picked.diagnostics == r.diagnostics


def test_nothing_is_swept_to_sea_in_isomip(isomip_dir):
    """../shared/data/isomip is closed and entirely under ice (no open water, walls and a
    periodic wrap onto them): a vehicle that leaves its wet columns' bounding box, on any side,
    hits a wall; it is grounded, never swept to sea."""
    from icenav.config import DataConfig
    from icenav.ocean.sources import open_source
    from icenav.simulation.outcomes import Domain

    cavity = open_source(DataConfig(path=str(isomip_dir), delta_t_s=1800.0, cyclic=True))
    geometry = cavity.geometry
    assert not (geometry.wet & ~geometry.ice).any()  # no open water anywhere
    domain = Domain(geometry, sea_margin_km=5.0)
    xmin, xmax, ymin, ymax = domain.box
    along_x = np.linspace(xmin, xmax, 41)
    along_y = np.linspace(ymin, ymax, 41)
    beyond = 1000.0
    x = np.concatenate([np.full(41, xmin - beyond), np.full(41, xmax + beyond), along_x, along_x])
    y = np.concatenate([along_y, along_y, np.full(41, ymin - beyond), np.full(41, ymax + beyond)])
    assert not domain.swept(x, y).any()
    # and drifting vehicles released along its outermost wet columns never end swept
    g = cavity.grid
    ex = np.full(20, g.xc[-1] - 0.6 * (g.xc[-1] - g.xc[-2]))
    ey = np.linspace(g.yc[2], g.yc[-3], 20)
    ok, top, bottom = geometry.bounds_at(ex, ey)
    start = np.stack([ex, ey, 0.5 * (top + bottom)], axis=1)[ok]
    r = run(cavity, start=start, n=len(start), horizon_days=30.0, decision_s=5 * DAY,
            vehicle=VehicleConfig(depth_time_constant_s=3600.0))
    assert len(start) > 10 and not (r.status == Outcome.SWEPT).any()
