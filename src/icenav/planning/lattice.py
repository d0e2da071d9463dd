"""The regular (x, y, z) lattice whose nodes are the discrete states of the guidance MDP.

The lattice is laid over the navigable domain's bounding box, not the model grid: its first node
is the south-west outer cell centre (``xc[0]``, ``yc[0]``) at the highest ceiling of the cavity,
and it extends by whole strides until it covers the last outer cell centre (so every navigable
point lies in a lattice cell; the last node may lie beyond the domain, where it is no state).
Levels go down from the highest ceiling to the deepest usable depth (the sea bed or the depth
rating, whichever is shallower). Positions are local metres, z negative downward; level index
0 is the top level, so a larger level index is deeper.

Every node is one of three kinds:

- ``STATE``: in navigable water (``Geometry.navigable``) and not deeper than the depth rating,
  outside every end region — a state to solve;
- ``END``: navigable, within the rating and inside an end region (``Region.contains``) — a
  terminal node worth the region's lump reward. A node inside several regions belongs to the
  first of them in the list given;
- ``OUTSIDE``: anything else (ice, rock, outside the domain, too deep, out at sea) — reaching it
  is failure.

Nodes are indexed (level, row, column) like the model arrays; the horizontal lattice column
``c = j * nx + i`` groups a node's vertical line, and states are numbered column by column,
top level first within a column.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import xarray as xr
from scipy.spatial import cKDTree

from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.geometry import Geometry
from icenav.ocean.regions import Region

#: A point closer to a lattice vertex than this fraction of the horizontal stride counts as on
#: the vertex (it takes the vertex's value whole); it absorbs floating-point round-off.
VERTEX_SNAP_FRACTION = 1e-9


class NodeKind(IntEnum):
    """What a lattice node is (stored as int8)."""

    OUTSIDE = 0
    STATE = 1
    END = 2


def inverse_distance_weights(distance: np.ndarray, snap: float) -> np.ndarray:
    """Weights ∝ 1/distance over the last axis, summing to 1 (paper eq. 6).

    A point within ``snap`` (m) of a vertex gives that vertex all the weight; vertices at
    infinite distance (excluded) get none.
    """
    distance = np.asarray(distance, dtype=np.float64)
    nearest = np.argmin(distance, axis=-1)
    on_vertex = np.take_along_axis(distance, nearest[..., None], axis=-1)[..., 0] <= snap
    safe = np.where(on_vertex[..., None], 1.0, distance)
    inverse = 1.0 / safe
    weights = inverse / inverse.sum(axis=-1, keepdims=True)
    one_hot = np.arange(distance.shape[-1]) == nearest[..., None]
    return np.where(on_vertex[..., None], one_hot.astype(np.float64), weights)


@dataclass(frozen=True)
class HorizontalCell:
    """Where points fall among the lattice's horizontal cells.

    Attributes:
        i, j: column and row of the cell's south-west vertex (0..nx-2, 0..ny-2).
        fx, fy: fractional position in the cell along x and y, 0..1.
        inside: whether the point lies within the lattice's horizontal extent.
    """

    i: np.ndarray
    j: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    inside: np.ndarray


class StateLocator:
    """The nearest of a set of states to each point, in Euclidean distance (m), exactly.

    When the states are nodes of one rectangular lattice (each of x, y and z on a uniform
    axis, as the MDP's states are), the lattice node nearest a point is each coordinate rounded
    to its own axis (the squared distance is a sum over axes); where that node is a state it is
    the answer, found by arithmetic. Only the other points (nearest to ice, rock, an end
    region, or off the lattice) and states on no lattice go to a k-d tree over the states.

    Attributes:
        positions: (n_states, 3) state positions (x, y, z), m.
    """

    def __init__(self, x, y, z):
        self.positions = np.column_stack([np.asarray(a, dtype=np.float64).ravel()
                                          for a in (x, y, z)])
        self._tree = cKDTree(self.positions)
        axes = [_uniform_axis(self.positions[:, d]) for d in range(3)]
        self._axes = None if any(a is None for a in axes) else axes
        if self._axes is not None:
            node = [np.rint((self.positions[:, d] - first) / stride).astype(np.int64)
                    for d, (first, stride, _) in enumerate(self._axes)]
            self._node_state = np.full(tuple(size for *_, size in self._axes), -1, np.int32)
            self._node_state[tuple(node)] = np.arange(self.positions.shape[0])

    def query(self, x, y, z) -> tuple[np.ndarray, np.ndarray]:
        """(state index (n,) int64, distance (n,) m) of the state nearest each point."""
        points = np.column_stack([np.asarray(a, dtype=np.float64).ravel()
                                  for a in np.broadcast_arrays(x, y, z)])
        index = np.full(points.shape[0], -1, dtype=np.int64)
        if self._axes is not None:
            node, inside = [], np.isfinite(points).all(axis=1)
            for d, (first, stride, size) in enumerate(self._axes):
                k = np.rint(np.nan_to_num((points[:, d] - first) / stride, nan=-1.0))
                inside &= (k >= 0) & (k < size)
                node.append(np.clip(k, 0, size - 1).astype(np.int64))
            index = np.where(inside, self._node_state[tuple(node)], -1).astype(np.int64)
        missing = index < 0
        if missing.any():
            index[missing] = self._tree.query(points[missing])[1]
        distance = np.linalg.norm(points - self.positions[index], axis=1)
        return index, distance


def _uniform_axis(values: np.ndarray) -> tuple[float, float, int] | None:
    """(first, stride, nodes) of the uniform axis that holds every value, or None."""
    levels = np.unique(values)
    if levels.size == 1:
        return float(levels[0]), 1.0, 1
    stride = float(np.min(np.diff(levels)))
    steps = (levels - levels[0]) / stride
    if not np.allclose(steps, np.rint(steps), rtol=0.0, atol=1e-6):
        return None
    return float(levels[0]), stride, int(np.rint(steps[-1])) + 1


def _bracket_uniform(nodes: np.ndarray, values: np.ndarray):
    stride = nodes[1] - nodes[0]
    position = (values - nodes[0]) / stride
    index = np.clip(np.floor(np.nan_to_num(position, nan=-1.0)), 0, nodes.size - 2).astype(np.int64)
    fraction = np.clip(position - index, 0.0, 1.0)
    inside = (values >= nodes[0]) & (values <= nodes[-1])
    return index, fraction, inside


def lattice_axes(geometry: Geometry, stride_xy_m: float, stride_z_m: float,
                 depth_rating_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The node coordinates (x, y, z) of the lattice over ``geometry`` (module docstring): x
    and y from the south-west outer cell centre by whole strides until they cover the last
    one, z down from the highest ceiling to the deepest usable depth; local metres.

    Raises:
        ValueError: a non-positive stride or depth rating, or no water above the rating.
    """
    if not (stride_xy_m > 0 and stride_z_m > 0):
        raise ValueError(f"Lattice strides must be positive, got stride_xy_m={stride_xy_m}, "
                         f"stride_z_m={stride_z_m}")
    if not depth_rating_m > 0:
        raise ValueError(f"depth_rating_m must be positive, got {depth_rating_m}")
    g = geometry.grid

    def axis(first: float, last: float) -> np.ndarray:
        n = int(np.ceil((last - first) / stride_xy_m - 1e-9)) + 1
        return first + stride_xy_m * np.arange(max(n, 2))

    wet = geometry.wet
    z_top = float(geometry.ceiling[wet].max())
    z_bottom = max(float(geometry.floor[wet].min()), -float(depth_rating_m))
    if z_bottom > z_top:
        raise ValueError(f"Lattice: no navigable water above the depth rating "
                         f"({depth_rating_m} m); the highest ceiling is at {z_top} m")
    nz = int(np.floor((z_top - z_bottom) / stride_z_m + 1e-9)) + 1
    return axis(g.xc[0], g.xc[-1]), axis(g.yc[0], g.yc[-1]), z_top - stride_z_m * np.arange(nz)


def count_nodes(geometry: Geometry, stride_xy_m: float, stride_z_m: float,
                depth_rating_m: float, sea_margin_m: float | None = None) -> tuple[int, int]:
    """(nodes of the lattice box, navigable nodes within the depth rating and off the open
    sea) of the lattice ``Lattice.build`` lays with these arguments, counted column by column
    without building it (the memory of one horizontal layer). The navigable nodes are its
    states and its end-region nodes.

    Raises:
        ValueError: as :func:`lattice_axes`.
    """
    x, y, z = lattice_axes(geometry, stride_xy_m, stride_z_m, depth_rating_m)
    yy, xx = np.meshgrid(y, x, indexing="ij")
    ok, ceiling, floor = geometry.bounds_at(xx, yy)
    if sea_margin_m is not None:
        ok &= ~geometry.sea(sea_margin_m)[geometry.column_of(xx, yy)]
    lower = np.maximum(floor, -float(depth_rating_m))
    depth = -z  # increasing: level k is navigable where ceiling >= z_k >= lower
    levels = (np.searchsorted(depth, -lower, side="right")
              - np.searchsorted(depth, -ceiling, side="left"))
    return int(x.size * y.size * z.size), int(np.clip(levels, 0, None)[ok].sum())


def _two_digits(value: float, up: bool) -> float:
    """``value`` > 0 to two significant digits, rounded up or to the nearest."""
    unit = 10.0 ** (math.floor(math.log10(value)) - 1)
    return float((math.ceil(value / unit - 1e-9) if up else round(value / unit)) * unit)


def fit_planner(planner: PlannerConfig, vehicle: VehicleConfig, geometry: Geometry
                ) -> tuple[PlannerConfig, str]:
    """``planner`` with a ``"grid"`` horizontal stride fitted to ``geometry`` (a given stride is
    kept), and how the stride was chosen, for the log.

    The fitted stride is half the median width of the model's water columns (the narrower of
    each column's two sides, local metres), to two significant digits; where that lattice would
    hold more than ``planner.max_grid_states`` navigable nodes, the finest two-digit stride that
    holds no more. It depends on the grid and the mission only, never on the machine.

    Raises:
        ValueError: as :func:`lattice_axes`.
    """
    if planner.stride_xy_m != "grid":
        return planner, f"lattice stride {planner.stride_xy_m:g} m (planner.stride_xy_m)"
    g = geometry.grid
    j, i = np.nonzero(geometry.wet)
    cell = float(np.median(np.minimum(g.cell_dx[i], g.cell_dy[j])))
    budget = planner.max_grid_states
    finest = _two_digits(cell / 2, up=False)
    text = f"fitted to the grid: half the median {cell:.4g} m water-column width"
    span = float(geometry.ceiling[geometry.wet].max()) - max(
        float(geometry.floor[geometry.wet].min()), -vehicle.depth_rating_m)
    if span / planner.stride_z_m >= budget:  # no horizontal stride helps: the estimate says so
        return (planner.model_copy(update={"stride_xy_m": finest}),
                f"lattice stride {finest:g} m {text} (planner.stride_z_m alone gives more "
                f"than {budget} levels)")

    def fits(stride: float) -> bool:
        return count_nodes(geometry, stride, planner.stride_z_m, vehicle.depth_rating_m,
                           planner.sea_margin_km * 1000.0)[1] <= budget

    # nodes ~ volume / stride^2: start the search near the stride that fits the budget, so a
    # fine grid over a large domain never counts a lattice far beyond the budget
    area = np.outer(g.cell_dy, g.cell_dx)
    volume = float((area * np.minimum(geometry.thickness, vehicle.depth_rating_m)).sum())
    fine = max(finest, _two_digits(math.sqrt(volume / planner.stride_z_m / budget) / 2, up=False))
    if fits(fine):
        if fine == finest:
            return (planner.model_copy(update={"stride_xy_m": finest}),
                    f"lattice stride {finest:g} m {text}")
        fine, coarse = finest, fine
    else:
        coarse = _two_digits(fine * 1.5, up=True)
        while not fits(coarse):
            fine, coarse = coarse, _two_digits(coarse * 1.5, up=True)
    while True:  # bisect between a stride too fine for the budget and one that fits it
        middle = _two_digits(math.sqrt(fine * coarse), up=True)
        if not fine < middle < coarse:
            break
        if fits(middle):
            coarse = middle
        else:
            fine = middle
    if fine == finest and fits(finest):  # the first guess was too coarse after all
        return (planner.model_copy(update={"stride_xy_m": finest}),
                f"lattice stride {finest:g} m {text}")
    return (planner.model_copy(update={"stride_xy_m": coarse}),
            f"lattice stride {coarse:g} m {text} ({finest:g} m), coarsened to hold at most "
            f"{budget} states (planner.max_grid_states)")


@dataclass(frozen=True, eq=False)
class Lattice:
    """The MDP's lattice: node coordinates, node kinds and end regions.

    Attributes:
        x: (nx,) node x, m, increasing with stride ``stride_xy``.
        y: (ny,) node y, m, increasing with stride ``stride_xy``.
        z: (nz,) level z, m, decreasing (level 0 on top) with stride ``stride_z_m``.
        kind: (nz, ny, nx) int8 :class:`NodeKind` of every node.
        region: (nz, ny, nx) int16 end-region index of ``END`` nodes, −1 elsewhere.
        region_names: name of each end region.
        region_rewards: (n_regions,) lump reward of each end region (reward units).
        region_descriptions: how each end region was chosen, for the record.
        stride_z_m: vertical stride, m (kept apart from ``z`` for lattices of one level).
        depth_rating_m: the vehicle's depth rating used for the kinds, m (positive).
        state_index: (nz, ny, nx) int32 state number of ``STATE`` nodes, −1 elsewhere.
        state_column: (n_states,) int64 lattice column ``j * nx + i`` of each state.
        state_level: (n_states,) int64 level index of each state.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    kind: np.ndarray
    region: np.ndarray
    region_names: tuple[str, ...]
    region_rewards: np.ndarray
    region_descriptions: tuple[str, ...]
    stride_z_m: float
    depth_rating_m: float
    state_index: np.ndarray = field(init=False, repr=False)
    state_column: np.ndarray = field(init=False, repr=False)
    state_level: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        x, y, z = (np.asarray(a, dtype=np.float64) for a in (self.x, self.y, self.z))
        kind = np.asarray(self.kind, dtype=np.int8)
        region = np.asarray(self.region, dtype=np.int16)
        rewards = np.asarray(self.region_rewards, dtype=np.float64).reshape(-1)
        if x.size < 2 or y.size < 2 or z.size < 1:
            raise ValueError(f"Lattice: need at least 2 x 2 columns and 1 level, got "
                             f"{x.size} x {y.size} x {z.size}")
        for name, nodes, sign in (("x", x, 1), ("y", y, 1), ("z", z, -1)):
            steps = np.diff(nodes) * sign
            if nodes.size > 1 and not (np.all(steps > 0)
                                       and np.allclose(steps, steps[0], rtol=1e-9)):
                order = "increasing" if sign > 0 else "decreasing"
                raise ValueError(f"Lattice: {name} must be uniformly spaced and {order}")
        if not self.stride_z_m > 0 or (z.size > 1 and abs(z[0] - z[1] - self.stride_z_m)
                                       > 1e-9 * self.stride_z_m):
            raise ValueError(f"Lattice: stride_z_m={self.stride_z_m} must be positive and match "
                             "the spacing of z")
        if abs((x[1] - x[0]) - (y[1] - y[0])) > 1e-9 * (x[1] - x[0]):
            raise ValueError(f"Lattice: x and y strides differ ({x[1] - x[0]} vs {y[1] - y[0]})")
        shape = (z.size, y.size, x.size)
        if kind.shape != shape or region.shape != shape:
            raise ValueError(f"Lattice: kind and region must have shape {shape}, got "
                             f"{kind.shape} and {region.shape}")
        if not np.isin(kind, [k.value for k in NodeKind]).all():
            raise ValueError("Lattice: kind holds values other than NodeKind 0, 1, 2")
        n_regions = len(self.region_names)
        if rewards.size != n_regions or len(self.region_descriptions) != n_regions:
            raise ValueError("Lattice: region_names, region_rewards and region_descriptions "
                             "must have one entry per end region")
        is_end = kind == NodeKind.END
        if np.any(region[is_end] < 0) or np.any(region[is_end] >= n_regions) or np.any(
                region[~is_end] != -1):
            raise ValueError("Lattice: region must hold a valid region index at END nodes "
                             "and -1 elsewhere")
        # states column by column, top level first: order (j, i, k)
        jj, ii, kk = np.nonzero(kind.transpose(1, 2, 0) == NodeKind.STATE)
        state_index = np.full(shape, -1, dtype=np.int32)
        state_index[kk, jj, ii] = np.arange(kk.size, dtype=np.int32)
        for name, value in (("x", x), ("y", y), ("z", z), ("kind", kind), ("region", region),
                            ("region_rewards", rewards), ("state_index", state_index),
                            ("state_column", (jj * x.size + ii).astype(np.int64)),
                            ("state_level", kk.astype(np.int64))):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "region_names", tuple(self.region_names))
        object.__setattr__(self, "region_descriptions", tuple(self.region_descriptions))
        object.__setattr__(self, "depth_rating_m", float(self.depth_rating_m))
        object.__setattr__(self, "stride_z_m", float(self.stride_z_m))

    # ---------------------------------------------------------------- construction
    @classmethod
    def for_planner(cls, geometry: Geometry, regions: Sequence[Region], planner: PlannerConfig,
                    vehicle: VehicleConfig) -> Lattice:
        """The lattice of a planning problem: ``build`` with the planner's strides (a ``"grid"``
        stride fitted to ``geometry``: :func:`fit_planner`) and sea margin and the vehicle's
        depth rating."""
        planner, _ = fit_planner(planner, vehicle, geometry)
        return cls.build(geometry, regions, planner.stride_xy_m, planner.stride_z_m,
                         vehicle.depth_rating_m, sea_margin_m=planner.sea_margin_km * 1000.0)

    @classmethod
    def build(cls, geometry: Geometry, regions: Sequence[Region], stride_xy_m: float,
              stride_z_m: float, depth_rating_m: float,
              sea_margin_m: float | None = None) -> Lattice:
        """Lay the lattice over ``geometry``'s navigable domain and classify its nodes.

        Args:
            geometry: the cavity's navigable water.
            regions: end regions; nodes inside one are terminal with its reward.
            stride_xy_m, stride_z_m: horizontal and vertical spacing, m (PlannerConfig).
            depth_rating_m: nodes deeper than ``-depth_rating_m`` are not states (VehicleConfig).
            sea_margin_m: nodes over the open sea (``Geometry.sea``: open water farther than
                this from the ice front, PlannerConfig.sea_margin_km) are failure nodes, as a
                vehicle swept out there is lost; ``None`` keeps the open water as states.

        Raises:
            ValueError: a non-positive stride, no state at all, or an end region that holds no
                lattice node (it is finer than the stride or lies outside navigable water).
        """
        x, y, z = lattice_axes(geometry, stride_xy_m, stride_z_m, depth_rating_m)
        return cls.on_axes(geometry, regions, x, y, z, stride_z_m, depth_rating_m,
                           sea_margin_m=sea_margin_m)

    @classmethod
    def on_axes(cls, geometry: Geometry, regions: Sequence[Region], x: np.ndarray,
                y: np.ndarray, z: np.ndarray, stride_z_m: float, depth_rating_m: float,
                sea_margin_m: float | None = None) -> Lattice:
        """The lattice of nodes (x, y, z) (uniform axes, local m; z decreasing) over
        ``geometry``, its nodes classified as ``build`` does (which lays the axes)."""
        regions = list(regions)
        for r in regions:
            if not isinstance(r, Region):
                raise TypeError(f"end regions must be icenav.ocean.regions.Region, got {type(r)}")
        stride_xy_m = float(x[1] - x[0])
        zz, yy, xx = np.meshgrid(z, y, x, indexing="ij")
        usable = geometry.navigable(xx, yy, zz) & (zz >= -depth_rating_m)
        if sea_margin_m is not None:
            usable &= ~geometry.sea(sea_margin_m)[geometry.column_of(xx, yy)]
        region = np.full(usable.shape, -1, dtype=np.int16)
        for index, r in enumerate(regions):
            inside = usable & (region < 0) & r.contains(geometry, xx, yy, zz)
            if not inside.any():
                raise ValueError(
                    f"end region {r.name!r} holds no lattice node at stride {stride_xy_m:g} x "
                    f"{stride_z_m:g} m (or all its nodes belong to an earlier region): enlarge "
                    "it or refine the lattice (PlannerConfig.stride_xy_m / stride_z_m)")
            region[inside] = index
        kind = np.where(region >= 0, NodeKind.END,
                        np.where(usable, NodeKind.STATE, NodeKind.OUTSIDE)).astype(np.int8)
        if not (kind == NodeKind.STATE).any():
            raise ValueError("Lattice: no lattice node is a state (navigable, within the depth "
                             "rating and outside the end regions)")
        return cls(x=x, y=y, z=z, kind=kind, region=region,
                   region_names=tuple(r.name for r in regions),
                   region_rewards=np.array([r.reward for r in regions], dtype=np.float64),
                   region_descriptions=tuple(r.description for r in regions),
                   stride_z_m=stride_z_m, depth_rating_m=depth_rating_m)

    # ---------------------------------------------------------------- sizes
    @property
    def shape(self) -> tuple[int, int, int]:
        """(nz, ny, nx) nodes."""
        return self.kind.shape  # type: ignore[return-value]

    @property
    def n_states(self) -> int:
        return int(self.state_column.size)

    @property
    def n_levels(self) -> int:
        return int(self.z.size)

    @property
    def n_columns(self) -> int:
        return int(self.x.size * self.y.size)

    @property
    def stride_xy(self) -> float:
        return float(self.x[1] - self.x[0])

    # ---------------------------------------------------------------- states and nodes
    def state_positions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, y, z) of every state, m."""
        nx = self.x.size
        return (self.x[self.state_column % nx], self.y[self.state_column // nx],
                self.z[self.state_level])

    def column_kinds(self) -> np.ndarray:
        """(n_columns, n_levels) node kinds, indexed [column, level]."""
        return self.kind.transpose(1, 2, 0).reshape(self.n_columns, self.n_levels)

    def column_states(self) -> np.ndarray:
        """(n_columns, n_levels) int32 state index of every node, −1 where it is no state,
        indexed [column, level]."""
        return self.level_states().T

    def level_states(self) -> np.ndarray:
        """(n_levels, n_columns) int32 state index of every node, −1 where it is no state,
        indexed [level, column] (C-contiguous)."""
        return self.state_index.reshape(self.n_levels, self.n_columns)

    def terminal_values(self, failure_penalty: float) -> np.ndarray:
        """(n_columns, n_levels) value of every node that is not a state: the failure penalty
        at ``OUTSIDE`` nodes, the region's reward at ``END`` nodes; NaN at states."""
        kinds = self.column_kinds()
        regions = self.region.transpose(1, 2, 0).reshape(self.n_columns, self.n_levels)
        values = np.full(kinds.shape, float(failure_penalty))
        end = kinds == NodeKind.END
        values[end] = self.region_rewards[regions[end]]
        values[kinds == NodeKind.STATE] = np.nan
        return values

    def locate(self, x, y) -> HorizontalCell:
        """The horizontal lattice cell around each (x, y) (local metres).

        A point on a cell face belongs to the cell east / north of it (except at the last node).
        """
        i, fx, inside_x = _bracket_uniform(self.x, np.asarray(x, dtype=np.float64))
        j, fy, inside_y = _bracket_uniform(self.y, np.asarray(y, dtype=np.float64))
        return HorizontalCell(i=i, j=j, fx=fx, fy=fy, inside=inside_x & inside_y)

    def horizontal_weights(self, cell: HorizontalCell) -> tuple[np.ndarray, np.ndarray]:
        """Lattice columns (…, 4) of each cell's vertices and their inverse-distance weights.

        Vertex order: (i, j), (i+1, j), (i, j+1), (i+1, j+1).
        """
        s = self.stride_xy
        di = np.array([0, 1, 0, 1])
        dj = np.array([0, 0, 1, 1])
        dx = (cell.fx[..., None] - di) * s
        dy = (cell.fy[..., None] - dj) * s
        weights = inverse_distance_weights(np.hypot(dx, dy), VERTEX_SNAP_FRACTION * s)
        columns = (cell.j[..., None] + dj) * self.x.size + cell.i[..., None] + di
        return columns, weights

    def describe(self) -> dict:
        """JSON-ready summary."""
        kinds = self.kind
        return {
            "nodes": [int(n) for n in self.shape],
            "stride_xy_m": self.stride_xy,
            "stride_z_m": self.stride_z_m,
            "x_range_m": [float(self.x[0]), float(self.x[-1])],
            "y_range_m": [float(self.y[0]), float(self.y[-1])],
            "z_range_m": [float(self.z[0]), float(self.z[-1])],
            "states": self.n_states,
            "end_nodes": int((kinds == NodeKind.END).sum()),
            "outside_nodes": int((kinds == NodeKind.OUTSIDE).sum()),
            "end_regions": [
                {"name": n, "reward": float(r), "nodes": int((self.region == k).sum()),
                 "description": d}
                for k, (n, r, d) in enumerate(zip(self.region_names, self.region_rewards,
                                                  self.region_descriptions, strict=True))],
        }

    # ---------------------------------------------------------------- persistence
    def to_dataset(self) -> xr.Dataset:
        """The lattice as an xarray Dataset (dims ``lattice_z, lattice_y, lattice_x``)."""
        dims = ("lattice_z", "lattice_y", "lattice_x")
        return xr.Dataset(
            {
                "node_kind": (dims, self.kind, {
                    "description": "0 outside (failure), 1 state, 2 end region"}),
                "node_region": (dims, self.region, {"description": "end-region index or -1"}),
                "region_reward": (("region",), self.region_rewards, {"units": "reward"}),
                "region_name": (("region",), np.array(self.region_names, dtype=object)),
                "region_description": (("region",),
                                       np.array(self.region_descriptions, dtype=object)),
            },
            coords={
                "lattice_x": ("lattice_x", self.x, {"units": "m"}),
                "lattice_y": ("lattice_y", self.y, {"units": "m"}),
                "lattice_z": ("lattice_z", self.z, {"units": "m", "positive": "up"}),
            },
            attrs={"depth_rating_m": self.depth_rating_m, "stride_z_m": self.stride_z_m},
        )

    @classmethod
    def from_dataset(cls, ds: xr.Dataset) -> Lattice:
        """Rebuild a lattice written by :meth:`to_dataset`."""
        return cls(
            x=ds["lattice_x"].values, y=ds["lattice_y"].values, z=ds["lattice_z"].values,
            kind=ds["node_kind"].values, region=ds["node_region"].values,
            region_names=tuple(str(s) for s in ds["region_name"].values),
            region_rewards=ds["region_reward"].values,
            region_descriptions=tuple(str(s) for s in ds["region_description"].values),
            stride_z_m=float(ds.attrs["stride_z_m"]),
            depth_rating_m=float(ds.attrs["depth_rating_m"]),
        )
