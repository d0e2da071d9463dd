"""Analytic cavity datasets with known answers, for tests and benchmarks.

Each builder evaluates the velocity components at their own staggered points (U on west faces,
V on south faces, W on top faces) and stores its parameters in ``ds.attrs`` so a test's exact
solution reads the same numbers. Coordinates are metres (Cartesian), z negative downward,
times in seconds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import xarray as xr

from icenav.ocean.grid import CURVILINEAR_VARIABLES
from icenav.ocean.projection import from_plane

VelocityFunction = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _zero(x, y, z, t):
    return np.zeros(np.broadcast_shapes(x.shape, y.shape, z.shape, t.shape))


def face_open_fractions(hfac_c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """MITgcm's face fractions from cell fractions: the smaller of the two cells a face joins.

    The west face of the first column and the south face of the first row have no neighbour
    and are closed (0).
    """
    hfac_w = np.zeros_like(hfac_c)
    hfac_s = np.zeros_like(hfac_c)
    hfac_w[:, :, 1:] = np.minimum(hfac_c[:, :, 1:], hfac_c[:, :, :-1])
    hfac_s[:, 1:, :] = np.minimum(hfac_c[:, 1:, :], hfac_c[:, :-1, :])
    return hfac_w, hfac_s


def make_dataset(
    *,
    shape: tuple[int, int, int] = (10, 12, 14),
    spacing: tuple[float, float, float] = (10.0, 1000.0, 1000.0),
    origin: tuple[float, float] = (0.0, 0.0),
    times: np.ndarray | None = None,
    u: VelocityFunction = _zero,
    v: VelocityFunction = _zero,
    w: VelocityFunction = _zero,
    hfac_c: np.ndarray | None = None,
    mask_closed_faces: bool = True,
    attrs: dict | None = None,
) -> xr.Dataset:
    """A cavity dataset on a uniform Cartesian C-grid with velocities from functions.

    Args:
        shape: (nz, ny, nx) cells.
        spacing: (dz, dy, dx) in metres (dz positive).
        origin: (x, y) of the south-west corner of the grid, m.
        times: snapshot times, s (default: 0, 3600).
        u, v, w: functions f(x, y, z, t) -> m/s, evaluated with broadcasting at each component's
            own points; w is positive upward.
        hfac_c: open fractions of the tracer cells (default: all water).
        mask_closed_faces: zero the velocity on faces with open fraction 0, as MITgcm writes it.
        attrs: extra attributes (the builder's parameters, for exact solutions).
    """
    nz, ny, nx = shape
    dz, dy, dx = spacing
    x0, y0 = origin
    times = np.array([0.0, 3600.0]) if times is None else np.asarray(times, dtype=np.float64)
    xg = x0 + dx * np.arange(nx)
    yg = y0 + dy * np.arange(ny)
    xc, yc = xg + dx / 2, yg + dy / 2
    zf = -dz * np.arange(nz + 1)
    zc = 0.5 * (zf[:-1] + zf[1:])
    if hfac_c is None:
        hfac_c = np.ones(shape)
    hfac_c = np.asarray(hfac_c, dtype=np.float64)
    hfac_w, hfac_s = face_open_fractions(hfac_c)
    t4 = times[:, None, None, None]

    def evaluate(f, xs, ys, zs):
        values = f(xs[None, None, None, :], ys[None, None, :, None], zs[None, :, None, None], t4)
        return np.broadcast_to(values, (times.size, nz, ny, nx)).astype(np.float64)

    u_values = evaluate(u, xg, yc, zc)
    v_values = evaluate(v, xc, yg, zc)
    w_values = evaluate(w, xc, yc, zf[:-1])
    if mask_closed_faces:
        u_values = u_values * (hfac_w > 0)
        v_values = v_values * (hfac_s > 0)
        top_open = np.concatenate([np.zeros((1, ny, nx), bool), hfac_c[:-1] > 0], axis=0)
        w_values = w_values * ((hfac_c > 0) & top_open)
    ds = xr.Dataset(
        {
            "U": (("time", "Z", "YC", "XG"), u_values),
            "V": (("time", "Z", "YG", "XC"), v_values),
            "W": (("time", "Zl", "YC", "XC"), w_values),
            "hFacC": (("Z", "YC", "XC"), hfac_c),
            "hFacW": (("Z", "YC", "XG"), hfac_w),
            "hFacS": (("Z", "YG", "XC"), hfac_s),
            "drF": (("Z",), np.full(nz, dz)),
        },
        coords={
            "XC": xc, "YC": yc, "XG": xg, "YG": yg,
            "Z": zc, "Zl": zf[:-1], "Zp1": zf, "time": times,
        },
        attrs={"icenav_geometry": "cartesian", "icenav_cyclic": 0,
               "icenav_source": "analytic", **(attrs or {})},
    )
    ds["time"].attrs["units"] = "s"
    return ds


def rotated_curvilinear(ds: xr.Dataset, angle_deg: float, *, lon0: float = -100.0,
                        lat0: float = -75.0) -> xr.Dataset:
    """A curvilinear copy of Cartesian dataset ``ds``: the same cells and grid-aligned U, V
    (along +i, +j), the grid turned ``angle_deg`` counter-clockwise from east about its centre
    and placed on the tangent plane (``icenav.ocean.projection``) at (``lon0``, ``lat0``).

    Its index frame has the widths of ``ds``'s cells, so a vehicle moves through it as through
    ``ds``; on the earth it moves along the turned axes. DXF and DYF are the widths of
    ``ds``'s columns and rows.
    """
    if ds.attrs.get("icenav_geometry", "cartesian") != "cartesian":
        raise ValueError("rotated_curvilinear: needs a Cartesian dataset")
    xc, yc = ds["XC"].values, ds["YC"].values
    dx = np.diff(np.append(ds["XG"].values, 2 * xc[-1] - ds["XG"].values[-1]))
    dy = np.diff(np.append(ds["YG"].values, 2 * yc[-1] - ds["YG"].values[-1]))
    x, y = np.meshgrid(xc - 0.5 * (ds["XG"].values[0] + xc[-1] + 0.5 * dx[-1]),
                       yc - 0.5 * (ds["YG"].values[0] + yc[-1] + 0.5 * dy[-1]))
    turn = np.radians(angle_deg)
    east = x * np.cos(turn) - y * np.sin(turn)
    north = x * np.sin(turn) + y * np.cos(turn)
    lon, lat = from_plane(east, north, lon0, lat0)
    nx, ny = xc.size, yc.size
    out = ds.assign_coords(XC=np.arange(nx) + 0.5, XG=np.arange(nx, dtype=np.float64),
                           YC=np.arange(ny) + 0.5, YG=np.arange(ny, dtype=np.float64))
    fields = {"lonC": lon, "latC": lat, "DXF": np.broadcast_to(dx, (ny, nx)).copy(),
              "DYF": np.broadcast_to(dy[:, None], (ny, nx)).copy()}
    for name, values in fields.items():
        out[name] = xr.DataArray(values, dims=("YC", "XC"),
                                 attrs={"long_name": CURVILINEAR_VARIABLES[name]})
    out.attrs.update(icenav_geometry="curvilinear", icenav_rotation_deg=float(angle_deg))
    return out


def rising_core_channel(*, length_m: float = 60_000.0, width_m: float = 5000.0,
                        cell_m: float = 1000.0, dz_m: float = 10.0, ceiling_m: float = -100.0,
                        floor_start_m: float = -600.0, floor_end_m: float = -300.0,
                        core_speed_m_s: float = 0.1, core_halfwidth_m: float = 40.0,
                        hours: float = 6.0) -> xr.Dataset:
    """A channel along x under a flat ice base whose sea bed rises linearly, with an eastward
    inflow core in the middle of the water column: a known optimal depth policy.

    u(x, z) = U·exp(−((z − m(x)) / H)²) with m(x) = (ceiling + floor(x)) / 2 the mid-column
    depth, v = 0, and w = U·m′·(exp(−ζ²) − exp(−ζ_f²)) (ζ = (z − m)/H, ζ_f at the sea bed),
    which makes the flow divergence-free and w zero at the ice base and the sea bed (they are
    equidistant from the core). u is greatest on the core at every x, so the fastest any
    depth-only vehicle can go from x₀ to x₁ is to hold 50 % of the water column, at speed U:
    the optimum arrival time is (x₁ − x₀)/U, and the ideal follower is the 50 % depth fraction.
    The record is steady, hourly snapshots. ``attrs`` carry the parameters.

    Args:
        length_m, width_m: channel extent along x and y, m.
        cell_m: horizontal cell size, m; dz_m: level thickness, m.
        ceiling_m: ice base, m (z negative downward).
        floor_start_m, floor_end_m: sea bed at x = 0 and at x = length_m, m.
        core_speed_m_s: U, the core speed, m/s; core_halfwidth_m: H, its e-folding half-width.
        hours: length of the (steady, cyclic) record, h.
    """
    nx, ny = round(length_m / cell_m), round(width_m / cell_m)
    nz = round(-floor_start_m / dz_m)
    slope = (floor_end_m - floor_start_m) / length_m
    xc = cell_m * (np.arange(nx) + 0.5)
    floor = floor_start_m + slope * xc
    z_top = -dz_m * np.arange(nz)
    wet = np.clip((np.minimum(z_top[:, None], ceiling_m) - np.maximum(z_top[:, None] - dz_m,
                                                                       floor[None, :])) / dz_m,
                  0.0, 1.0)
    hfac = np.broadcast_to(wet[:, None, :], (nz, ny, nx)).copy()

    def mid(x):
        return 0.5 * (ceiling_m + floor_start_m + slope * x)

    def u(x, y, z, t):
        return core_speed_m_s * np.exp(-((z - mid(x)) / core_halfwidth_m) ** 2) + 0 * y + 0 * t

    def w(x, y, z, t):
        bed = floor_start_m + slope * x
        at_bed = np.exp(-((bed - mid(x)) / core_halfwidth_m) ** 2)
        return (core_speed_m_s * 0.5 * slope
                * (np.exp(-((z - mid(x)) / core_halfwidth_m) ** 2) - at_bed) + 0 * y + 0 * t)

    return make_dataset(
        shape=(nz, ny, nx), spacing=(dz_m, cell_m, cell_m),
        times=3600.0 * np.arange(round(hours) + 1), u=u, w=w, hfac_c=hfac,
        attrs={"icenav_cyclic": 1, "core_speed_m_s": core_speed_m_s,
               "core_halfwidth_m": core_halfwidth_m, "ceiling_m": ceiling_m,
               "floor_start_m": floor_start_m, "floor_slope": slope})
