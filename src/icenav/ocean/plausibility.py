"""Plausibility of a cavity record: cell widths, level thicknesses, depth and the time between
snapshots within bounds an ocean model can have (``PlausibilityConfig``), so that wrong data (a
byte-swapped grid file, degrees read as metres, a wrong model time step) stop with an error that
names what is wrong instead of giving a run that never ends or a record 0 s long. The speeds are
checked by the scan of the whole record (``ocean.dataset.validate_record``).
"""

from __future__ import annotations

import logging

import numpy as np

from icenav.config import PlausibilityConfig
from icenav.errors import CavityDataError
from icenav.ocean.grid import CGrid

log = logging.getLogger("icenav")


def report_implausible(problems: list[str], bounds: PlausibilityConfig) -> None:
    """Stop on ``problems`` (``bounds.enforce``), else log them as warnings.

    Raises:
        CavityDataError: the problems, one per line.
    """
    if not problems:
        return
    if bounds.enforce:
        raise CavityDataError("\n".join(problems))
    for problem in problems:
        log.warning("%s (data.plausible.enforce = false: going on)", problem)


def _outside(values: np.ndarray, low: float, high: float) -> int | None:
    bad = ~((values >= low) & (values <= high))
    return int(np.argmax(bad)) if bad.any() else None


def check_plausible(grid: CGrid, times: np.ndarray, where: str, bounds: PlausibilityConfig,
                    delta_t: float | None = None) -> None:
    """Check a record's grid and snapshot times (s) against ``bounds``; ``where`` names the
    source, ``delta_t`` the MITgcm time step its times come from (s), if any.

    Raises:
        CavityDataError: naming the source, the coordinate or time and its index, the value
            and the bound (the ``data.plausible`` key that sets it), unless ``bounds.enforce``
            is off (then warnings).
    """
    g = grid
    problems = []
    for axis, faces, end, name in (("x", g.xg, g.x_east, "XG"), ("y", g.yg, g.y_north, "YG")):
        widths = np.diff(np.append(faces, end))
        k = _outside(widths, bounds.min_cell_m, bounds.max_cell_m)
        if k is not None:
            problems.append(
                f"{where}: the cell at {name} index {k} is {widths[k]:.6g} m wide along {axis} "
                f"(local metres); expected {bounds.min_cell_m:g} to {bounds.max_cell_m:g} m "
                "(data.plausible.min_cell_m / max_cell_m): a wrong grid file or geometry?")
    k = _outside(g.drf, bounds.min_level_m, bounds.max_level_m)
    if k is not None:
        problems.append(
            f"{where}: level {k} is {g.drf[k]:.6g} m thick; expected {bounds.min_level_m:g} to "
            f"{bounds.max_level_m:g} m (data.plausible.min_level_m / max_level_m)")
    if -g.zf[-1] > bounds.max_depth_m:
        problems.append(
            f"{where}: the deepest level face is {-g.zf[-1]:.6g} m below the sea surface; "
            f"expected at most {bounds.max_depth_m:g} m (data.plausible.max_depth_m)")
    if times.size > 1:
        intervals = np.diff(times)
        k = _outside(intervals, bounds.min_snapshot_interval_s, bounds.max_snapshot_interval_s)
        if k is not None:
            how = (f" (iteration numbers x the model time step deltaT = {float(delta_t):.6g} s:"
                   " is data.delta_t_s or the namelist's deltaT right?)"
                   if delta_t is not None else "")
            problems.append(
                f"{where}: snapshots {k} and {k + 1} are {intervals[k]:.6g} s apart{how}; "
                f"expected {bounds.min_snapshot_interval_s:g} to "
                f"{bounds.max_snapshot_interval_s:g} s (data.plausible.min_snapshot_interval_s /"
                " max_snapshot_interval_s)")
    report_implausible(problems, bounds)
