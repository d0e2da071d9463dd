"""The Arakawa C-grid of a cavity dataset, in local metres.

See ``docs/data-model.md`` for the dataset layout. Positions are metres in a local frame: the
dataset's own metres on a Cartesian grid, an equirectangular projection about the domain centre
on a spherical-polar grid (``icenav.ocean.projection``), the grid's index space scaled to metres
on a curvilinear grid (``icenav.ocean.curvilinear``); z is metres, negative downward.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
import xarray as xr
from numba import njit

from icenav.errors import CavityDataError
from icenav.ocean.cells import bilinear, locate_point
from icenav.ocean.curvilinear import CurvilinearMap, frame_axis
from icenav.ocean.projection import METRES_PER_DEGREE, from_plane, to_plane

GEOMETRIES = ("cartesian", "sphericalpolar", "curvilinear")
#: Variables (YC, XC) a curvilinear cavity dataset carries beside its index coordinates.
CURVILINEAR_VARIABLES = {"lonC": "longitude of the cell centres, degrees east",
                         "latC": "latitude of the cell centres, degrees north",
                         "DXF": "cell width through the centre along +i, m",
                         "DYF": "cell width through the centre along +j, m"}


def _coordinate(ds: xr.Dataset, name: str, where: str) -> np.ndarray:
    if name not in ds.variables:
        raise CavityDataError(f"{where}: coordinate {name!r} is missing (expected MITgcm names)")
    values = np.asarray(ds[name].values, dtype=np.float64)
    if values.ndim != 1:
        raise CavityDataError(
            f"{where}: coordinate {name!r} has dims {ds[name].dims}; icenav needs a rectilinear "
            "grid with 1-D coordinates (a curvilinear grid keeps its positions in lonC/latC; "
            "see docs/data-model.md)"
        )
    if not np.all(np.isfinite(values)):
        raise CavityDataError(f"{where}: coordinate {name!r} holds NaN or Inf")
    return values


def _require_strictly_monotonic(values: np.ndarray, name: str, where: str, sign: int) -> None:
    steps = np.diff(values) * sign
    if values.size > 1 and not np.all(steps > 0):
        k = int(np.argmax(steps <= 0))
        order = "increasing" if sign > 0 else "decreasing"
        raise CavityDataError(
            f"{where}: coordinate {name!r} must be strictly {order}; "
            f"it goes from {values[k]!r} to {values[k + 1]!r} at index {k}"
        )


def _curvilinear_fields(ds: xr.Dataset, where: str) -> dict[str, np.ndarray]:
    """The cell-centre positions and widths of a curvilinear dataset, checked."""
    fields = {}
    for name, meaning in CURVILINEAR_VARIABLES.items():
        if name not in ds.variables:
            raise CavityDataError(f"{where}: a curvilinear grid needs variable {name!r} "
                                  f"({meaning}, dims (YC, XC))")
        if tuple(ds[name].dims) != ("YC", "XC"):
            raise CavityDataError(f"{where}: {name} has dims {tuple(ds[name].dims)}, "
                                  "expected ('YC', 'XC')")
        values = np.asarray(ds[name].values, dtype=np.float64)
        if not np.all(np.isfinite(values)):
            raise CavityDataError(f"{where}: {name} holds NaN or Inf")
        fields[name] = values
    for name in ("DXF", "DYF"):
        if fields[name].min() <= 0:
            raise CavityDataError(f"{where}: {name} must be positive cell widths in metres "
                                  f"(minimum {fields[name].min():.6g})")
    if np.abs(fields["latC"]).max() >= 90:
        raise CavityDataError(f"{where}: latC must lie within (-90, 90) degrees")
    return fields


METRIC_CARTESIAN, METRIC_SPHERICAL, METRIC_CURVILINEAR = 0, 1, 2


class MetricView(NamedTuple):
    """What a compiled kernel needs for ``point_metric``: the kind (``METRIC_*``), the
    reference latitude (degrees, spherical-polar) and, on a curvilinear grid, its frame's
    centres (local m) and the factors there (ny, nx)."""

    kind: int
    lat0: float
    xc: np.ndarray
    yc: np.ndarray
    metric_x: np.ndarray
    metric_y: np.ndarray


@njit(cache=True, inline="always")
def point_metric(view, x, y):
    """(mx, my) at one local point: Cartesian 1, 1; spherical-polar cos φ0 / cos φ, 1 (φ the
    latitude of y); curvilinear the index frame's factors, bilinear between its centres
    (clamped to the outer ones)."""
    if view.kind == METRIC_SPHERICAL:
        lat = view.lat0 + y / METRES_PER_DEGREE
        return np.cos(np.radians(view.lat0)) / np.cos(np.radians(lat)), 1.0
    if view.kind == METRIC_CURVILINEAR:
        i, fx, _ = locate_point(view.xc, x)
        j, fy, _ = locate_point(view.yc, y)
        return (bilinear(view.metric_x, i, j, fx, fy), bilinear(view.metric_y, i, j, fx, fy))
    return 1.0, 1.0


@njit(cache=True, error_model="numpy")
def _metric_of(view, x, y):
    """``point_metric`` at every point of flat ``x``, ``y``."""
    mx = np.empty(x.shape[0])
    my = np.empty(x.shape[0])
    for p in range(x.shape[0]):
        mx[p], my[p] = point_metric(view, x[p], y[p])
    return mx, my


@dataclass(frozen=True, eq=False)
class CGrid:
    """Arakawa C-grid in local metres, rectilinear in them (a curvilinear grid in its index
    frame).

    Attributes:
        geometry: ``"cartesian"``, ``"sphericalpolar"`` or ``"curvilinear"``.
        xc, yc: cell-centre x (nx,) and y (ny,) in local metres.
        xg, yg: west-face x (nx,) and south-face y (ny,) in local metres.
        x_east, y_north: x of the east face of the last column and y of the north face of the
            last row, m.
        zc: level-centre z (nz,), m, negative downward, decreasing.
        zf: level-face z (nz + 1,), m; ``zf[0]`` is the sea surface.
        drf: level thickness (nz,), m.
        hfac_c, hfac_w, hfac_s: open fractions (nz, ny, nx) of tracer cells, west faces and south
            faces.
        lon0, lat0: projection centre in degrees (spherical grids), else ``nan``.
        curvilinear: the index frame's mapping to lon/lat and its metric factors (curvilinear
            grids), else ``None``.
    """

    geometry: str
    xc: np.ndarray
    yc: np.ndarray
    xg: np.ndarray
    yg: np.ndarray
    x_east: float
    y_north: float
    zc: np.ndarray
    zf: np.ndarray
    drf: np.ndarray
    hfac_c: np.ndarray
    hfac_w: np.ndarray
    hfac_s: np.ndarray
    lon0: float = float("nan")
    lat0: float = float("nan")
    curvilinear: CurvilinearMap | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nz, ny, nx)."""
        return self.hfac_c.shape  # type: ignore[return-value]

    @property
    def spherical(self) -> bool:
        return self.geometry == "sphericalpolar"

    @property
    def geographic(self) -> bool:
        """Whether the dataset's horizontal coordinates are degrees east/north (spherical-polar
        and curvilinear grids) rather than metres."""
        return self.geometry != "cartesian"

    @property
    def cell_dx(self) -> np.ndarray:
        """Width of each column along x (nx,), m (projected)."""
        return np.diff(np.append(self.xg, self.x_east))

    @property
    def cell_dy(self) -> np.ndarray:
        """Width of each row along y (ny,), m."""
        return np.diff(np.append(self.yg, self.y_north))

    # ---------------------------------------------------------------- native <-> local
    def to_local(self, x_native, y_native) -> tuple[np.ndarray, np.ndarray]:
        """Dataset coordinates (m, or degrees east/north) to local metres."""
        if self.curvilinear is not None:
            return self.curvilinear.to_local(x_native, y_native)
        if not self.spherical:
            return (np.asarray(x_native, dtype=np.float64),
                    np.asarray(y_native, dtype=np.float64))
        return to_plane(x_native, y_native, self.lon0, self.lat0)

    def to_native(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Local metres to dataset coordinates (m, or degrees east/north)."""
        if self.curvilinear is not None:
            return self.curvilinear.to_native(x, y)
        if not self.spherical:
            return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        return from_plane(x, y, self.lon0, self.lat0)

    def native_extent(self) -> tuple[float, float, float, float]:
        """(xmin, xmax, ymin, ymax) of the grid's outer faces in dataset coordinates (on a
        curvilinear grid: the bounding box of its outline)."""
        if self.curvilinear is None:
            (x0, x1), (y0, y1) = self.to_native([self.xg[0], self.x_east],
                                                 [self.yg[0], self.y_north])
            return float(x0), float(x1), float(y0), float(y1)
        xs = np.concatenate([self.xg, [self.x_east]])
        ys = np.concatenate([self.yg, [self.y_north]])
        outline_x = np.concatenate([xs, np.full(ys.size, xs[-1]), xs, np.full(ys.size, xs[0])])
        outline_y = np.concatenate([np.full(xs.size, ys[0]), ys, np.full(xs.size, ys[-1]), ys])
        lon, lat = self.to_native(outline_x, outline_y)
        return float(lon.min()), float(lon.max()), float(lat.min()), float(lat.max())

    def local_to(self, other: CGrid, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Local metres of this grid to local metres of ``other`` (through the dataset
        coordinates both share); exact identity for Cartesian grids."""
        if not self.geographic and not other.geographic:
            return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        return other.to_local(*self.to_native(x, y))

    def metric_factors(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """(mx, my): local-x rate per physical m/s of U and local-y rate per m/s of V at local
        points (``point_metric``)."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64),
                                   np.asarray(y, dtype=np.float64))
        mx, my = _metric_of(self.metric_view, np.ascontiguousarray(x).ravel(),
                            np.ascontiguousarray(y).ravel())
        return mx.reshape(x.shape), my.reshape(x.shape)

    @cached_property
    def metric_view(self) -> MetricView:
        """The metric factors for compiled kernels (``point_metric``)."""
        if self.curvilinear is not None:
            c = self.curvilinear
            return MetricView(METRIC_CURVILINEAR, float("nan"), *(
                np.ascontiguousarray(a, dtype=np.float64)
                for a in (c.xc, c.yc, c.metric_x, c.metric_y)))
        kind = METRIC_SPHERICAL if self.spherical else METRIC_CARTESIAN
        unused = np.zeros(2)  # no frame: the kernel reads only kind and lat0
        return MetricView(kind, float(self.lat0), unused, unused, np.zeros((2, 2)),
                          np.zeros((2, 2)))

    @property
    def cell_area(self) -> np.ndarray:
        """Horizontal area of each tracer cell (ny, nx), physical m^2."""
        mx, my = self.metric_factors(*np.meshgrid(self.xc, self.yc))
        return self.cell_dy[:, None] * self.cell_dx[None, :] / (mx * my)

    # ---------------------------------------------------------------- construction
    @classmethod
    def from_dataset(cls, ds: xr.Dataset, where: str = "cavity dataset") -> CGrid:
        """Build and validate the grid of a cavity dataset (``docs/data-model.md``)."""
        geometry = str(ds.attrs.get("icenav_geometry", "cartesian"))
        if geometry not in GEOMETRIES:
            raise CavityDataError(
                f"{where}: attribute icenav_geometry={geometry!r}; allowed: {', '.join(GEOMETRIES)}"
            )
        xc, yc, xg, yg = (_coordinate(ds, n, where) for n in ("XC", "YC", "XG", "YG"))
        zc, zf = _coordinate(ds, "Z", where), _coordinate(ds, "Zp1", where)
        for name, values in (("XC", xc), ("YC", yc), ("XG", xg), ("YG", yg)):
            _require_strictly_monotonic(values, name, where, +1)
        for name, values in (("Z", zc), ("Zp1", zf)):
            _require_strictly_monotonic(values, name, where, -1)
        if xg.size != xc.size or yg.size != yc.size:
            raise CavityDataError(
                f"{where}: XG/YG must have the lengths of XC/YC "
                f"(got XG {xg.size} vs XC {xc.size}, YG {yg.size} vs YC {yc.size})"
            )
        if xc.size < 2 or yc.size < 2:
            raise CavityDataError(f"{where}: need at least 2 x 2 columns, got "
                                  f"{xc.size} x {yc.size}")
        if zf.size != zc.size + 1:
            raise CavityDataError(
                f"{where}: Zp1 must have len(Z) + 1 = {zc.size + 1} values, got {zf.size}"
            )
        if not (np.all(zf[:-1] > zc) and np.all(zc > zf[1:])):
            raise CavityDataError(f"{where}: level centres Z must lie between the faces Zp1")
        if not (np.all(xg < xc) and np.all(xc[:-1] < xg[1:])):
            raise CavityDataError(f"{where}: XG must be the west faces of the cells centred at XC")
        if not (np.all(yg < yc) and np.all(yc[:-1] < yg[1:])):
            raise CavityDataError(f"{where}: YG must be the south faces of the cells centred at YC")
        nz, ny, nx = zc.size, yc.size, xc.size
        hfacs = {}
        for name, dims in (
            ("hFacC", ("Z", "YC", "XC")),
            ("hFacW", ("Z", "YC", "XG")),
            ("hFacS", ("Z", "YG", "XC")),
        ):
            if name not in ds.variables:
                raise CavityDataError(f"{where}: variable {name!r} is missing")
            var = ds[name]
            if tuple(var.dims) != dims:
                raise CavityDataError(
                    f"{where}: {name} has dims {tuple(var.dims)}, expected {dims}"
                )
            values = np.asarray(var.values, dtype=np.float64)
            if not np.all(np.isfinite(values)) or values.min() < 0 or values.max() > 1 + 1e-6:
                raise CavityDataError(f"{where}: {name} must hold finite fractions in [0, 1]")
            hfacs[name] = np.clip(values, 0.0, 1.0)
        if hfacs["hFacC"].shape != (nz, ny, nx):
            raise CavityDataError(f"{where}: hFacC shape {hfacs['hFacC'].shape} != {(nz, ny, nx)}")
        x_east = 2 * xc[-1] - xg[-1]
        y_north = 2 * yc[-1] - yg[-1]
        lon0 = lat0 = float("nan")
        curvilinear = None
        if geometry == "curvilinear":
            fields = _curvilinear_fields(ds, where)
            xg, xc, x_east = frame_axis(fields["DXF"].mean(axis=0))
            yg, yc, y_north = frame_axis(fields["DYF"].mean(axis=1))
            curvilinear = CurvilinearMap.build(xc, yc, fields["lonC"], fields["latC"],
                                               fields["DXF"], fields["DYF"])
        if geometry == "sphericalpolar":
            lon0 = 0.5 * (xg[0] + x_east)
            lat0 = 0.5 * (yg[0] + y_north)
            if not (-90 < yg[0] and y_north < 90):
                raise CavityDataError(f"{where}: latitudes YG/YC must lie within (-90, 90) degrees")
        drf = zf[:-1] - zf[1:]
        grid = cls(
            geometry=geometry,
            xc=xc, yc=yc, xg=xg, yg=yg, x_east=float(x_east), y_north=float(y_north),
            zc=zc, zf=zf, drf=drf,
            hfac_c=hfacs["hFacC"], hfac_w=hfacs["hFacW"], hfac_s=hfacs["hFacS"],
            lon0=float(lon0), lat0=float(lat0), curvilinear=curvilinear,
        )
        if geometry == "sphericalpolar":
            lons = np.concatenate([xc, xg, [x_east]])
            lats = np.concatenate([yc, yg, [y_north]])
            xs = grid.to_local(lons, np.full_like(lons, lat0))[0]
            ys = grid.to_local(np.full_like(lats, lon0), lats)[1]
            object.__setattr__(grid, "xc", xs[:nx])
            object.__setattr__(grid, "xg", xs[nx:2 * nx])
            object.__setattr__(grid, "x_east", float(xs[-1]))
            object.__setattr__(grid, "yc", ys[:ny])
            object.__setattr__(grid, "yg", ys[ny:2 * ny])
            object.__setattr__(grid, "y_north", float(ys[-1]))
        return grid
