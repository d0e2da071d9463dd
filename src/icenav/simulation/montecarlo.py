"""Monte Carlo rollouts: many vehicles advanced together through the cavity's full record.

The simulator evaluates a policy on the *record* (every snapshot, interpolated in time), not on
the planning statistics. All vehicles of a batch share the elapsed time since their release;
their model times differ by their start times. Where the record does not fit the snapshot
cache, a batch is flown as groups of nearby release times (``release_batches``) so that each
step needs only a cache of snapshots, and the groups are interleaved in model time
(``_Flight.interleave``): a group joins when the groups under way reach its release times,
and from then on every group under way takes each internal step together, in one compiled
step, so the cache slides along the record once instead of once per group. Each group has its
own copy of the controller and sensor state (``copy.copy``) and decides on its own.

The steps themselves are compiled (``simulation.kernel``): where the record is held whole, the
vehicles under way take a whole decision period's internal steps in one call, parallel over
vehicles, each step's position classified there (the end regions tested exactly afterwards,
at the steps inside a region's box); interleaved groups take one internal step per call. An
uncontrolled policy (``uncontrolled = True``, ``guidance.Drift``) needs no command to fly on:
its vehicles take all its whole decision periods in one call, and its decisions are then taken
in turn on the periods' first states. So the Python loop runs over decisions (and, interleaved,
internal steps) only, and everything inside is compiled or vectorised over the vehicles under
way.

Per internal step (``integrate.internal_step``) each running vehicle is advanced by the chosen
integrator, then classified:

1. Inside a navigable column its depth is held within [floor, ceiling] (contact with the ice
   base or the sea bed stops it there).
2. REACHED — navigable and inside an end region (the first region listed wins); the arrival
   time is the end of that step.
3. SWEPT — in an ice-free column farther than ``sea_margin_km`` from the ice front (the
   'sea'; a geometry without an ice front has no sea), or horizontally outside the bounding
   box of the wet columns' centres where the outermost water is ice-free (an open boundary);
   leaving it by ice-covered water is grounding, not a way out to sea.
4. GROUNDED — carried into a column that is not navigable (a wall, the grounding line).
5. TIMEOUT — still under way ``horizon_days`` after release.

At every decision the sensing model (``simulation.sensing``; default: perfect) turns the true
positions of the vehicles under way into an observation, and the controller commands a depth
from that alone: it never sees the truth.

Records: true positions at every decision (elapsed k·δ) and the final position when a rollout
ends; at every decision also the horizontal position the vehicle steered by (the controller's
``position_estimate()`` where it keeps its own belief, else the observation it was handed; NaN
where it commanded nothing).

Random draws (start times; the sensors' fix errors) are counter-based per vehicle
(``icenav.streams.VehicleStreams``) from ``ExperimentConfig.seed`` (or the given generator), so a
vehicle's result depends on its id, never on the batch it runs in: split a run with
``vehicle_ids`` and the same seed to get identical rows.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Generator, Sequence
from typing import NamedTuple

import numpy as np
from tqdm import tqdm

from icenav.config import ExperimentConfig, PlannerConfig, VehicleConfig
from icenav.guidance.base import Controller, Observation
from icenav.ocean.geometry import Geometry
from icenav.ocean.regions import Region, start_problem
from icenav.simulation.integrate import internal_step
from icenav.simulation.kernel import FlightKernel
from icenav.simulation.outcomes import Domain, Outcome, Rollouts
from icenav.simulation.sensing import PerfectSensor, Sensor
from icenav.simulation.vehicle import clip_to_rating, energy_used
from icenav.streams import Stream, VehicleStreams

SECONDS_PER_DAY = 86400.0


def _start_positions(start_xyz, n: int, geometry: Geometry) -> np.ndarray:
    start = np.asarray(start_xyz, dtype=np.float64)
    if start.shape == (3,):
        start = np.broadcast_to(start, (n, 3))
    if start.shape != (n, 3):
        raise ValueError(f"start_xyz must be one (x, y, z) point or an ({n}, 3) array, "
                         f"got shape {start.shape}")
    start = np.ascontiguousarray(start)
    ok = geometry.navigable(start[:, 0], start[:, 1], start[:, 2])
    if not ok.all():
        k = int(np.argmax(~ok))
        point = tuple(float(v) for v in start[k])
        raise ValueError(f"start_xyz of vehicle {k}, {point} (local m), is not in navigable "
                         f"water: {start_problem(geometry, (), *point)}")
    return start


def start_time_window(flow, horizon_s: float) -> tuple[float, float]:
    """[earliest, latest) release time (s) so a rollout of ``horizon_s`` stays in the record.

    Non-cyclic: [t_start, t_end − horizon]; cyclic: one period from t_start; a steady record
    (one snapshot): t_start only. A non-cyclic record shorter than the horizon is a ValueError.
    """
    if flow.times.size == 1:
        return flow.t_start, flow.t_start
    if flow.cyclic:
        return flow.t_start, flow.t_start + flow.period
    problem = flow.horizon_problem(horizon_s)
    if problem:
        raise ValueError(f"{problem} ({horizon_s / SECONDS_PER_DAY:.6g} days): loop the record "
                         "(Cavity(..., cyclic=True), --cyclic) or shorten horizon_days")
    return flow.t_start, flow.t_end - horizon_s


def release_times(flow, experiment: ExperimentConfig, streams: VehicleStreams,
                  start_times=None) -> np.ndarray:
    """Release model time (s) of each vehicle of ``streams``.

    ``start_times`` (one time for all or one per vehicle, s) are checked against the record;
    without them each vehicle draws its own, uniform over ``experiment.release_window_days``
    (days after the record's first snapshot) or, when that is not set, over
    ``start_time_window``.
    """
    n = streams.n
    horizon_s = experiment.horizon_days * SECONDS_PER_DAY
    first, last = start_time_window(flow, horizon_s)
    if start_times is None:
        window = experiment.release_window_days
        if window is not None:
            lo = flow.t_start + window[0] * SECONDS_PER_DAY
            hi = flow.t_start + window[1] * SECONDS_PER_DAY
            if not flow.cyclic and flow.times.size > 1 and not (first <= lo and hi <= last):
                raise ValueError(
                    f"release_window_days {list(window)}: rollouts of "
                    f"{horizon_s / SECONDS_PER_DAY:.6g} days must start within "
                    f"[{first:.10g}, {last:.10g}] s to stay in the record")
            first, last = lo, hi
        u = streams.uniform(Stream.START_TIME, 0, 1)[:, 0]
        return first + u * (last - first)
    t0 = np.asarray(start_times, dtype=np.float64)
    if t0.shape == ():
        t0 = np.full(n, float(t0))
    if t0.shape != (n,) or not np.all(np.isfinite(t0)):
        raise ValueError(f"start_times must be {n} finite times (s), got shape {t0.shape}")
    if not flow.cyclic and flow.times.size > 1:
        bad = (t0 < first) | (t0 > last)
        if bad.any():
            raise ValueError(
                f"start_times[{int(np.argmax(bad))}] = {float(t0[bad][0]):.10g} s: a rollout of "
                f"{horizon_s / SECONDS_PER_DAY:.6g} days must start within [{first:.10g}, "
                f"{last:.10g}] s to stay in the record (or use a cyclic record)")
    return t0


def _record_phase(flow, t0: np.ndarray) -> np.ndarray:
    """Release times as time since the record's first snapshot, s (modulo the period when
    cyclic): where in the record each rollout starts."""
    phase = np.asarray(t0, dtype=np.float64) - flow.t_start
    return np.mod(phase, flow.period) if flow.cyclic and flow.times.size > 1 else phase


def release_order(flow, t0: np.ndarray) -> np.ndarray:
    """Vehicle indices sorted by where in the record they start (stable)."""
    return np.argsort(_record_phase(flow, t0), kind="stable")


def release_batches(flow, t0: np.ndarray, step_s: float = 0.0) -> list[np.ndarray]:
    """Vehicles grouped by release time so that the groups' flow fits the snapshot cache.

    All vehicles of a group advance together at the same elapsed time, and the groups are
    flown interleaved in model time, each within an internal step ``step_s`` of the others'
    (``simulate``). A group's model times therefore span at most ``capacity − 2`` of the
    record's shortest snapshot intervals less two steps (never less than one release time),
    so the groups under way at once need at most ``capacity`` snapshots and the cache slides
    along the record once. Indices within a group are in release order; one group of every
    vehicle in the given order when the cache holds the whole record (or the record is
    steady).
    """
    n = int(np.asarray(t0).size)
    info = flow.cache_info()
    if info.whole_record or flow.times.size == 1:
        return [np.arange(n)]
    order = release_order(flow, t0)
    span = max(0.0, (info.capacity - 2) * float(np.min(np.diff(flow.times))) - 2 * step_s)
    phase = _record_phase(flow, t0)[order]
    batches, begin = [], 0
    while begin < n:
        end = int(np.searchsorted(phase, phase[begin] + span, side="right"))
        batches.append(order[begin:end])
        begin = end
    return batches


def _steered_by(controller: Controller, observation: Observation
                ) -> tuple[np.ndarray, np.ndarray]:
    """The horizontal position (n,) each vehicle's latest command was taken on, local m."""
    own = getattr(controller, "position_estimate", None)
    estimate = own() if callable(own) else None
    if estimate is None:
        return np.asarray(observation.x, dtype=np.float64), np.asarray(observation.y,
                                                                        dtype=np.float64)
    return np.asarray(estimate[0], dtype=np.float64), np.asarray(estimate[1], dtype=np.float64)


