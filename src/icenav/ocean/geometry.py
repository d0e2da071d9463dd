"""Navigable water of a cavity: ceiling (ice base or sea surface) and floor (sea bed).

Per water column the ceiling and floor are derived from ``hFacC`` at the cell centres:
the uppermost wet cell of a column is open in its *lower* part (the ice base cuts its top), the
lowest wet cell of the column's contiguous wet run is open in its *upper* part (the sea bed cuts
its bottom). So with ``k_top``/``k_bot`` those cells and ``zf`` the level faces::

    ceiling = zf[k_top + 1] + hFacC[k_top] * drF[k_top]
    floor   = zf[k_bot]     - hFacC[k_bot] * drF[k_bot]

A column of a single wet cell is ambiguous; there the ice draft ``rSurfC`` decides when the
dataset has it, else the partial cell is taken to be cut by the sea bed when it is the top level
and by the ice base otherwise. When ``rSurfC`` is present it gives the ceiling of every wet
column.

Between columns the ceiling and floor are interpolated bilinearly from the cell centres. A point
is navigable when it lies within the outer cell centres (half a cell inside the model's edges),
all four surrounding columns hold water, and ``floor <= z <= ceiling`` there. z is metres,
negative downward.

The grounding line (:func:`grounding_line_columns`) is where the ice base meets the bed under
the deepest ice: ice-covered columns next to a dry column whose draft lies in the deepest
quarter of the drafts along the walls and whose water column has thinned out.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange
from scipy import ndimage

from icenav.errors import CavityDataError
from icenav.ocean.cells import bilinear, locate_point, search_right
from icenav.ocean.grid import CGrid

#: Thin: a wall column's water column is at most this fraction of the thickest ice-covered
#: column: there the ice base has come down to (nearly) meet the sea bed.
GROUNDING_LINE_THIN_FRACTION = 0.25
#: Deep: a wall column's ice draft lies within this fraction of the range of ice-wall drafts of
#: the deepest one (the deepest quarter of the drafts along the walls): the ice deepens toward
#: the grounding line, so walls under shallow ice (side walls near the ice front, the walls of a
#: side embayment) are not grounding line, however thin their water column.
GROUNDING_LINE_DEEP_FRACTION = 0.25


class ColumnView(NamedTuple):
    """What a compiled kernel needs for the point queries of ``point_bounds``: the cell
    centres (local m), the wet columns and the ceiling and floor there (z, m)."""

    xc: np.ndarray
    yc: np.ndarray
    wet: np.ndarray
    ceiling: np.ndarray
    floor: np.ndarray


@njit(cache=True, inline="always")
def point_bounds(columns, x, y):
    """(column navigable, ceiling z, floor z) at one point (local m) of a ``ColumnView``:
    navigable when it lies within the outer centres and its four surrounding columns are wet;
    ceiling and floor bilinear between the centres."""
    i, fx, inside_x = locate_point(columns.xc, x)
    j, fy, inside_y = locate_point(columns.yc, y)
    wet = columns.wet
    ok = (inside_x and inside_y and wet[j, i] and wet[j, i + 1] and wet[j + 1, i]
          and wet[j + 1, i + 1])
    return ok, bilinear(columns.ceiling, i, j, fx, fy), bilinear(columns.floor, i, j, fx, fy)


#: Fewer points than this are bounded on one thread (waking threads costs more than it saves).
PARALLEL_MIN_POINTS = 1 << 14
#: Ranges the parallel bounds split the points into (a few per thread balances the load).
KERNEL_CHUNKS = 64


@njit(cache=True, inline="always")
def _bounds_range(lo, hi, columns, x, y, ok, top, bottom):
    """``point_bounds`` of points lo..hi−1 into ``ok``, ``top``, ``bottom``."""
    for p in range(lo, hi):
        ok[p], top[p], bottom[p] = point_bounds(columns, x[p], y[p])


@njit(cache=True, error_model="numpy")
def _bounds_serial(columns, x, y):
    """``point_bounds`` of every point of flat ``x``, ``y``."""
    n = x.shape[0]
    ok, top, bottom = np.empty(n, dtype=np.bool_), np.empty(n), np.empty(n)
    _bounds_range(0, n, columns, x, y, ok, top, bottom)
    return ok, top, bottom


@njit(parallel=True, cache=True, error_model="numpy")
def _bounds_parallel(columns, x, y):
    """As ``_bounds_serial``, over ``KERNEL_CHUNKS`` ranges of points run in parallel."""
    n = x.shape[0]
    ok, top, bottom = np.empty(n, dtype=np.bool_), np.empty(n), np.empty(n)
    size = (n + KERNEL_CHUNKS - 1) // KERNEL_CHUNKS
    for chunk in prange(KERNEL_CHUNKS):
        _bounds_range(chunk * size, min(n, (chunk + 1) * size), columns, x, y, ok, top, bottom)
    return ok, top, bottom


@njit(cache=True, inline="always")
def column_at(xg, yg, nx, ny, x, y):
    """(j, i) of the column holding the point (x, y) (local m): the last west (south) face
    ``xg`` (``yg``) at or before it, clipped to the grid (``np.searchsorted(side="right") −
    1``; NaN: the last column)."""
    return (min(max(search_right(yg, y) - 1, 0), ny - 1),
            min(max(search_right(xg, x) - 1, 0), nx - 1))


@njit(cache=True, error_model="numpy")
def _columns_of(xg, yg, nx, ny, x, y):
    """``column_at`` of each point of flat ``x``, ``y``: (j, i)."""
    n = x.shape[0]
    j = np.empty(n, dtype=np.int64)
    i = np.empty(n, dtype=np.int64)
    for p in range(n):
        j[p], i[p] = column_at(xg, yg, nx, ny, x[p], y[p])
    return j, i


def grounding_line_columns(ice_wall: np.ndarray, draft: np.ndarray, thickness: np.ndarray,
                           thickest: float, level_m: float) -> tuple[np.ndarray, bool]:
    """The grounding line among the ice-wall columns, and whether its water column thins out.

    The grounding line is where the ice base meets the bed under the deepest ice: the ice-wall
    columns (ice-covered, next to a dry column) that are both

    * deep: ice ``draft`` (m, positive down) at least ``deepest - GROUNDING_LINE_DEEP_FRACTION
      * (deepest - shallowest)`` over the ice-wall drafts, and
    * thin: water column at most ``GROUNDING_LINE_THIN_FRACTION * thickest`` (the thickest
      ice-covered column), or within one model level (``level_m``) of the thinnest deep wall
      column.

    Where the water column pinches out against the bed (a sloping grounding line) the first
    limit of "thin" decides and the second only adds columns as thin as the thinnest to within
    a level. Where no column thins out (a cavity closed by vertical walls, like ISOMIP's) the
    second picks the deep wall columns with the thinnest water column, which play the grounding
    line's role. So the result is never empty when ``ice_wall`` is not.

    Returns:
        (mask, thins): the (ny, nx) grounding-line columns, and whether any of them is thin by
        the first limit (False: the cavity ends in vertical walls).
    """
    if not ice_wall.any():
        return np.zeros_like(ice_wall), False
    wall_draft = draft[ice_wall]
    deepest, shallowest = float(wall_draft.max()), float(wall_draft.min())
    deep = ice_wall & (draft >= deepest - GROUNDING_LINE_DEEP_FRACTION * (deepest - shallowest))
    thin_limit = GROUNDING_LINE_THIN_FRACTION * thickest
    limit = max(thin_limit, float(thickness[deep].min()) + level_m)
    mask = deep & (thickness <= limit)
    return mask, bool((thickness[mask] <= thin_limit).any())


def _neighbours(mask: np.ndarray) -> list[np.ndarray]:
    """The 4-neighbour values of a (ny, nx) mask; outside the domain counts as False."""
    padded = np.pad(mask, 1, constant_values=False)
    return [padded[1:-1, :-2], padded[1:-1, 2:], padded[:-2, 1:-1], padded[2:, 1:-1]]


class Geometry:
    """Ceiling, floor and masks of the water columns of a C-grid.

    Attributes:
        ceiling: (ny, nx) z of the ice base or sea surface at cell centres, m (0 in dry columns).
        floor: (ny, nx) z of the sea bed at cell centres, m (0 in dry columns).
        wet: (ny, nx) columns that hold water.
        ice: (ny, nx) wet columns under ice (ceiling below the sea surface).
        thickness: (ny, nx) water-column thickness, m (0 in dry columns).
        ice_front: (ny, nx) ice-covered columns next to open water.
        ice_wall: (ny, nx) ice-covered columns next to a dry column.
        grounding_line: (ny, nx) ice-wall columns where the ice base meets the bed under the
            deepest ice: deep (draft in the deepest ``GROUNDING_LINE_DEEP_FRACTION`` of the
            ice-wall drafts) and thin (water column at most ``GROUNDING_LINE_THIN_FRACTION`` of
            the thickest ice-covered column, or within one level of the thinnest deep wall
            column); see :func:`grounding_line_columns`. Empty only without an ice wall.
        grounding_line_thins: whether the water column thins out at the grounding line (False:
            the cavity ends in vertical walls and the deep wall columns with the thinnest water
            column stand in for it).
        columns: the centres, wet columns, ceiling and floor for compiled kernels
            (``point_bounds``).
    """

    def __init__(self, grid: CGrid, ice_draft: np.ndarray | None = None):
        self.grid = grid
        hfac = grid.hfac_c
        nz, ny, nx = hfac.shape
        wet_cells = hfac > 0
        self.wet = wet_cells.any(axis=0)
        if not self.wet.any():
            raise CavityDataError("cavity dataset: hFacC has no wet cell: there is no water")
        levels = np.arange(nz)[:, None, None]
        k_top = np.argmax(wet_cells, axis=0)
        dry_below = ~wet_cells & (levels > k_top)
        k_bot = np.where(dry_below.any(axis=0), np.argmax(dry_below, axis=0) - 1, nz - 1)
        jj, ii = np.indices((ny, nx))
        h_top = hfac[k_top, jj, ii]
        h_bot = hfac[k_bot, jj, ii]
        zf, drf = grid.zf, grid.drf
        ceiling = zf[k_top + 1] + h_top * drf[k_top]
        floor = zf[k_bot] - h_bot * drf[k_bot]
        single = k_top == k_bot
        if ice_draft is not None:
            ice_draft = np.asarray(ice_draft, dtype=np.float64)
            if ice_draft.shape != (ny, nx):
                raise CavityDataError(
                    f"cavity dataset: rSurfC has shape {ice_draft.shape}, expected {(ny, nx)}"
                )
            ceiling = np.where(self.wet, ice_draft, ceiling)
            floor = np.where(single, ceiling - h_top * drf[k_top], floor)
        else:
            sea_floor_cut = single & (k_top == 0)
            ceiling = np.where(sea_floor_cut, zf[0], ceiling)
            floor = np.where(sea_floor_cut, zf[0] - h_top * drf[0],
                             np.where(single, ceiling - h_top * drf[k_top], floor))
        self.ceiling = np.where(self.wet, ceiling, 0.0)
        self.floor = np.where(self.wet, floor, 0.0)
        self.columns = ColumnView(np.ascontiguousarray(grid.xc, dtype=np.float64),
                                  np.ascontiguousarray(grid.yc, dtype=np.float64),
                                  np.ascontiguousarray(self.wet), self.ceiling, self.floor)
        self.thickness = self.ceiling - self.floor
        self.ice = self.wet & (self.ceiling < zf[0] - 1e-3)
        open_water = self.wet & ~self.ice
        dry = ~self.wet
        self.ice_front = self.ice & np.any(_neighbours(open_water), axis=0)
        self.ice_wall = self.ice & np.any(_neighbours(dry), axis=0)
        thickest = float(self.thickness[self.ice].max()) if self.ice.any() else 0.0
        self.grounding_line, self.grounding_line_thins = grounding_line_columns(
            self.ice_wall, -self.ceiling, self.thickness, thickest, float(drf.max()))

    # ---------------------------------------------------------------- point queries
    def bounds_at(self, x, y) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(column navigable, ceiling z, floor z) at points (x, y) in one pass
        (``point_bounds``)."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64),
                                   np.asarray(y, dtype=np.float64))
        bounds = _bounds_parallel if x.size >= PARALLEL_MIN_POINTS else _bounds_serial
        ok, top, bottom = bounds(self.columns, np.ascontiguousarray(x).ravel(),
                                 np.ascontiguousarray(y).ravel())
        return ok.reshape(x.shape), top.reshape(x.shape), bottom.reshape(x.shape)

    def navigable(self, x, y, z) -> np.ndarray:
        """Whether points (x, y, z) lie in navigable water (boundaries included)."""
        ok, ceiling, floor = self.bounds_at(x, y)
        z = np.asarray(z, dtype=np.float64)
        return ok & (z <= ceiling) & (z >= floor)

    def column_of(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(j, i) of the model column containing each point (clipped to the grid)."""
        g = self.grid
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64),
                                   np.asarray(y, dtype=np.float64))
        j, i = _columns_of(g.xg, g.yg, g.xc.size, g.yc.size, np.ascontiguousarray(x).ravel(),
                           np.ascontiguousarray(y).ravel())
        return j.reshape(x.shape)[()], i.reshape(x.shape)[()]

    # ---------------------------------------------------------------- column masks
    def distance_to(self, mask: np.ndarray) -> np.ndarray:
        """Horizontal distance (m) from every column centre to the nearest centre in ``mask``."""
        g = self.grid
        dx, dy = np.diff(g.xc), np.diff(g.yc)
        if np.allclose(dx, dx[0], rtol=1e-6) and np.allclose(dy, dy[0], rtol=1e-6):
            return ndimage.distance_transform_edt(~mask, sampling=(dy[0], dx[0]))
        # non-uniform spacing: brute force over the (usually few) feature columns
        yy, xx = np.meshgrid(g.yc, g.xc, indexing="ij")
        fx, fy = xx[mask], yy[mask]
        d2 = (xx.ravel()[:, None] - fx[None, :]) ** 2 + (yy.ravel()[:, None] - fy[None, :]) ** 2
        return np.sqrt(d2.min(axis=1)).reshape(mask.shape)

    def sea(self, margin_m: float) -> np.ndarray:
        """(ny, nx) open-water columns farther than ``margin_m`` from the ice front: the open sea,
        where a vehicle counts as swept out of the cavity (none without an ice front)."""
        if not self.ice_front.any():
            return np.zeros_like(self.wet)
        return self.wet & ~self.ice & (self.distance_to(self.ice_front) > margin_m)

    def along_ice_front(self, count: int) -> np.ndarray:
        """(count, 2) local x, y (m) of ``count`` points spread evenly along the ice front:
        its column centres ordered along the front's principal axis, taken at the quantiles
        (k + ½)/count (moorings for acoustic sources, say).

        Raises:
            ValueError: the cavity has no ice front (no ice next to open water).
        """
        j, i = np.nonzero(self.ice_front)
        if j.size == 0:
            raise ValueError("the cavity has no ice front (no ice-covered column next to open "
                             "water) to place points along")
        points = np.column_stack([self.grid.xc[i], self.grid.yc[j]])
        centred = points - points.mean(axis=0)
        axis = np.linalg.svd(centred, full_matrices=False)[2][0]
        order = np.argsort(centred @ axis, kind="stable")
        picks = np.minimum(((np.arange(count) + 0.5) / count * j.size).astype(int), j.size - 1)
        return points[order[picks]]

    # ---------------------------------------------------------------- summaries
    def navigable_volume(self) -> float:
        """Volume of water in the cavity, m^3 (sum of hFacC · cell volume)."""
        g = self.grid
        return float(np.einsum("kji,k,ji->", g.hfac_c, g.drf, g.cell_area))
