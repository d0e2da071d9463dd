"""The simulator's compiled step (``simulation.kernel``) against the reference integrator: RK4
(``support.rk4_step``) through ``FlowField.rates``, the depth-keeping law (``buoyancy_speed``
point by point) and the column's bounds, step by step, on Cartesian, spherical-polar and
curvilinear grids."""

from __future__ import annotations

import numpy as np
import pytest
from support import rk4_step

from icenav.config import VehicleConfig
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.flow import FlowTimeError
from icenav.ocean.regions import Region
from icenav.simulation.kernel import FlightKernel
from icenav.simulation.outcomes import Domain, Outcome
from icenav.simulation.vehicle import buoyancy_speed

DAY = 86400.0
VEHICLE = VehicleConfig(depth_time_constant_s=900.0)


def swirling_cavity(attrs=None, origin=(0.0, 0.0), spacing=(20.0, 1000.0, 1000.0)):
    """A cavity under a sloping ice base whose flow turns in space and time, with up-welling:
    every stage of RK4 sees a different velocity."""
    nz, ny, nx = 12, 14, 16
    hfac = np.ones((nz, ny, nx))
    hfac[0] = 0.0
    hfac[1, :, : nx // 2] = 0.4  # a stepped ice base
    hfac[-1, :, nx - 3:] = 0.0   # a raised sea bed in the east
    hfac[:, :2, :3] = 0.0        # a dry corner
    scale = spacing[2] * nx
    ds = make_dataset(
        shape=(nz, ny, nx), spacing=spacing, origin=origin, times=np.arange(4) * DAY / 2,
        u=lambda x, y, z, t: 0.1 * np.cos(2 * np.pi * (y - origin[1]) / scale + t / DAY)
        + 0.002 * z / 20,
        v=lambda x, y, z, t: 0.08 * np.sin(2 * np.pi * (x - origin[0]) / scale - t / DAY),
        w=lambda x, y, z, t: 2e-4 * np.sin(2 * np.pi * (x - origin[0]) / scale) + 0 * t,
        hfac_c=hfac, attrs=attrs)
    return Cavity(ds)


def reference_steps(cavity, state, target, t0, h, steps, rk4=True):
    """The simulator's step, in numpy: RK4 (or Euler) on ``flow.rates`` and the depth-keeping
    law, then the depth held within a navigable column; returns every step's (x, y, z, ascent,
    ceiling) and whether the column was navigable."""
    geometry = cavity.geometry
    _, ceiling, _ = geometry.bounds_at(state[0], state[1])
    records = []
    for s in range(steps):
        goal = np.minimum(target, ceiling)

        def rates(t, x, y, z, _ascent, goal=goal):
            u, v, w = cavity.flow.rates(x, y, z, t)
            c = np.vectorize(buoyancy_speed)(z, w, goal, VEHICLE.depth_time_constant_s,
                                             VEHICLE.descent_rate_m_s, VEHICLE.ascent_rate_m_s)
            return u, v, w + c, np.maximum(c, 0.0)

        t = t0 + s * h
        if rk4:
            state = rk4_step(rates, t, state, h)
        else:
            state = tuple(a + h * d for a, d in zip(state, rates(t, *state), strict=True))
        ok, ceiling, floor = geometry.bounds_at(state[0], state[1])
        state = (state[0], state[1], np.where(ok, np.clip(state[2], floor, ceiling), state[2]),
                 state[3])
        records.append((*state, ceiling, ok))
    return records


def kernel_steps(cavity, state, target, t0, h, steps, integrator="rk4", steps_per_decision=None):
    """``steps`` kernel steps of ``h`` s from decision 0, in periods of ``steps_per_decision``
    steps (default: one period of all of them)."""
    n = state[0].size
    per = steps if steps_per_decision is None else steps_per_decision
    _, ceiling, _ = cavity.geometry.bounds_at(state[0], state[1])
    return FlightKernel(cavity, VEHICLE, integrator, Domain(cavity.geometry, 5.0)).advance(
        steps, state, ceiling, target, t0, np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64), np.full(n, h), cavity.flow.t_end, per * h, per)


