"""Ice-front inflow analysis: where water enters the cavity under the ice, and the automatic
release point on the face with the strongest time-mean inflow."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import xarray as xr

from icenav.errors import MissionError
from icenav.ocean.cavity import Cavity
from icenav.ocean.flow import sample_indices
from icenav.ocean.regions import Region


def choose_start(cavity: Cavity, regions: Sequence[Region],
                 sample_fraction: float) -> tuple[tuple[float, float, float], str]:
    """The release point: on the ice-front face with the strongest time-mean inflow.

    Every face between an ice-covered column and an open-water column is a candidate at each of
    its open levels; the inflow is the velocity through the face toward the ice, averaged over
    the same evenly spaced subsample of snapshots the planner uses. The vehicle starts on the
    best face (half a cell seaward of the ice-covered column's centre) at that level's centre,
    outside every end region in ``regions``.

    Returns:
        The start (x, y, z) in local m, and a sentence saying where and why.

    Raises:
        MissionError: no ice front, or no navigable ice-front face with inflow.
    """
    geo, g = cavity.geometry, cavity.grid
    if not geo.ice_front.any():
        raise MissionError(["start.position: this geometry has no ice front (no open water "
                            "next to the ice), so no inlet to start from: give the release "
                            "point (start.position = [x, y, z], or --start X,Y,Z)"])
    open_water = geo.wet & ~geo.ice
    faces = []  # (variable, j, i, sign, x, y): sign turns the face velocity into inflow
    jj, ii = np.nonzero(geo.ice_front)
    ny, nx = geo.wet.shape
    for j, i in zip(jj, ii, strict=True):
        if i > 0 and open_water[j, i - 1]:
            faces.append(("U", j, i, +1.0, g.xg[i], g.yc[j]))
        if i + 1 < nx and open_water[j, i + 1]:
            faces.append(("U", j, i + 1, -1.0, g.xg[i + 1], g.yc[j]))
        if j > 0 and open_water[j - 1, i]:
            faces.append(("V", j, i, +1.0, g.xc[i], g.yg[j]))
        if j + 1 < ny and open_water[j + 1, i]:
            faces.append(("V", j + 1, i, -1.0, g.xc[i], g.yg[j + 1]))
    snapshots = sample_indices(cavity.flow.times.size, sample_fraction)
    ds = cavity.dataset
    candidates = []  # rows of (inflow m/s, x, y, z)
    for name, hfac, ydim, xdim in (("U", g.hfac_w, "YC", "XG"), ("V", g.hfac_s, "YG", "XC")):
        chosen = [f for f in faces if f[0] == name]
        if not chosen:
            continue
        js = np.array([f[1] for f in chosen])
        is_ = np.array([f[2] for f in chosen])
        mean = np.asarray(
            ds[name].isel(time=snapshots, **{ydim: xr.DataArray(js, dims="face"),
                                            xdim: xr.DataArray(is_, dims="face")})
            .mean("time").transpose("Z", "face").values, dtype=np.float64)
        inflow = mean * np.array([f[3] for f in chosen])[None, :]
        k, f = np.nonzero(hfac[:, js, is_] > 0)
        candidates.append(np.column_stack([
            inflow[k, f], [chosen[m][4] for m in f], [chosen[m][5] for m in f], g.zc[k]]))
    candidates = np.concatenate(candidates) if candidates else np.empty((0, 4))
    candidates = candidates[np.argsort(-candidates[:, 0], kind="stable")]
    candidates = candidates[candidates[:, 0] > 0]
    usable = cavity.geometry.navigable(candidates[:, 1], candidates[:, 2], candidates[:, 3])
    for r in regions:
        usable &= ~r.contains(geo, candidates[:, 1], candidates[:, 2], candidates[:, 3])
    if not usable.any():
        raise MissionError(["start.position: no navigable ice-front face with inflow found "
                            "for an automatic start: give the release point (start.position "
                            "= [x, y, z], or --start X,Y,Z)"])
    best = candidates[np.argmax(usable)]
    speed, x, y, z = (float(v) for v in best)
    xn, yn = cavity.grid.to_native(x, y)
    text = (f"automatic start at the strongest ice-front inflow ({speed * 100:.2f} cm/s "
            f"time-mean): x = {float(xn):.6g}, y = {float(yn):.6g}, z = {z:.1f} m")
    return (x, y, z), text
