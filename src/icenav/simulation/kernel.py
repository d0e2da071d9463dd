"""The simulator's compiled step: every vehicle of a batch advanced through many internal steps in
one numba kernel, parallel over vehicles.

Per vehicle and internal step of length h (s), with the effective target min(target, ceiling)
(the ceiling at the vehicle's last position; NaN target: uncontrolled):

1. the state (x, y, z, ascent; local m, m) advances by one step of the integrator through
   (dx/dt, dy/dt, dz/dt, d ascent/dt) = (u·mx, v·my, w + c, max(c, 0)) — the flow
   interpolated on its C-grid at the stage's position and time (``ocean.flow.point_velocity_at``;
   the two middle stages share their time's bracket, and each stage starts its search for the
   vehicle's cell from the previous stage's),
   the grid's metric factors (``ocean.grid.point_metric``) and the buoyancy-driven speed c of the
   depth-keeping law (``simulation.vehicle.buoyancy_speed``):

   - ``rk4``: classical Runge–Kutta, stages at t, t + h/2 (twice) and t + h;
   - ``euler``: forward Euler, the rates at t;

2. the column's bounds are looked up (``ocean.geometry.point_bounds``): in a navigable column
   the depth is held within [floor, ceiling] and the ceiling noted;
3. the position is classified (``simulation.outcomes.point_ending``): swept to sea or out of
   navigable water, the vehicle stops there; inside an end region's box the step is marked a
   candidate, for the caller's exact test of the regions.

Step s of a vehicle is step j = (first_step + s) mod m_d of decision period
k = decision + ⌊(first_step + s) / m_d⌋ (m_d steps a period of δ s: one call may span several
periods of an uncontrolled vehicle) and begins at model time min(t0 + (k·δ + j·h), t_limit),
exactly as the simulator counts it. All vehicles take a period's steps together (blocks of m_d
steps, parallel over vehicles). Every step's state is recorded; after a vehicle stops its
last state fills the remaining records. The caller tests the candidate steps against the
regions and takes each vehicle's first ending.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from icenav.config import VehicleConfig
from icenav.ocean.flow import NO_HINTS, point_velocity_at, view_time
from icenav.ocean.geometry import point_bounds
from icenav.ocean.grid import point_metric
from icenav.simulation.integrate import INTEGRATORS
from icenav.simulation.outcomes import Domain, Outcome, point_ending
from icenav.simulation.vehicle import buoyancy_speed

#: Ranges the vehicles are split into, run in parallel (a few per thread balances the load).
KERNEL_CHUNKS = 64

_RUNNING = int(Outcome.RUNNING)

#: Fewer vehicle-steps than this in one call run on one thread.
PARALLEL_MIN_STEPS = 256

#: Largest size of one call's step records (five float64 and a flag per vehicle and step),
#: bytes.
RECORD_BYTES = 64 * 1024**2
#: Bytes of the records of one vehicle-step.
RECORD_STEP_BYTES = 5 * 8 + 1


class StepRecords(NamedTuple):
    """States after each of m internal steps of n vehicles.

    Attributes:
        x, y, z: (n, m) positions, local m (z held within the column where navigable).
        ascent: (n, m) metres of buoyancy-driven ascent so far.
        ceiling: (n, m) ceiling z of the column at that position, m.
        candidate: (n, m) navigable and inside an end region's box (``point_ending``).
        ended_at: (n,) the step at which the vehicle was swept out or left navigable water and
            stopped (m if it did not); later records repeat that step's.
        ending: (n,) its ``Outcome`` there (SWEPT or GROUNDED; RUNNING if it did not stop).
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    ascent: np.ndarray
    ceiling: np.ndarray
    candidate: np.ndarray
    ended_at: np.ndarray
    ending: np.ndarray


@njit(cache=True, inline="always")
def _step_time(t0, decision, step, h, period, steps_per_decision, t_limit):
    """Model time (s) at which step ``step`` (counted from the start of decision period
    ``decision``, of ``steps_per_decision`` steps of ``h`` s each) of a vehicle released at
    ``t0`` begins: t0 + (k·period + j·h) for its period k and step j there, at most
    ``t_limit``."""
    later = step // steps_per_decision
    j = step - later * steps_per_decision
    return min(t0 + ((decision + later) * period + j * h), t_limit)


