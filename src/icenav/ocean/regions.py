"""End regions (landing targets) and the automatic grounding zone.

A region is a set of navigable points: a horizontal mask on the model's water columns (a box, a
distance from the grounding line, ...) combined with an optional depth range. Positions are
local metres, z negative downward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from matplotlib.path import Path as PolygonPath

from icenav.ocean.geometry import Geometry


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
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        z = np.asarray(z, dtype=np.float64)
        inside = geometry.navigable(x, y, z) & (z >= self.zmin) & (z <= self.zmax)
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


def grounding_zone(geometry: Geometry, distance_km: float, reward: float) -> Region:
    """Navigable water within ``distance_km`` of the grounding line.

    Where the geometry has no sloping grounding line (no ice-covered column thins out against
    rock), the ice-covered wall segment with the deepest draft plays its role; the region's
    description says which was used.
    """
    if geometry.grounding_line.any():
        feature = geometry.grounding_line
        how = (f"grounding zone: navigable water within {distance_km:g} km of the grounding line "
               f"({int(feature.sum())} columns where the ice-covered water column thins out)")
    elif geometry.ice_wall.any():
        draft = np.where(geometry.ice_wall, geometry.ceiling, np.inf)
        deepest = draft.min()
        # the wall segment: wall columns whose draft is within one level of the deepest
        tolerance = float(geometry.grid.drf.max())
        feature = geometry.ice_wall & (draft <= deepest + tolerance)
        how = (f"no sloping grounding line in this geometry: using the ice-covered wall segment "
               f"with the deepest draft ({-deepest:.0f} m, {int(feature.sum())} columns) and "
               f"navigable water within {distance_km:g} km of it")
    else:
        raise ValueError(
            "cannot place a grounding zone automatically: no ice-covered water column meets "
            "rock in this geometry; give the end region explicitly (--target)"
        )
    distance = geometry.distance_to(feature)
    return Region(
        name="grounding_zone", reward=reward, column_distance_m=distance,
        max_distance_m=distance_km * 1000.0, description=how,
    )