def start_state(n=40, seed=3):
    rng = np.random.default_rng(seed)
    x = rng.uniform(4000, 12000, n)
    y = rng.uniform(3000, 11000, n)
    z = rng.uniform(-200, -40, n)
    return x, y, z, np.zeros(n)


@pytest.mark.parametrize("steps_per_decision", [None, 7], ids=["one period", "periods of 7"])
@pytest.mark.parametrize("integrator", ["rk4", "euler"])
def test_the_kernel_takes_the_reference_steps_bitwise_on_a_cartesian_grid(integrator,
                                                                         steps_per_decision):
    """Same arithmetic in the same order: the compiled steps equal the numpy reference's, in
    one decision period or run on through periods of 7 steps (blocks the vehicles take
    together; the step times k·7h + j·h are the reference's s·h exactly)."""
    cavity = swirling_cavity()
    state = start_state()
    n = state[0].size
    target = np.where(np.arange(n) % 3 == 0, np.nan, np.linspace(-220, -30, n))
    t0 = np.linspace(0.1 * DAY, 0.6 * DAY, n)
    h = 600.0
    got = kernel_steps(cavity, state, target, t0, h, 20, integrator, steps_per_decision)
    want = reference_steps(cavity, state, target, t0, h, 20, rk4=integrator == "rk4")
    for s, (x, y, z, ascent, ceiling, ok) in enumerate(want):
        assert ok.all()  # the start points stay in navigable water over these steps
        for a, b in ((got.x, x), (got.y, y), (got.z, z), (got.ascent, ascent),
                     (got.ceiling, ceiling)):
            np.testing.assert_array_equal(a[:, s], b)
    np.testing.assert_array_equal(got.ended_at, 20)
    assert np.ptp(got.x[:, -1] - state[0]) > 1000.0  # the vehicles moved apart
    assert got.ascent[:, -1].max() > 1.0  # and some pumped


@pytest.mark.parametrize("geometry", ["sphericalpolar", "curvilinear"])
def test_the_kernel_takes_the_reference_steps_on_spherical_and_curvilinear_grids(geometry):
    """With the metric factors of the grid: to 1e-9 of the distance travelled."""
    from icenav.ocean.analytic import rotated_curvilinear

    if geometry == "sphericalpolar":
        cavity = swirling_cavity({"icenav_geometry": "sphericalpolar"}, origin=(-100.0, -75.0),
                                 spacing=(20.0, 0.01, 0.02))
    else:
        cavity = Cavity(rotated_curvilinear(swirling_cavity().dataset, 30.0))
    grid = cavity.grid
    n = 30
    rng = np.random.default_rng(5)
    x = rng.uniform(grid.xc[4], grid.xc[-5], n)
    y = rng.uniform(grid.yc[4], grid.yc[-5], n)
    state = (x, y, np.full(n, -100.0), np.zeros(n))
    target = np.full(n, -60.0)
    t0 = np.full(n, 0.2 * DAY)
    got = kernel_steps(cavity, state, target, t0, 300.0, 12)
    want = reference_steps(cavity, state, target, t0, 300.0, 12)
    moved = np.hypot(want[-1][0] - x, want[-1][1] - y)
    assert moved.mean() > 100.0
    for s, (rx, ry, rz, ascent, _, _) in enumerate(want):
        np.testing.assert_allclose(got.x[:, s], rx, rtol=0, atol=1e-9 * moved.max())
        np.testing.assert_allclose(got.y[:, s], ry, rtol=0, atol=1e-9 * moved.max())
        np.testing.assert_allclose(got.z[:, s], rz, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.ascent[:, s], ascent, rtol=0, atol=1e-9)