@njit(cache=True, error_model="numpy")
def _advance_range(lo, hi, s0, s1, rk4, x, y, z, ascent, ceiling, target, t0, decision,
                   first_step, h, t_limit, period, steps_per_decision, flow, metric, columns,
                   endings, tau, descent, ascent_rate, out_x, out_y, out_z, out_ascent,
                   out_ceiling, candidate, ended_at, ending):
    """Vehicles lo..hi−1 through steps s0..s1−1 of the call into the records, from the start
    state (s0 = 0) or the records' state after step s0 − 1; see ``advance``."""
    for p in range(lo, hi):
        if s0 == 0:
            px, py, pz, pa, top = x[p], y[p], z[p], ascent[p], ceiling[p]
            left = out_x.shape[1]
            ending[p] = _RUNNING
        else:
            px, py, pz = out_x[p, s0 - 1], out_y[p, s0 - 1], out_z[p, s0 - 1]
            pa, top = out_ascent[p, s0 - 1], out_ceiling[p, s0 - 1]
            left = ended_at[p]
        dt = h[p]
        half = 0.5 * dt
        sixth = dt / 6.0
        hints = NO_HINTS
        for s in range(s0 if left > s0 else s1, s1):
            t = _step_time(t0[p], decision[p], first_step[p] + s, dt, period,
                           steps_per_decision, t_limit)
            goal = target[p]
            if not np.isnan(goal):
                goal = min(goal, top)
            # the stages in one loop, so the rates are compiled once (compile time)
            a1 = b1 = c1 = d1 = a2 = b2 = c2 = d2 = a3 = b3 = c3 = d3 = 0.0
            when = view_time(flow, t)
            qx, qy, qz = px, py, pz
            for stage in range(4 if rk4 else 1):
                # the rates (dx/dt, dy/dt, dz/dt, d ascent/dt) at the stage, written out here
                # rather than in a helper: each level of numba's inlining copies the flow's
                # code again (compile time)
                u, v, w, hints = point_velocity_at(flow, qx, qy, qz, when, hints)
                mx, my = point_metric(metric, qx, qy)
                buoyancy = buoyancy_speed(qz, w, goal, tau, descent, ascent_rate)
                a, b, c, d = u * mx, v * my, w + buoyancy, max(buoyancy, 0.0)
                if stage == 0:
                    a1, b1, c1, d1 = a, b, c, d
                    when = view_time(flow, t + half)
                    qx, qy, qz = px + half * a, py + half * b, pz + half * c
                elif stage == 1:
                    a2, b2, c2, d2 = a, b, c, d
                    qx, qy, qz = px + half * a, py + half * b, pz + half * c
                elif stage == 2:
                    a3, b3, c3, d3 = a, b, c, d
                    when = view_time(flow, t + dt)
                    qx, qy, qz = px + dt * a, py + dt * b, pz + dt * c
                else:
                    px = px + sixth * (a1 + 2.0 * a2 + 2.0 * a3 + a)
                    py = py + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b)
                    pz = pz + sixth * (c1 + 2.0 * c2 + 2.0 * c3 + c)
                    pa = pa + sixth * (d1 + 2.0 * d2 + 2.0 * d3 + d)
            if not rk4:
                px = px + dt * a1
                py = py + dt * b1
                pz = pz + dt * c1
                pa = pa + dt * d1
            ok, top, bottom = point_bounds(columns, px, py)
            if ok:
                pz = min(max(pz, bottom), top)
            out_x[p, s], out_y[p, s], out_z[p, s] = px, py, pz
            out_ascent[p, s], out_ceiling[p, s] = pa, top
            code, candidate[p, s] = point_ending(endings, px, py, pz, ok)
            if code != _RUNNING:
                left = s
                ending[p] = code
                break
        for s in range(max(left + 1, s0), s1):
            out_x[p, s], out_y[p, s], out_z[p, s] = px, py, pz
            out_ascent[p, s], out_ceiling[p, s] = pa, top
            candidate[p, s] = False
        ended_at[p] = left


