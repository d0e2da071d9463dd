"""The simulator's integrators and the internal step that resolves the flow.

Integrators (``simulation.kernel`` runs them, compiled):

- ``"rk4"`` (default): classical fourth-order Runge–Kutta in space *and* time — the stages
  sample the flow at t, t + dt/2 (twice) and t + dt, so a flow interpolated linearly between
  snapshots is integrated exactly where it is polynomial (degree ≤ 4) in time.
- ``"euler"``: forward Euler, the rates sampled once at the start of the step (first order).

Internal step: a vehicle may move at most ``ExperimentConfig.max_cell_fraction`` of the
smallest horizontal cell per step at the fastest horizontal current of the record, and no
longer than the depth-keeping time constant τ (so the vertical control loop is resolved); the
step divides the decision period into an integer number of equal steps.
"""

from __future__ import annotations

import math
import weakref
from typing import NamedTuple

import numpy as np
import xarray as xr

INTEGRATORS = ("rk4", "euler")

#: Bytes of one component's snapshots read at a time when scanning a record held in memory.
SCAN_BLOCK_BYTES = 256 * 1024**2


# ----------------------------------------------------------------------------- the record's speed
def _abs_max(var: xr.DataArray) -> float:
    """max |var| over a (time, ...) variable with bounded memory (dask chunk by chunk, or numpy
    blocks of snapshots)."""
    if var.chunks is not None:
        return float(np.abs(var.data).max().compute())
    nt = var.shape[0]
    per_snapshot = max(1, var[0].nbytes)
    block = max(1, SCAN_BLOCK_BYTES // per_snapshot)
    return max(float(np.abs(np.asarray(var[i:i + block].values)).max())
               for i in range(0, nt, block))


_SPEED_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def max_horizontal_speed(cavity) -> float:
    """Upper bound of the record's horizontal rate, projected m/s: √((max|U|·max mx)² +
    (max|V|·max my)²) over all snapshots and faces (``grid.metric_factors``). Cached per
    cavity."""
    if cavity in _SPEED_CACHE:
        return _SPEED_CACHE[cavity]
    ds = cavity.dataset
    g = cavity.grid
    mx, my = g.metric_factors(*np.meshgrid(g.xc, g.yc))
    u_max = _abs_max(ds["U"]) * float(np.max(mx))
    v_max = _abs_max(ds["V"]) * float(np.max(my))
    speed = math.hypot(u_max, v_max)
    if not math.isfinite(speed):
        raise ValueError(f"{cavity.source}: U or V holds NaN or Inf; cannot size the time step")
    _SPEED_CACHE[cavity] = speed
    return speed


def share_max_horizontal_speed(cavity, speed_m_s: float) -> None:
    """Record ``max_horizontal_speed`` of ``cavity`` as computed elsewhere (a cluster worker
    flying the record its client scanned), so it is not scanned again."""
    if not (math.isfinite(speed_m_s) and speed_m_s >= 0):
        raise ValueError(f"max horizontal speed must be finite and >= 0, got {speed_m_s}")
    _SPEED_CACHE[cavity] = float(speed_m_s)


class InternalStep(NamedTuple):
    """The simulator's step.

    Attributes:
        dt_s: internal step, s.
        steps_per_decision: integer number of steps per decision period.
        max_speed_m_s: fastest horizontal current of the record (bound), m/s.
        smallest_cell_m: smallest horizontal cell width, m.
    """

    dt_s: float
    steps_per_decision: int
    max_speed_m_s: float
    smallest_cell_m: float


def internal_step(cavity, decision_period_s: float, max_cell_fraction: float,
                  time_constant_s: float) -> InternalStep:
    """Step (s) dividing ``decision_period_s`` into equal steps, each moving a vehicle at most
    ``max_cell_fraction`` of the smallest cell at the record's fastest current and no longer
    than ``time_constant_s``."""
    if not (decision_period_s > 0 and 0 < max_cell_fraction <= 1 and time_constant_s > 0):
        raise ValueError(
            f"internal step needs decision_period_s > 0 (got {decision_period_s}), "
            f"0 < max_cell_fraction <= 1 (got {max_cell_fraction}), time_constant_s > 0 "
            f"(got {time_constant_s})")
    grid = cavity.grid
    smallest = float(min(grid.cell_dx.min(), grid.cell_dy.min()))
    speed = max_horizontal_speed(cavity)
    dt_max = time_constant_s
    if speed > 0:
        dt_max = min(dt_max, max_cell_fraction * smallest / speed)
    steps = max(1, math.ceil(decision_period_s / dt_max * (1 - 1e-12)))
    return InternalStep(decision_period_s / steps, steps, speed, smallest)
