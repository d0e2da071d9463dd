"""Rollout throughput: vehicle-steps per second for each policy, and plain advection against
OceanParcels on the same gridded field.

    .venv/bin/python benchmarks/bench_rollouts.py [--n 500] [--days 10] [--advection-days 10]
        [--cache-fraction 0.1] [--cache-days 15] [--repeats 5] [--parcels-repeats 2]

Scenario: the built-in synthetic cavity (``icenav.ocean.synthetic``; an analytic cavity when it
is not available), the automatic grounding-zone target and ice-front start of the experiment,
a policy planned with the default ``PlannerConfig``. A vehicle-step is one internal step of one
running vehicle (all four RK4 stages, the control law, boundary and outcome checks, records).
Each policy's rate is also printed over a baseline measured in the same run: plain advection of
N particles in vectorised numpy RK4 steps through ``FlowField.rates`` (the engine before the
compiled kernel; see "Plain advection").

Small cache: the same record read as one larger than memory (dask-backed, one snapshot a
chunk, behind a snapshot cache of ``--cache-fraction`` of the record), MDP rollouts of N vehicles
over ``--cache-days``, in release groups (``release_batches``) flown interleaved in model time
(the default) and one group after another (the baseline, the engine before interleaving):
seconds, snapshots read, and their ratios; the rows are checked equal.

Plain advection: N neutrally buoyant particles released at the same interior points and time,
advected for ``--advection-days`` with RK4 at icenav's internal step, by ``simulate`` with the
``Drift`` policy (the compiled kernel, ``simulation.kernel``), by vectorised numpy RK4 steps
through ``FlowField.rates`` (the engine before that kernel) and by Parcels' ``AdvectionRK4_3D``
(field in memory). The ratios are icenav's vehicle-steps per second over the others'
particle-steps per second, measured in this one run; icenav's run is repeated ``--repeats``
times and Parcels' ``--parcels-repeats`` times, and the fastest of each is compared (each
run's rate is printed: a shared machine's speed can swing by 2x within a minute, and only
slows a run down). When
``parcels`` is not importable the ratio is skipped with a message (it is not a dependency of
icenav; ``pip install parcels`` into the venv to measure it).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import time

import numpy as np

from icenav.config import ExperimentConfig, LocalisationConfig, PlannerConfig, VehicleConfig
from icenav.guidance import Drift
from icenav.guidance.registry import build_controller
from icenav.ocean.inflow import choose_start
from icenav.ocean.regions import default_regions
from icenav.planning import Lattice, plan
from icenav.simulation import internal_step, sensor_for, simulate

DAY = 86400.0
#: Vehicles of the warm-up flights: enough for the parallel step kernel (``PARALLEL_MIN_STEPS``).
WARM_N = 32


def load_cavity():
    """The synthetic cavity, or an analytic stand-in (printed) when it is missing."""
    try:
        from icenav.ocean.synthetic import synthetic_cavity
    except ImportError as error:
        print(f"synthetic cavity unavailable ({error}); using an analytic cavity instead")
        return analytic_cavity(), "analytic (eddy + drift under a sloping ice shelf)"
    return synthetic_cavity(), "synthetic (icenav.ocean.synthetic defaults)"


def analytic_cavity():
    from icenav.ocean.analytic import make_dataset
    from icenav.ocean.cavity import Cavity

    shape = (40, 50, 80)
    hfac = np.ones(shape)
    hfac[:10, :, 20:] = 0.0  # 250 m of ice over x >= 20 km (open shelf west of it)
    hfac[:, :, -1] = hfac[:, :, 0] = 0.0
    hfac[:, -1, :] = hfac[:, 0, :] = 0.0
    period = 3 * DAY
    ds = make_dataset(
        shape=shape, spacing=(25.0, 1000.0, 1000.0), times=np.arange(0, 60 * DAY, 3 * 3600.0),
        u=lambda x, y, z, t: 0.03 + 0.02 * np.cos(2 * np.pi * t / period) * np.sin(y / 8e3),
        v=lambda x, y, z, t: 0.02 * np.sin(2 * np.pi * t / period) * np.cos(x / 8e3) + 0 * z,
        w=lambda x, y, z, t: 1e-5 * np.sin(x / 5e3) * np.cos(y / 5e3) + 0 * t,
        hfac_c=hfac)
    return Cavity(ds, cyclic=True)


def vehicle_steps(rollouts, dt: float) -> int:
    """Internal steps taken by all vehicles of a batch while running."""
    elapsed = rollouts.end_time_s - rollouts.start_time_s
    return int(np.sum(np.ceil(elapsed / dt * (1 - 1e-12))))


def interior_points(cavity, n: int, seed: int = 0) -> np.ndarray:
    """n release points (x, y, z) under the ice, at least 3 cells from any dry column, each at a
    random fraction 0.2..0.8 of its water column."""
    from scipy import ndimage

    geometry = cavity.geometry
    rng = np.random.default_rng(seed)
    far = ndimage.distance_transform_edt(geometry.wet) > 3
    jj, ii = np.nonzero(geometry.ice & far)
    pick = rng.integers(0, jj.size, n)
    x = cavity.grid.xc[ii[pick]] + rng.uniform(-0.4, 0.4, n) * cavity.grid.cell_dx[ii[pick]]
    y = cavity.grid.yc[jj[pick]] + rng.uniform(-0.4, 0.4, n) * cavity.grid.cell_dy[jj[pick]]
    _, ceiling, floor = geometry.bounds_at(x, y)
    z = ceiling - rng.uniform(0.2, 0.8, n) * (ceiling - floor)
    return np.column_stack([x, y, z])


def numpy_advection(cavity, points: np.ndarray, t0: float, dt: float, duration: float
                    ) -> tuple[float, int]:
    """The baseline engine: every particle advanced by one vectorised numpy RK4 step at a time
    through ``FlowField.rates`` (3-D, neutrally buoyant); (seconds, particle-steps)."""
    n_steps = math.ceil(duration / dt * (1 - 1e-12))
    state = tuple(points[:, k].copy() for k in range(3))

    def rates(t, x, y, z):
        return cavity.flow.rates(x, y, z, t)

    clock = time.perf_counter()
    for k in range(n_steps):
        t = np.full(points.shape[0], t0 + k * dt)
        k1 = rates(t, *state)
        k2 = rates(t + dt / 2, *(s + dt / 2 * d for s, d in zip(state, k1, strict=True)))
        k3 = rates(t + dt / 2, *(s + dt / 2 * d for s, d in zip(state, k2, strict=True)))
        k4 = rates(t + dt, *(s + dt * d for s, d in zip(state, k3, strict=True)))
        state = tuple(s + dt / 6 * (a + 2 * b + 2 * c + d)
                      for s, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True))
    return time.perf_counter() - clock, n_steps * points.shape[0]


def parcels_fieldset(cavity):
    """The cavity dataset as a Parcels v4 FieldSet (flat mesh, field loaded in memory).

    ``convert.mitgcm_to_sgrid`` expects U and V on the ``Zl`` axis (W's top faces): U and V are
    moved onto it with Zl's coordinate values (a mere rename would leave their Z values and the
    merge would interleave two sets of levels), and the level count is checked afterwards.
    """
    import parcels

    ds = cavity.dataset
    zl = ds["Zl"].values

    def on_zl(da):
        return da.rename({"Z": "Zl"}).assign_coords(Zl=zl).load()

    fields = {"U": on_zl(ds["U"]), "V": on_zl(ds["V"]), "W": ds["W"].load()}
    sgrid = parcels.convert.mitgcm_to_sgrid(fields=fields, coords=ds[["XG", "YG", "Zl"]])
    if sgrid.sizes["depth"] != ds.sizes["Z"]:
        raise RuntimeError(f"Parcels dataset has {sgrid.sizes['depth']} levels, the cavity "
                           f"{ds.sizes['Z']}: the vertical axes were not merged correctly")
    seconds = np.asarray(sgrid["time"].values, dtype=np.float64)
    sgrid = sgrid.assign_coords(time=(seconds * 1e9).astype("timedelta64[ns]"))
    return parcels.FieldSet.from_sgrid_conventions(sgrid, mesh="flat")


def run_parcels(cavity, points: np.ndarray, t0: float, dt: float, duration: float):
    """(seconds, particles alive at the end, final positions) of a Parcels RK4-3D run."""
    import parcels
    from parcels import StatusCode

    def delete_errors(particles, fieldset):  # pragma: no cover - a Parcels kernel
        particles[particles.state >= 50].state = StatusCode.Delete

    parcels.logger.setLevel(logging.WARNING)
    fieldset = parcels_fieldset(cavity)
    start = np.full(len(points), t0).astype("timedelta64[s]")
    pset = parcels.ParticleSet(fieldset, x=points[:, 0], y=points[:, 1], z=points[:, 2], t=start)
    clock = time.perf_counter()
    pset.execute([parcels.kernels.AdvectionRK4_3D, delete_errors], dt=dt, runtime=duration,
                 verbose_progress=False)
    seconds = time.perf_counter() - clock
    final = np.column_stack([np.asarray(pset.x), np.asarray(pset.y), np.asarray(pset.z)])
    return seconds, len(pset), final


def small_cache(cavity, controller, n: int, days: float, fraction: float, common: dict,
                experiment: ExperimentConfig) -> None:
    """MDP rollouts through a cache of ``fraction`` of the record: release groups interleaved
    in model time (the default) against the same groups flown one after another (printed)."""
    from unittest import mock

    from icenav.ocean.cavity import Cavity
    from icenav.ocean.flow import FlowField
    from icenav.simulation import montecarlo

    record_bytes = 3 * cavity.grid.hfac_c.size * 4 * cavity.flow.times.size
    short = experiment.model_copy(update={"horizon_days": days})
    print(f"\nsmall cache: MDP, N = {n}, {days:g} days, cache {fraction:g} of the "
          f"{record_bytes / 1e6:.0f} MB record")
    together = montecarlo._Flight.interleave
    in_turn = mock.patch.object(montecarlo._Flight, "interleave", lambda self, flights, offsets: [
        together(self, [f], [o])[0] for f, o in zip(flights, offsets, strict=True)])
    results = {}
    for label, patch in (("interleaved", contextlib.nullcontext()), ("in turn", in_turn)):
        view = Cavity(cavity.dataset.chunk({"time": 1}), cyclic=cavity.flow.cyclic)
        view.flow = FlowField(view.dataset, view.grid, cyclic=view.flow.cyclic,
                              cache_bytes=int(fraction * record_bytes))
        clock = time.perf_counter()
        with patch:
            r = simulate(view, controller, n=n, experiment=short, **common)
        seconds = time.perf_counter() - clock
        info = view.flow.cache_info()
        results[label] = (seconds, info.loads, r)
        print(f"{label:>12} {seconds:9.2f} s {info.loads:8d} snapshots read (cache of "
              f"{info.capacity} snapshots)")
    (t_a, l_a, a), (t_b, l_b, b) = results.values()
    same = all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
               for f in ("status", "track_x", "track_y", "track_z"))
    print(f"release groups in turn / interleaved: {t_b / t_a:.1f}x the time, "
          f"{l_b / max(l_a, 1):.1f}x the reads; rows identical: {same}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=500, help="vehicles per policy (default 500)")
    parser.add_argument("--days", type=float, default=10.0,
                        help="rollout horizon for the policy figures, days (default 10)")
    parser.add_argument("--advection-days", type=float, default=10.0,
                        help="duration of the plain-advection comparison, days (default 10)")
    parser.add_argument("--no-parcels", action="store_true", help="skip the Parcels ratio")
    parser.add_argument("--repeats", type=int, default=5,
                        help="plain-advection runs of icenav; the fastest is compared (default 5)")
    parser.add_argument("--parcels-repeats", type=int, default=2,
                        help="Parcels runs; the fastest is compared (default 2)")
    parser.add_argument("--cache-fraction", type=float, default=0.1,
                        help="snapshot cache of the small-cache section, fraction of the record")
    parser.add_argument("--cache-days", type=float, default=15.0,
                        help="rollout horizon of the small-cache section, days (default 15)")
    args = parser.parse_args()

    clock = time.perf_counter()
    cavity, label = load_cavity()
    print(f"cavity: {label}; grid (nz, ny, nx) = {cavity.grid.shape}, "
          f"{cavity.flow.times.size} snapshots, cyclic={cavity.flow.cyclic} "
          f"(built in {time.perf_counter() - clock:.1f} s)")
    planner, vehicle = PlannerConfig(), VehicleConfig()
    experiment = ExperimentConfig(rollouts=args.n, horizon_days=args.days)
    step = internal_step(cavity, planner.decision_period_s, experiment.max_cell_fraction,
                         vehicle.depth_time_constant_s)
    print(f"internal step {step.dt_s:.1f} s ({step.steps_per_decision} per "
          f"{planner.decision_period_s:g} s decision), max current {step.max_speed_m_s:.3f} m/s, "
          f"smallest cell {step.smallest_cell_m:.0f} m, integrator {experiment.integrator}")

    regions = default_regions(cavity.geometry, planner)
    start, how = choose_start(cavity, regions, planner.sample_fraction)
    print(how)
    clock = time.perf_counter()
    lattice = Lattice.for_planner(cavity.geometry, regions, planner, vehicle)
    store, statistics, report = plan(cavity, lattice, planner, vehicle, progress=False)
    print(f"planning: {report['lattice'].get('states', '?')} states in "
          f"{time.perf_counter() - clock:.1f} s")

    localisation = LocalisationConfig()
    controllers = {name: build_controller(name, store, cavity.geometry, experiment, vehicle,
                                          localisation, statistics=statistics,
                                          decision_period_s=planner.decision_period_s)
                   for name in experiment.policies}
    common = dict(start_xyz=start, regions=regions, vehicle=vehicle, planner=planner,
                  progress=False)
    warm = experiment.model_copy(update={"horizon_days": 0.5})
    for name, controller in controllers.items():  # compile and cache the kernels first
        simulate(cavity, controller, sensor=sensor_for(name, localisation), n=WARM_N,
                 experiment=warm, **common)

    points = interior_points(cavity, args.n)
    t0 = float(cavity.flow.t_start)
    numpy_advection(cavity, points, t0, step.dt_s, step.dt_s)  # warm-up
    seconds_numpy, steps_numpy = numpy_advection(cavity, points, t0, step.dt_s,
                                                 args.advection_days * DAY)
    numpy_rate = steps_numpy / seconds_numpy

    print(f"\npolicy rollouts: N = {args.n}, {args.days:g} days (or until every vehicle ended); "
          f"baseline: plain advection in numpy RK4 steps, {numpy_rate:.0f} particle-steps/s")
    print(f"{'policy':>15} {'seconds':>9} {'vehicle-steps':>14} {'steps/s':>10} "
          f"{'x numpy':>8}  outcomes")
    for name, controller in controllers.items():
        clock = time.perf_counter()
        r = simulate(cavity, controller, sensor=sensor_for(name, localisation), n=args.n,
                     experiment=experiment, **common)
        seconds = time.perf_counter() - clock
        steps = vehicle_steps(r, step.dt_s)
        outcomes = np.bincount(r.status, minlength=5)[1:]
        extra = ""
        if name == "qmdp":
            extra = (f"  ({r.diagnostics['controller_quadrature']}, fallbacks "
                     f"{r.diagnostics['controller_fallback_decisions']}/"
                     f"{r.diagnostics['controller_decisions']})")
        print(f"{name:>15} {seconds:9.2f} {steps:14d} {steps / seconds:10.0f} "
              f"{steps / seconds / numpy_rate:8.2f}  reached "
              f"{outcomes[0]}, swept {outcomes[1]}, grounded {outcomes[2]}, timeout "
              f"{outcomes[3]}{extra}")

    small_cache(cavity, controllers["mdp"], args.n, args.cache_days, args.cache_fraction,
                common, experiment)

    print(f"\nplain advection (RK4 with w, dt = {step.dt_s:.1f} s, N = {args.n}, "
          f"{args.advection_days:g} days, same release points and time)")
    advection = experiment.model_copy(update={"horizon_days": args.advection_days})
    simulate(cavity, Drift(), start_xyz=points[:WARM_N], n=WARM_N, regions=[], vehicle=vehicle,
             planner=planner, experiment=warm, start_times=t0, progress=False)
    runs = []
    for _ in range(args.repeats):
        clock = time.perf_counter()
        r = simulate(cavity, Drift(), start_xyz=points, n=args.n, regions=[], vehicle=vehicle,
                     planner=planner, experiment=advection, start_times=t0, progress=False)
        runs.append(time.perf_counter() - clock)
    seconds = min(runs)
    steps = vehicle_steps(r, step.dt_s)
    icenav_rate = steps / seconds
    print(f"{'icenav':>15} {seconds:9.2f} s {steps:12d} vehicle-steps {icenav_rate:10.0f} /s "
          f"({int(np.sum(r.status == 4))} of {args.n} still under way at the end; best of "
          f"{args.repeats}: {', '.join(f'{steps / s:.3g}' for s in runs)} /s)")
    print(f"{'numpy RK4':>15} {seconds_numpy:9.2f} s {steps_numpy:12d} particle-steps "
          f"{steps_numpy / seconds_numpy:10.0f} /s (vectorised numpy steps through "
          "FlowField.rates: the engine before the compiled kernel)")
    print(f"ratio icenav / numpy RK4: {icenav_rate / numpy_rate:.2f}")
    if args.no_parcels:
        return
    try:
        import parcels
    except ImportError:
        print("Parcels is not importable: ratio skipped (pip install parcels into the venv to "
              "measure it; it is not an icenav dependency)")
        return
    duration = args.advection_days * DAY
    n_steps = math.ceil(duration / step.dt_s * (1 - 1e-12))
    run_parcels(cavity, points[:4], t0, step.dt_s, step.dt_s)  # warm-up
    runs = []
    for _ in range(args.parcels_repeats):
        seconds, alive, final = run_parcels(cavity, points, t0, step.dt_s, duration)
        runs.append(seconds)
    seconds = min(runs)
    parcels_rate = args.n * n_steps / seconds
    print(f"{'parcels ' + parcels.__version__:>15} {seconds:9.2f} s {args.n * n_steps:12d} "
          f"particle-steps {parcels_rate:10.0f} /s ({alive} of {args.n} particles alive; best "
          f"of {args.parcels_repeats}: {', '.join(f'{args.n * n_steps / s:.3g}' for s in runs)} "
          "/s)")
    print(f"ratio icenav / Parcels: {icenav_rate / parcels_rate:.2f}")
    ended = r.final_positions()
    both = r.status == 4
    if alive == args.n and both.any():
        gap = np.hypot(final[both, 0] - ended[0][both], final[both, 1] - ended[1][both])
        print(f"(median horizontal separation of the final positions: {np.median(gap):.0f} m; "
              "the two interpolate the C-grid differently near walls and levels)")


if __name__ == "__main__":
    main()