@njit(parallel=True, cache=True, error_model="numpy")
def _advance_parallel(m, rk4, x, y, z, ascent, ceiling, target, t0, decision, first_step, h,
                      t_limit, period, steps_per_decision, flow, metric, columns, endings, tau,
                      descent, ascent_rate, out_x, out_y, out_z, out_ascent, out_ceiling,
                      candidate, ended_at, ending):
    """``_advance_range`` over all vehicles, split in ``KERNEL_CHUNKS`` ranges run in
    parallel, a block of ``steps_per_decision`` steps at a time: the vehicles take each block
    together, so the snapshots they need are read from memory once a block rather than once a
    range of vehicles (one vehicle flying a whole call alone sweeps the record by itself)."""
    n = x.shape[0]
    size = (n + KERNEL_CHUNKS - 1) // KERNEL_CHUNKS
    for s0 in range(0, m, steps_per_decision):
        s1 = min(m, s0 + steps_per_decision)
        for chunk in prange(KERNEL_CHUNKS):
            _advance_range(chunk * size, min(n, (chunk + 1) * size), s0, s1, rk4, x, y, z,
                           ascent, ceiling, target, t0, decision, first_step, h, t_limit,
                           period, steps_per_decision, flow, metric, columns, endings, tau,
                           descent, ascent_rate, out_x, out_y, out_z, out_ascent, out_ceiling,
                           candidate, ended_at, ending)


@njit(cache=True, error_model="numpy")
def _step_times(t0, decision, step, h, period, steps_per_decision, t_limit):
    """``_step_time`` of every vehicle (arrays (n,), scalars shared)."""
    out = np.empty(t0.shape[0])
    for p in range(t0.shape[0]):
        out[p] = _step_time(t0[p], decision[p], step[p], h[p], period, steps_per_decision,
                            t_limit)
    return out


class FlightKernel:
    """The compiled step of one cavity, vehicle, integrator and ``domain`` (``advance``)."""

    def __init__(self, cavity, vehicle: VehicleConfig, integrator: str, domain: Domain):
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator {integrator!r} is not known; allowed: "
                             f"{', '.join(INTEGRATORS)}")
        self.flow = cavity.flow
        self.metric = cavity.grid.metric_view
        self.columns = cavity.geometry.columns
        self.endings = domain.view
        self.rk4 = integrator == "rk4"
        self.rates = (float(vehicle.depth_time_constant_s), float(vehicle.descent_rate_m_s),
                      float(vehicle.ascent_rate_m_s))

    @staticmethod
    def max_steps(n: int) -> int:
        """Most steps one call records for n vehicles (``RECORD_BYTES``)."""
        return max(1, RECORD_BYTES // (RECORD_STEP_BYTES * max(1, n)))

    def advance(self, steps: int, state: tuple[np.ndarray, ...], ceiling: np.ndarray,
                target: np.ndarray, t0: np.ndarray, decision: np.ndarray,
                first_step: np.ndarray, h: np.ndarray, t_limit: float, period: float,
                steps_per_decision: int) -> StepRecords:
        """``steps`` internal steps of n vehicles.

        Args:
            steps: number of steps m (more than ``steps_per_decision`` − ``first_step``: the
                steps run on into the next periods, at the same target).
            state: (x, y, z, ascent) (n,) each; local m, m.
            ceiling: (n,) ceiling z at the current positions, m.
            target: (n,) commanded depth, m (NaN: uncontrolled).
            t0: (n,) release model times, s.
            decision: (n,) index k of the decision period the steps begin in (it began k·period
                s after release).
            first_step: (n,) index of the first step within that decision period.
            h: (n,) step length, s.
            t_limit: latest model time a step may begin at, s.
            period: decision period δ, s.
            steps_per_decision: steps of ``h`` in a period.
        """
        decision = np.ascontiguousarray(decision, dtype=np.int64)
        first_step = np.ascontiguousarray(first_step, dtype=np.int64)
        h = np.ascontiguousarray(h, dtype=np.float64)
        t0 = np.ascontiguousarray(t0, dtype=np.float64)
        spd = int(steps_per_decision)
        first = _step_times(t0, decision, first_step, h, float(period), spd, t_limit)
        last = _step_times(t0, decision, first_step + (steps - 1), h, float(period), spd,
                           t_limit) + h
        view = self.flow.view(float(first.min()), float(last.max()))
        arrays = [np.ascontiguousarray(a, dtype=np.float64)
                  for a in (*state, ceiling, target, t0)]
        n = arrays[0].size
        records = StepRecords(*(np.empty((n, steps)) for _ in range(5)),
                              np.empty((n, steps), dtype=np.bool_), np.empty(n, dtype=np.int64),
                              np.empty(n, dtype=np.int8))
        common = (*arrays, decision, first_step, h, float(t_limit), float(period), spd, view,
                  self.metric, self.columns, self.endings, *self.rates, *records)
        if n * steps >= PARALLEL_MIN_STEPS:
            _advance_parallel(int(steps), self.rk4, *common)
        else:  # waking the threads would cost more than it saves
            _advance_range(0, n, 0, int(steps), self.rk4, *common)
        return records
