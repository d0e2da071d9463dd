"""End regions (landing targets), the automatic grounding zone, and where a vehicle may start.

A region is a set of navigable points: a horizontal mask on the model's water columns (a box, a
distance from the grounding line, ...) combined with an optional depth range. Positions are
local metres, z negative downward. :func:`build_region` is the one place that turns a mission's
``[[end_regions]]`` entry (``EndRegionConfig``, in the dataset's coordinates) into a
:class:`Region`, the default grounding zone included.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from matplotlib.path import Path as PolygonPath

from icenav.config import EndRegionConfig, Mission, PlannerConfig
from icenav.ocean.geometry import Geometry

#: Points per edge where a curvilinear grid's box or polygon is mapped into the index frame.
CURVILINEAR_EDGE_POINTS = 32


@dataclass(frozen=True)
class Region:
    """A named end region with its lump reward.

    Attributes:
        name: label used in outputs.
        reward: lump reward for reaching it (reward units).
        box: (xmin, xmax, ymin, ymax) in local metres, or ``None`` for no box limit.
        polygon: ((x, y), ...) vertices of a simple polygon in local metres (closed
            implicitly; at least 3), or ``None`` for no polygon limit.
        zmin, zmax: depth range, m (negative downward); ``-inf``/``+inf`` for none.
        column_distance_m: when given, a (ny, nx) array of each water column's horizontal
            distance to a feature (m) and ``max_distance_m`` its limit; points inherit the
            distance of their nearest column centre.
        description: how the region was chosen, for the record.
    """

    name: str
    reward: float
    box: tuple[float, float, float, float] | None = None
    polygon: tuple[tuple[float, float], ...] | None = None
    zmin: float = -np.inf
    zmax: float = np.inf
    column_distance_m: np.ndarray | None = field(default=None, repr=False)
    max_distance_m: float = np.inf
    description: str = ""

    def contains(self, geometry: Geometry, x, y, z) -> np.ndarray:
        """Whether points (x, y, z) are navigable and inside this region."""
        return geometry.navigable(x, y, z) & self.holds(geometry, x, y, z)

    def holds(self, geometry: Geometry, x, y, z) -> np.ndarray:
        """Whether points (x, y, z) lie inside this region's extent, navigable or not (for
        points already known to be navigable: ``contains`` without its navigability test)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        inside = (z >= self.zmin) & (z <= self.zmax)
        if self.box is not None:
            xmin, xmax, ymin, ymax = self.box
            inside &= (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax)
        if self.polygon is not None:
            px, py = np.broadcast_arrays(x, y)
            points = np.column_stack([px.ravel(), py.ravel()])
            inside &= PolygonPath(self.polygon).contains_points(points).reshape(px.shape)
        if self.column_distance_m is not None:
            j, i = geometry.column_of(x, y)
            inside &= self.column_distance_m[j, i] <= self.max_distance_m
        return inside

    def bounds(self, geometry: Geometry) -> tuple[float, float, float, float, float, float]:
        """(xmin, xmax, ymin, ymax, zmin, zmax): a box (local m, z negative down; ±inf where
        unlimited, empty when the region holds nothing) holding every point the region holds
        (``holds``): the compiled pre-test of the simulator's step, which leaves the exact
        test to ``holds``."""
        xmin, ymin, xmax, ymax = -np.inf, -np.inf, np.inf, np.inf
        limits = []
        if self.box is not None:
            limits.append(self.box)
        if self.polygon is not None:
            px, py = np.asarray(self.polygon, dtype=np.float64).T
            limits.append((px.min(), px.max(), py.min(), py.max()))
        if self.column_distance_m is not None:
            jj, ii = np.nonzero(self.column_distance_m <= self.max_distance_m)
            if jj.size == 0:
                return (np.inf, -np.inf, np.inf, -np.inf, np.inf, -np.inf)
            grid = geometry.grid
            faces_x, faces_y = np.append(grid.xg, grid.x_east), np.append(grid.yg, grid.y_north)
            # a point beyond the grid's edge takes the edge column's distance (``column_of``)
            limits.append((faces_x[ii.min()] if ii.min() > 0 else -np.inf,
                           faces_x[ii.max() + 1] if ii.max() < grid.xc.size - 1 else np.inf,
                           faces_y[jj.min()] if jj.min() > 0 else -np.inf,
                           faces_y[jj.max() + 1] if jj.max() < grid.yc.size - 1 else np.inf))
        for lo_x, hi_x, lo_y, hi_y in limits:
            xmin, xmax = max(xmin, float(lo_x)), min(xmax, float(hi_x))
            ymin, ymax = max(ymin, float(lo_y)), min(ymax, float(hi_y))
        return (xmin, xmax, ymin, ymax, float(self.zmin), float(self.zmax))

    def extent_record(self) -> dict:
        """JSON-ready record of which points the region holds (everything but its reward):
        what a lattice over it depends on."""
        record = {k: v for k, v in self.describe().items() if k not in ("reward", "description")}
        if self.column_distance_m is not None:
            record["column_distance_sha256"] = hashlib.sha256(
                np.ascontiguousarray(self.column_distance_m, dtype=np.float64)).hexdigest()
        return record

    def describe(self) -> dict:
        """JSON-ready description of the region."""
        return {
            "name": self.name,
            "reward": self.reward,
            "box_local_m": list(self.box) if self.box is not None else None,
            "polygon_local_m": ([list(v) for v in self.polygon] if self.polygon is not None
                                else None),
            "zmin": None if np.isinf(self.zmin) else self.zmin,
            "zmax": None if np.isinf(self.zmax) else self.zmax,
            "max_distance_m": None if np.isinf(self.max_distance_m) else self.max_distance_m,
            "description": self.description,
        }