def simulate(
    cavity,
    controller: Controller,
    *,
    start_xyz,
    n: int,
    regions: Sequence[Region],
    vehicle: VehicleConfig,
    planner: PlannerConfig,
    experiment: ExperimentConfig,
    sensor: Sensor | None = None,
    rng: np.random.Generator | None = None,
    start_times=None,
    progress: bool = True,
    vehicle_ids=None,
) -> Rollouts:
    """Roll out ``n`` vehicles under ``controller`` through the cavity's record.

    Vehicles are flown in groups of nearby release times (``release_batches``), interleaved
    in model time, when the record does not fit the flow's snapshot cache, so memory stays
    bounded and the record is read once along the groups' way; the rows are in the order
    given and the results those of one group (a vehicle's draws depend on its id only).
    The first group runs on ``controller`` and ``sensor`` themselves, the others on copies.

    Args:
        cavity: an ``icenav.ocean.Cavity``.
        controller: the policy (``guidance.base.Controller``).
        start_xyz: release point (x, y, z) in local m, or one per vehicle (n, 3).
        n: number of vehicles.
        regions: end regions; reaching any ends the rollout (index recorded).
        vehicle: rates, depth rating, energy model, depth-keeping time constant.
        planner: its ``decision_period_s`` is the time between commands.
        experiment: horizon, integrator, step resolution, sea margin, seed.
        sensor: what the vehicles know (``simulation.sensing``); None: a perfect sensor.
        rng: if given, the experiment key is drawn from it instead of ``experiment.seed``.
        start_times: release model times (n,) or one for all, s; default: drawn per vehicle
            (``release_times``).
        progress: show a progress bar over decisions.
        vehicle_ids: (n,) global ids of these vehicles in the experiment (default 0..n−1);
            give the ids of a slice of a larger run to reproduce its rows exactly.

    Returns:
        The batch's ``Rollouts`` (positions at every decision and at the end).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive number of vehicles, got {n!r}")
    ids = np.arange(n) if vehicle_ids is None else np.asarray(vehicle_ids)
    if ids.shape != (n,):
        raise ValueError(f"vehicle_ids must hold {n} ids, got shape {ids.shape}")
    streams = VehicleStreams.from_seed(experiment.seed if rng is None else rng, ids)
    start = _start_positions(start_xyz, n, cavity.geometry)
    t0 = release_times(cavity.flow, experiment, streams, start_times)
    sensor = PerfectSensor() if sensor is None else sensor
    flight = _Flight(cavity, list(regions), vehicle, planner, experiment)
    batches = release_batches(cavity.flow, t0, flight.step.dt_s)
    phase = _record_phase(cavity.flow, t0)
    with tqdm(total=flight.n_decisions * len(batches), desc=controller.name, unit="decision",
              disable=not progress, leave=False) as bar:
        flights = [flight.fly(controller if g == 0 else copy.copy(controller),
                              sensor if g == 0 else copy.copy(sensor),
                              start[rows], t0[rows], streams.subset(rows), bar)
                   for g, rows in enumerate(batches)]
        parts = flight.interleave(flights, [float(phase[rows].min()) for rows in batches])
    if len(parts) == 1 and np.array_equal(batches[0], np.arange(n)):
        return parts[0]
    return Rollouts.concatenate(parts).take(np.argsort(np.concatenate(batches)))


class _StepRequest(NamedTuple):
    """One group's next ``steps`` internal steps: vehicles at ``state`` (x, y, z, ascent;
    local m, m) under ``ceiling`` (z, m), released at ``t0`` (s), steered to ``target`` (m; NaN
    uncontrolled); steps of ``h`` s from step ``first_step`` of decision period ``decision``
    (which began ``decision`` · δ s after release and has ``steps_per_decision`` steps; the
    steps may run on through ``boundaries`` more periods, whose first states are returned);
    ``elapsed`` (s) since release when they begin."""

    elapsed: float
    steps: int
    t0: np.ndarray
    decision: int
    first_step: int
    h: float
    state: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    ceiling: np.ndarray
    target: np.ndarray
    steps_per_decision: int
    boundaries: int = 0


def decision_count(experiment: ExperimentConfig, planner: PlannerConfig) -> int:
    """Decisions a vehicle takes in the horizon: ⌈horizon_days · 86400 / decision_period_s⌉ (a
    last, shorter period where they do not divide)."""
    horizon = experiment.horizon_days * SECONDS_PER_DAY
    return max(1, math.ceil(horizon / planner.decision_period_s * (1 - 1e-12)))


class _Flight:
    """What the groups of one ``simulate`` call share: the cavity, the end regions, the
    domain and the internal step (each group flies with its own controller and sensor)."""

    def __init__(self, cavity, regions: list[Region], vehicle: VehicleConfig,
                 planner: PlannerConfig, experiment: ExperimentConfig):
        self.cavity = cavity
        self.vehicle, self.experiment = vehicle, experiment
        self.horizon = experiment.horizon_days * SECONDS_PER_DAY
        self.period = planner.decision_period_s
        self.domain = Domain(cavity.geometry, planner.sea_margin_km, regions)
        self.step = internal_step(cavity, self.period, experiment.max_cell_fraction,
                                  vehicle.depth_time_constant_s)
        self.kernel = FlightKernel(cavity, vehicle, experiment.integrator, self.domain)
        # a group asks for a whole decision period's steps at once where the record is held
        # whole (then there is one group); interleaved groups take one step at a time
        self.whole_periods = cavity.flow.cache_info().whole_record or cavity.flow.times.size == 1
        self.n_decisions = decision_count(experiment, planner)

    def interleave(self, flights: list[Generator[_StepRequest, tuple, Rollouts]],
                   offsets: Sequence[float]) -> list[Rollouts]:
        """Fly groups (``fly`` generators) to their ends together in model time; their results
        in their order.

        ``offsets`` (s) are the groups' earliest release phases, so offset + elapsed is where in
        the record a group's earliest vehicle is (its key). The groups under way all take each
        internal step together (``take_steps``); a group joins when its offset is within one
        internal step of the smallest key, so the keys under way stay within a step of each
        other (every group advances by the same step) and the groups need the same snapshots.
        """
        results: list[Rollouts | None] = [None] * len(flights)
        waiting = sorted(range(len(flights)), key=lambda g: offsets[g], reverse=True)
        running: dict[int, _StepRequest] = {}

        def resume(g: int, result=None) -> None:
            try:
                running[g] = next(flights[g]) if result is None else flights[g].send(result)
            except StopIteration as finished:
                results[g] = finished.value
                running.pop(g, None)

        while waiting or running:
            if not running:
                resume(waiting.pop())
                continue
            lowest = min(offsets[g] + request.elapsed for g, request in running.items())
            while waiting and offsets[waiting[-1]] <= lowest + self.step.dt_s:
                resume(waiting.pop())
            groups = list(running)
            for g, result in zip(groups, self.take_steps([running[g] for g in groups]),
                                 strict=True):
                resume(g, result)
        return results

    def take_steps(self, requests: list[_StepRequest]) -> list[tuple]:
        """Take the groups' internal steps (as many for each) in one compiled call
        (``simulation.kernel``, which classifies every step's position; the end regions are
        tested here, at the steps it marks as candidates): for each group, its vehicles' (x, y,
        held z, ascent, ceiling) at their end or after the last step, their outcome and region
        index there, the steps they took, and their (x, y, z) (n, boundaries) at the ends of the
        decision periods the steps run through."""
        sizes = [request.t0.size for request in requests]
        steps = requests[0].steps
        if any(request.steps != steps for request in requests):
            raise RuntimeError("groups flown together must take the same number of steps")
        boundaries = requests[0].boundaries
        if boundaries and len(requests) > 1:
            raise RuntimeError("only a group flown alone may run on through decision periods")

        def joined(field):
            return np.concatenate([np.broadcast_to(getattr(request, field), size)
                                   for request, size in zip(requests, sizes, strict=True)])

        state = tuple(np.concatenate(parts) for parts in zip(
            *(request.state for request in requests), strict=True))
        # the latest start of a step, t_end, absorbs the rounding of t0 + elapsed at the end
        records = self.kernel.advance(
            steps, state, joined("ceiling"), joined("target"), joined("t0"), joined("decision"),
            joined("first_step"), joined("h"), self.cavity.flow.t_end, self.period,
            max(request.steps_per_decision for request in requests))
        n = state[0].size
        ended = records.ended_at < steps
        last = np.where(ended, records.ended_at, steps - 1)
        outcome = np.where(ended, records.ending, np.int8(Outcome.RUNNING))
        index = np.full(n, -1, dtype=np.int64)
        # the end regions' exact test at the steps the kernel found inside a region's box (at
        # or before each vehicle's other ending, over which a region wins): the first hit
        vehicles, at = np.nonzero(records.candidate)
        region = self.domain.region_at(records.x[vehicles, at], records.y[vehicles, at],
                                       records.z[vehicles, at])
        hit = region >= 0
        reached, first = np.unique(vehicles[hit], return_index=True)
        outcome[reached] = Outcome.REACHED
        last[reached] = at[hit][first]
        index[reached] = region[hit][first]
        rows = np.arange(n)
        ends = (np.arange(boundaries) + 1) * requests[0].steps_per_decision - 1
        result = (*(a[rows, last] for a in (records.x, records.y, records.z, records.ascent,
                                            records.ceiling)), outcome, index, last + 1,
                  *(a[:, ends] for a in (records.x, records.y, records.z)))
        bounds = np.cumsum(sizes)[:-1]
        return list(zip(*(np.split(a, bounds) for a in result), strict=True))

    def fly(self, controller: Controller, sensor: Sensor, start: np.ndarray, t0: np.ndarray,
            streams: VehicleStreams, bar: tqdm) -> Generator[_StepRequest, tuple, Rollouts]:
        """Roll out one group of vehicles released at ``start`` (n, 3) at times ``t0`` (n,).

        A generator: it yields a ``_StepRequest`` for each internal step, is sent the step's
        result (``take_steps``) and returns the group's ``Rollouts`` (``interleave`` runs it).
        """
        n = t0.size
        vehicle, step = self.vehicle, self.step
        horizon, period, n_decisions = self.horizon, self.period, self.n_decisions
        classify = self.domain.classify
        max_steps = self.kernel.max_steps(n)
        controller.reset(n, streams)
        sensor.reset(streams)
        n_obs = n_decisions + 1
        obs = {name: np.full((n, n_obs), np.nan)
               for name in ("time", "x", "y", "z", "target", "estimate_x", "estimate_y")}
        x, y, z = start[:, 0].copy(), start[:, 1].copy(), start[:, 2].copy()
        ascent = np.zeros(n)
        target = np.full(n, np.nan)
        status = np.zeros(n, dtype=np.int8)
        end_time = np.full(n, np.nan)
        arrival = np.full(n, np.nan)
        region_index = np.full(n, -1, dtype=np.int64)
        navigable, ceiling, _ = self.cavity.geometry.bounds_at(x, y)

        def record(rows, slot, elapsed):
            obs["time"][rows, slot] = elapsed
            obs["x"][rows, slot] = x[rows]
            obs["y"][rows, slot] = y[rows]
            obs["z"][rows, slot] = z[rows]
            obs["target"][rows, slot] = target[rows]

        record(np.arange(n), 0, 0.0)
        outcome, index = classify(x, y, z, navigable)
        at_start = outcome == Outcome.REACHED
        status[at_start] = Outcome.REACHED
        region_index[at_start] = index[at_start]
        arrival[at_start] = 0.0
        end_time[at_start] = t0[at_start]

        def decide(k):
            """Observe and command the vehicles under way at decision k, and record both."""
            elapsed0 = k * period
            if k > 0:
                record(run, k, elapsed0)
            truth = np.full((3, n), np.nan)
            truth[:, run] = x[run], y[run], z[run]
            observation = sensor.observe(t0 + elapsed0, truth[0], truth[1], truth[2])
            command = np.asarray(controller.command(observation), dtype=np.float64)
            if command.shape != (n,):
                raise ValueError(f"controller {controller.name!r} returned shape "
                                 f"{command.shape} for {n} vehicles")
            if fly_on and np.isfinite(command[run]).any():
                raise RuntimeError(f"controller {controller.name!r} is declared uncontrolled "
                                   "but commanded a depth")
            target[run] = clip_to_rating(command[run], vehicle)
            obs["target"][run, k] = target[run]
            ex, ey = _steered_by(controller, observation)
            steered = np.isfinite(command[run])
            obs["estimate_x"][run, k] = np.where(steered, ex[run], np.nan)
            obs["estimate_y"][run, k] = np.where(steered, ey[run], np.nan)

        # An uncontrolled policy's commands do not depend on what it observes: its vehicles
        # fly on through several whole decision periods in one compiled call, and each
        # decision is then taken in turn on the states at its period's start (the same
        # observations, commands and records as one period at a time, to the bit).
        fly_on = bool(getattr(controller, "uncontrolled", False)) and self.whole_periods
        run = np.flatnonzero(status == Outcome.RUNNING)
        k = 0
        while k < n_decisions:
            if run.size == 0:
                bar.update(n_decisions - k)
                break
            elapsed0 = k * period
            length = min(period, horizon - elapsed0)
            n_steps = max(1, math.ceil(length / step.dt_s * (1 - 1e-12)))
            h = length / n_steps
            periods = 1
            while (fly_on and k + periods < n_decisions
                   and horizon - (k + periods) * period >= period
                   and (periods + 1) * n_steps <= max_steps and length == period):
                periods += 1
            decide(k)

            wx, wy, wz, wa = x[run], y[run], z[run], ascent[run]
            wt0, wtarget, wceiling = t0[run], target[run], ceiling[run]
            s = 0
            total = periods * n_steps
            while s < total:
                steps = min(total - s, max_steps) if self.whole_periods else 1
                wx, wy, wz, wa, wceiling, outcome, index, taken, bx, by, bz = yield _StepRequest(
                    elapsed0 + s * h, steps, wt0, k, s, h, (wx, wy, wz, wa), wceiling, wtarget,
                    n_steps, periods - 1)
                period_of = (s + taken - 1) // n_steps  # the period each vehicle ended in
                for d in range(periods):
                    if d > 0:  # the next decision, on the states at its period's start
                        x[run], y[run], z[run] = bx[:, d - 1], by[:, d - 1], bz[:, d - 1]
                        bar.update(1)
                        decide(k + d)
                    ended = (outcome != Outcome.RUNNING) & (period_of == d)
                    if ended.any():
                        rows = run[ended]
                        elapsed = (k + d) * period + (s + taken[ended] - d * n_steps) * h
                        x[rows], y[rows], z[rows], ascent[rows] = wx[ended], wy[ended], \
                            wz[ended], wa[ended]
                        status[rows] = outcome[ended]
                        end_time[rows] = t0[rows] + elapsed
                        reached = outcome[ended] == Outcome.REACHED
                        arrival[rows[reached]] = elapsed[reached]
                        region_index[rows] = index[ended]
                        record(rows, k + d + 1, elapsed)
                        keep = ~ended
                        run = run[keep]
                        wx, wy, wz, wa = wx[keep], wy[keep], wz[keep], wa[keep]
                        wt0, wtarget, wceiling = wt0[keep], wtarget[keep], wceiling[keep]
                        outcome, index, taken = outcome[keep], index[keep], taken[keep]
                        period_of = period_of[keep]
                        bx, by, bz = bx[keep], by[keep], bz[keep]
                    if run.size == 0:
                        periods = d + 1
                        break
                if run.size == 0:
                    break
                s += steps
            x[run], y[run], z[run], ascent[run], ceiling[run] = wx, wy, wz, wa, wceiling
            bar.update(1)
            bar.set_postfix(running=int(run.size), refresh=False)
            k += periods

        status[run] = Outcome.TIMEOUT
        end_time[run] = t0[run] + horizon
        record(run, n_decisions, horizon)
        return Rollouts(
            policy=controller.name,
            status=status,
            start_time_s=t0,
            end_time_s=end_time,
            arrival_time_s=arrival,
            region_index=region_index,
            energy_j=energy_used(end_time - t0, ascent, vehicle),
            track_time_s=obs["time"],
            track_x=obs["x"],
            track_y=obs["y"],
            track_z=obs["z"],
            track_target_z=obs["target"],
            track_estimate_x=obs["estimate_x"],
            track_estimate_y=obs["estimate_y"],
            diagnostics=self.diagnostics(controller, sensor),
        )

    def diagnostics(self, controller: Controller, sensor: Sensor
                    ) -> dict[str, float | int | str]:
        """How a group was run, with its controller's and sensor's counters."""
        step, experiment = self.step, self.experiment
        diagnostics: dict[str, float | int | str] = {
            "integrator": experiment.integrator,
            "internal_step_s": step.dt_s,
            "steps_per_decision": step.steps_per_decision,
            "decision_period_s": self.period,
            "max_horizontal_speed_m_s": step.max_speed_m_s,
            "smallest_cell_m": step.smallest_cell_m,
            "depth_time_constant_s": self.vehicle.depth_time_constant_s,
        }
        report = getattr(controller, "diagnostics", None)
        if callable(report):
            diagnostics.update({f"controller_{key}": value for key, value in report().items()})
        diagnostics.update({f"sensor_{key}": value
                            for key, value in sensor.diagnostics().items()})
        return diagnostics