def test_a_vehicle_carried_out_of_navigable_water_stops_there():
    """A current into the dry corner: the vehicle stops at its first step outside navigable
    water (``ended_at``) and its later records repeat it; the others go on."""
    steady_west = make_dataset(shape=(6, 8, 10), spacing=(20.0, 1000.0, 1000.0),
                               times=np.array([0.0, DAY]), u=lambda x, y, z, t: -0.5 + 0 * x,
                               hfac_c=np.concatenate([np.zeros((1, 8, 10)),
                                                      np.ones((5, 8, 10))]))
    cavity = Cavity(steady_west)
    state = (np.array([2200.0, 8000.0]), np.array([4000.0, 4000.0]), np.array([-50.0, -50.0]),
             np.zeros(2))
    got = kernel_steps(cavity, state, np.full(2, np.nan), np.zeros(2), 600.0, 10)
    # navigable water ends at the first cell centre, x = 500 m
    last = got.ended_at[0]
    assert got.ended_at[1] == 10 and 4 <= last < 9
    assert got.x[0, last] < 500.0 <= got.x[0, last - 1]
    np.testing.assert_array_equal(got.x[0, last:], got.x[0, last])
    np.testing.assert_allclose(got.x[1], 8000.0 - 300.0 * np.arange(1, 11))  # 0.5 m/s west
    # leaving at the last step of a call is told apart from staying in the water
    final = kernel_steps(cavity, state, np.full(2, np.nan), np.zeros(2), 600.0, last + 1)
    assert final.ended_at[0] == last and final.ended_at[1] == last + 1


def test_a_vehicle_swept_to_sea_stops_there_and_region_boxes_mark_candidates():
    """East at 0.5 m/s under ice that ends at x = 15 km: the sea (beyond 5 km of the ice front)
    begins at x = 20 km, where the vehicle stops, SWEPT; the steps inside an end region's box
    (x 8..12 km, any depth) are marked, for the caller's exact test, and no others."""
    hfac = np.ones((10, 30, 30))
    hfac[0, :, :15] = 0.0
    east = Cavity(make_dataset(shape=hfac.shape, spacing=(20.0, 1000.0, 1000.0),
                               times=np.array([0.0, DAY]), u=lambda x, y, z, t: 0.5 + 0 * x,
                               hfac_c=hfac))
    domain = Domain(east.geometry, 5.0, [Region("box", 1.0, box=(8000.0, 12000.0, 0.0, 3e4))])
    state = (np.array([5000.0]), np.array([15000.0]), np.array([-90.0]), np.zeros(1))
    _, ceiling, _ = east.geometry.bounds_at(state[0], state[1])
    got = FlightKernel(east, VEHICLE, "rk4", domain).advance(
        60, state, ceiling, np.full(1, np.nan), np.zeros(1), np.zeros(1, dtype=np.int64),
        np.zeros(1, dtype=np.int64), np.full(1, 600.0), east.flow.t_end, 60 * 600.0, 60)
    x = 5000.0 + 300.0 * np.arange(1, 61)  # 300 m a step
    stop = int(np.argmax(x >= 20000.0))
    assert got.ended_at[0] == stop and got.ending[0] == Outcome.SWEPT
    np.testing.assert_allclose(got.x[0, :stop + 1], x[:stop + 1])
    np.testing.assert_array_equal(got.x[0, stop:], got.x[0, stop])
    np.testing.assert_array_equal(got.candidate[0], (x >= 8000.0) & (x <= 12000.0)
                                  & (np.arange(60) <= stop))


def test_the_kernel_refuses_times_outside_the_record():
    cavity = swirling_cavity()
    state = start_state(4)
    with pytest.raises(FlowTimeError, match="outside the velocity record"):
        kernel_steps(cavity, state, np.full(4, -50.0), np.full(4, 1.4 * DAY), 3600.0, 3)


def test_an_unknown_integrator_is_named():
    with pytest.raises(ValueError, match="integrator 'leapfrog'"):
        cavity = swirling_cavity()
        FlightKernel(cavity, VEHICLE, "leapfrog", Domain(cavity.geometry, 5.0))