def open_water(geometry: Geometry, reward: float) -> Region:
    """Navigable water in the columns not under the ice (where a vehicle can surface): the
    default recovery region of an egress.

    Raises:
        ValueError: the geometry has no open water.
    """
    mask = geometry.wet & ~geometry.ice
    if not mask.any():
        raise ValueError("this geometry has no open water (every water column is under the "
                         "ice) for a vehicle to surface in: give the recovery region "
                         "(full_mission.recovery)")
    return Region(name="open_water", reward=reward, column_distance_m=geometry.distance_to(mask),
                  max_distance_m=0.0,
                  description=f"open water: the {int(mask.sum())} water columns not under "
                              "the ice")


def grounding_zone(geometry: Geometry, distance_km: float, reward: float) -> Region:
    """Navigable water within ``distance_km`` of the grounding line.

    The grounding line is ``Geometry.grounding_line`` (one rule, see
    :func:`icenav.ocean.geometry.grounding_line_columns`): the ice-covered columns next to a dry
    column whose ice draft lies in the deepest quarter of the drafts along the walls and whose
    water column has thinned out (at most a quarter of the thickest under ice, or within one
    level of the thinnest of those deep wall columns). Where no water column thins out (a
    cavity closed by vertical walls) the deep wall columns with the thinnest water column play
    its role; the region's description says which.

    Raises:
        ValueError: no ice-covered water column meets rock in this geometry.
    """
    feature = geometry.grounding_line
    if not feature.any():
        raise ValueError(
            "cannot place a grounding zone automatically: no ice-covered water column meets "
            "rock in this geometry; give the end region explicitly (--target)"
        )
    n = int(feature.sum())
    drafts = -geometry.ceiling[feature]
    if geometry.grounding_line_thins:
        how = (f"grounding zone: navigable water within {distance_km:g} km of the grounding line "
               f"({n} columns where the ice-covered water column thins out under the deepest "
               f"ice, draft {drafts.min():.0f}-{drafts.max():.0f} m)")
    else:
        how = (f"no sloping grounding line in this geometry: using the ice-covered wall segment "
               f"with the deepest draft ({drafts.max():.0f} m, {n} columns with the thinnest "
               f"water column) and navigable water within {distance_km:g} km of it")
    distance = geometry.distance_to(feature)
    return Region(
        name="grounding_zone", reward=reward, column_distance_m=distance,
        max_distance_m=distance_km * 1000.0, description=how,
    )


