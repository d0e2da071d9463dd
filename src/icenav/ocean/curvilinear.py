"""Curvilinear C-grids (MITgcm ``usingCurvilinearGrid``: regional cube-sphere cuts, rotated and
stretched lon/lat grids) in icenav's *index frame*.

icenav plans and integrates on a curvilinear grid in the grid's own index space, scaled to
metres. Column i spans frame x from ``xg[i]`` to ``xg[i] + wx[i]``, ``wx[i]`` the mean over the
rows of the model's cell width ``DXF[:, i]`` (m, through the cell centre along +i); rows likewise
with ``DYF``. The frame is rectilinear, so everything built on rectilinear grids (the staggered
interpolation of each velocity component, the lattice, the geometry) applies unchanged. U and V
stay grid-aligned, as MITgcm writes them (U along +i, V along +j; no rotation to east/north is
needed anywhere), and a position advances at the model's own metrics:

    dx/dt = u · mx,   mx = wx[i] / DXF[j, i];     dy/dt = v · my,   my = wy[j] / DYF[j, i],

the *metric factors*, bilinear between cell centres and constant beyond the outer ones. This is
index-space advection (``dξ/dt = u / DXF``), as Parcels does on curvilinear grids. Where all cells
are alike (a rotated uniform grid) the frame is isometric (mx = my = 1); otherwise distances
measured in the frame (belief spreads, region radii) are off by the local factor, which
``CurvilinearMap.metric_range`` reports.

Frame <-> longitude/latitude: the centres' positions on a tangent plane about the domain centre
(equirectangular, ``x = R cos φ0 (λ − λ0)``, ``y = R (φ − φ0)``) are interpolated bilinearly in
the frame and extrapolated linearly beyond the outer centres; the inverse solves that map by
Newton's method from the nearest centre, so the two are exact inverses of each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial import cKDTree

from icenav.ocean.projection import from_plane, to_plane, unwrap_longitudes

#: Newton's method stops when every point's tangent-plane residual is below this, m.
INVERSE_TOLERANCE_M = 1e-6
INVERSE_MAX_ITERATIONS = 50


def frame_axis(widths: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Faces (n,), centres (n,) and far face of an axis of cells of ``widths`` (m), from 0."""
    faces = np.concatenate([[0.0], np.cumsum(widths)])
    return faces[:-1], faces[:-1] + 0.5 * widths, float(faces[-1])


@dataclass(frozen=True, eq=False)
class CurvilinearMap:
    """The index frame of a curvilinear grid and its mapping to longitude/latitude.

    Attributes:
        xc, yc: frame x (nx,) and y (ny,) of the cell centres, m.
        lon, lat: (ny, nx) cell-centre longitude (within 180° of ``lon0``) and latitude, degrees.
        metric_x, metric_y: (ny, nx) metric factors ``wx[i] / DXF[j, i]`` and
            ``wy[j] / DYF[j, i]`` at the centres (frame m per physical m).
        lon0, lat0: tangent-plane centre, degrees.
    """

    xc: np.ndarray
    yc: np.ndarray
    lon: np.ndarray
    lat: np.ndarray
    metric_x: np.ndarray
    metric_y: np.ndarray
    lon0: float
    lat0: float

    @classmethod
    def build(cls, xc: np.ndarray, yc: np.ndarray, lon: np.ndarray, lat: np.ndarray,
              dxf: np.ndarray, dyf: np.ndarray) -> CurvilinearMap:
        """The map of a grid whose frame centres are ``xc``, ``yc`` (from ``frame_axis`` of the
        mean widths) and whose centres lie at ``lon``, ``lat`` (degrees) with widths ``dxf``,
        ``dyf`` (m, (ny, nx))."""
        ny, nx = lon.shape
        lat0 = float(lat[ny // 2, nx // 2])
        lon0 = float(lon[ny // 2, nx // 2])
        wx, wy = dxf.mean(axis=0), dyf.mean(axis=1)
        return cls(xc=xc, yc=yc, lon=unwrap_longitudes(lon, lon0), lat=np.asarray(lat, float),
                   metric_x=wx[None, :] / dxf, metric_y=wy[:, None] / dyf,
                   lon0=lon0, lat0=lat0)

    # ------------------------------------------------------------------ tangent plane
    def _plane(self, lon, lat) -> tuple[np.ndarray, np.ndarray]:
        return to_plane(unwrap_longitudes(lon, self.lon0), lat, self.lon0, self.lat0)

    @cached_property
    def _plane_interpolators(self) -> tuple[RegularGridInterpolator, RegularGridInterpolator]:
        px, py = self._plane(self.lon, self.lat)
        return tuple(RegularGridInterpolator((self.yc, self.xc), values, method="linear",
                                             bounds_error=False, fill_value=None)
                     for values in (px, py))  # type: ignore[return-value]

    @cached_property
    def _centre_tree(self) -> cKDTree:
        px, py = self._plane(self.lon, self.lat)
        return cKDTree(np.column_stack([px.ravel(), py.ravel()]))

    def _forward_plane(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        points = np.column_stack([y.ravel(), x.ravel()])
        fx, fy = self._plane_interpolators
        return fx(points).reshape(x.shape), fy(points).reshape(x.shape)

    # ------------------------------------------------------------------ public mapping
    def to_native(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Frame metres to (longitude, latitude), degrees."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64),
                                   np.asarray(y, dtype=np.float64))
        return from_plane(*self._forward_plane(x, y), self.lon0, self.lat0)

    def to_local(self, lon, lat) -> tuple[np.ndarray, np.ndarray]:
        """(Longitude, latitude), degrees, to frame metres: the inverse of ``to_native``.

        Raises:
            ValueError: Newton's method did not converge (a point far outside the grid where
                the extrapolated map folds).
        """
        lon, lat = np.broadcast_arrays(np.asarray(lon, dtype=np.float64),
                                       np.asarray(lat, dtype=np.float64))
        tx, ty = self._plane(lon.ravel(), lat.ravel())
        nearest = self._centre_tree.query(np.column_stack([tx, ty]))[1]
        j, i = np.unravel_index(nearest, self.lon.shape)
        x, y = self.xc[i].astype(np.float64), self.yc[j].astype(np.float64)
        step = 1e-3 * float(min(np.diff(self.xc).min(), np.diff(self.yc).min()))
        for _ in range(INVERSE_MAX_ITERATIONS):
            fx, fy = self._forward_plane(x, y)
            rx, ry = tx - fx, ty - fy
            if np.all(np.hypot(rx, ry) <= INVERSE_TOLERANCE_M):
                break
            ax, ay = self._forward_plane(x + step, y)
            bx, by = self._forward_plane(x, y + step)
            a, c = (ax - fx) / step, (ay - fy) / step  # d(px, py)/dx
            b, d = (bx - fx) / step, (by - fy) / step  # d(px, py)/dy
            det = a * d - b * c
            x = x + (d * rx - b * ry) / det
            y = y + (a * ry - c * rx) / det
        else:
            worst = int(np.argmax(np.hypot(rx, ry)))
            raise ValueError(f"position ({float(lon.ravel()[worst]):.6g}°, "
                             f"{float(lat.ravel()[worst]):.6g}°) could not be located on the "
                             "curvilinear grid (far outside it?)")
        return x.reshape(lon.shape), y.reshape(lon.shape)

    def metric_range(self) -> tuple[float, float]:
        """Smallest and largest metric factor over the grid (1, 1 when the frame is isometric)."""
        both = np.concatenate([self.metric_x.ravel(), self.metric_y.ravel()])
        return float(both.min()), float(both.max())