def build_region(geometry: Geometry, spec: EndRegionConfig, planner: PlannerConfig) -> Region:
    """The end region ``spec`` in local metres (see ``EndRegionConfig``): a box or polygon in the
    dataset's coordinates, optionally limited to the grounding zone and a depth range; a spec
    with neither box nor polygon is the grounding zone within ``planner.grounding_zone_km``.
    The reward defaults to ``planner.end_reward``.

    On a curvilinear grid a box or polygon (degrees) is not a box in the index frame: it becomes
    the polygon through its edges (straight in longitude/latitude), sampled at
    ``CURVILINEAR_EDGE_POINTS`` points each and mapped into the frame.

    Raises:
        ValueError: a grounding zone cannot be placed in this geometry, or a curvilinear grid's
            region gives both a box and a polygon.
    """
    g = geometry.grid
    reward = planner.end_reward if spec.reward is None else spec.reward
    km = spec.grounding_zone_km
    if km is None and spec.box is None and spec.polygon is None:
        km = planner.grounding_zone_km
    words = []
    box = polygon = None
    if g.curvilinear is not None and spec.box is not None and spec.polygon is not None:
        raise ValueError(f"end region {spec.name!r}: on a curvilinear grid give a box or a "
                         "polygon, not both")
    if spec.box is not None and g.curvilinear is None:
        (x0, x1), (y0, y1) = g.to_local(spec.box[:2], spec.box[2:])
        box = (float(x0), float(x1), float(y0), float(y1))
    if spec.box is not None:
        words.append(f"box {list(spec.box)}")
    if spec.polygon is not None:
        words.append(f"polygon of {len(spec.polygon)} vertices")
    vertices = spec.polygon
    if g.curvilinear is not None and spec.box is not None:
        x0, x1, y0, y1 = spec.box
        vertices = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
    if vertices is not None:
        vx, vy = (np.asarray(v, dtype=np.float64) for v in zip(*vertices, strict=True))
        if g.curvilinear is not None:
            vx, vy = _edges_sampled(vx, vy, CURVILINEAR_EDGE_POINTS)
        px, py = g.to_local(vx, vy)
        polygon = tuple((float(a), float(b)) for a, b in zip(px, py, strict=True))
    if words:
        words[-1] += " (dataset coordinates)"
    zmin = -np.inf if spec.zmin_m is None else spec.zmin_m
    zmax = np.inf if spec.zmax_m is None else spec.zmax_m
    if spec.zmin_m is not None or spec.zmax_m is not None:
        words.append(f"z {zmin:g}..{zmax:g} m")
    region = Region(name=spec.name, reward=reward, box=box, polygon=polygon, zmin=zmin, zmax=zmax)
    if km is not None:
        zone = grounding_zone(geometry, km, reward)
        words.insert(0, zone.description)
        region = dataclasses.replace(region, column_distance_m=zone.column_distance_m,
                                     max_distance_m=zone.max_distance_m)
    return dataclasses.replace(region, description="; ".join(words) + f"; reward {reward:g}")


def _edges_sampled(x: np.ndarray, y: np.ndarray, per_edge: int) -> tuple[np.ndarray, np.ndarray]:
    """The closed polygon through vertices (x, y), each edge sampled at ``per_edge`` points
    (its start included, its end not)."""
    fraction = np.arange(per_edge) / per_edge
    x_next, y_next = np.roll(x, -1), np.roll(y, -1)
    return ((x[:, None] + fraction * (x_next - x)[:, None]).ravel(),
            (y[:, None] + fraction * (y_next - y)[:, None]).ravel())


def default_regions(geometry: Geometry, planner: PlannerConfig) -> list[Region]:
    """The end regions of a mission that names none: ``Mission().end_regions`` (the grounding
    zone) built by :func:`build_region`."""
    return [build_region(geometry, spec, planner) for spec in Mission().end_regions]


#: Points per axis laid over a box or polygon's extent when looking for its water.
REGION_SAMPLES = 17


def region_water(geometry: Geometry, region: Region) -> tuple[float, float] | None:
    """(shallowest, deepest) z (m) of the region's navigable water, sampled at cell centres
    and faces (and ``REGION_SAMPLES`` points per axis across a box or polygon) on every level
    centre and face; None when it holds none."""
    g = geometry.grid
    xs, ys = [g.xc, g.xg[1:]], [g.yc, g.yg[1:]]
    corners = np.array(region.polygon) if region.polygon is not None else (
        np.array(region.box).reshape(2, 2).T if region.box is not None else None)
    if corners is not None:
        xs.append(np.linspace(corners[:, 0].min(), corners[:, 0].max(), REGION_SAMPLES))
        ys.append(np.linspace(corners[:, 1].min(), corners[:, 1].max(), REGION_SAMPLES))
    xs, ys = np.unique(np.concatenate(xs)), np.unique(np.concatenate(ys))
    zs = np.sort(np.concatenate([g.zc, g.zf]))[::-1]
    zz, yy, xx = np.meshgrid(zs, ys, xs, indexing="ij")
    inside = region.contains(geometry, xx, yy, zz)
    if not inside.any():
        return None
    return float(zz[inside].max()), float(zz[inside].min())


def start_problem(geometry: Geometry, regions: Sequence[Region], x: float, y: float,
                  z: float) -> str | None:
    """Why a vehicle cannot start at (x, y, z) (local m, z negative down), or None when it can:
    the point must lie in navigable water and outside every end region. This is the one check
    of a start position (the mission's ``start.position`` and ``simulate``'s ``start_xyz``)."""
    ok, ceiling, floor = (np.asarray(v).item() for v in geometry.bounds_at(x, y))
    if not bool(ok):
        return ("not in navigable water: that column is rock, land or within half a cell of "
                "the model's edge")
    if not floor <= z <= ceiling:
        what = "above the ice base / sea surface" if z > ceiling else "below the sea bed"
        return f"z is {what}: the water column there spans z = {floor:.1f} .. {ceiling:.1f} m"
    inside = [r.name for r in regions if bool(r.contains(geometry, x, y, z))]
    if inside:
        return f"lies inside the end region {inside[0]!r}"
    return None
