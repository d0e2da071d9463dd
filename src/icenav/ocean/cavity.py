"""The ice-shelf cavity: C-grid, navigable geometry and time-varying flow in one object."""

from __future__ import annotations

import hashlib
from functools import cached_property
from pathlib import Path

import numpy as np
import xarray as xr

from icenav.ocean.flow import FlowField
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CavityDataError, CGrid

VELOCITY_DIMS = {
    "U": ("time", "Z", "YC", "XG"),
    "V": ("time", "Z", "YG", "XC"),
    "W": ("time", "Zl", "YC", "XC"),
}


def _validate_velocities(ds: xr.Dataset, where: str) -> None:
    for name, dims in VELOCITY_DIMS.items():
        if name not in ds.data_vars:
            raise CavityDataError(f"{where}: velocity variable {name!r} is missing")
        if tuple(ds[name].dims) != dims:
            raise CavityDataError(
                f"{where}: {name} has dims {tuple(ds[name].dims)}, expected {dims}"
            )
    sizes = {d: ds.sizes[d] for d in ("Z", "Zl", "YC", "YG", "XC", "XG")}
    if sizes["Zl"] != sizes["Z"]:
        raise CavityDataError(f"{where}: Zl has {sizes['Zl']} levels but Z has {sizes['Z']}")
    if "time" not in ds.variables:
        raise CavityDataError(f"{where}: coordinate 'time' is missing")
    times = np.asarray(ds["time"].values)
    if not np.issubdtype(times.dtype, np.number):
        raise CavityDataError(
            f"{where}: time must be model time in seconds (numeric), got dtype {times.dtype}"
        )
    if times.size < 1:
        raise CavityDataError(f"{where}: the record holds no snapshot")
    if times.size > 1 and not np.all(np.diff(times) > 0):
        k = int(np.argmax(np.diff(times) <= 0))
        raise CavityDataError(
            f"{where}: time must be strictly increasing; snapshot {k + 1} "
            f"(t = {times[k + 1]!r} s) does not follow snapshot {k} (t = {times[k]!r} s)"
        )


class Cavity:
    """An ice-shelf cavity built from a cavity dataset (``docs/data-model.md``).

    Attributes:
        dataset: the cavity dataset (velocities may be dask-backed).
        grid: the C-grid in local metres.
        geometry: ceiling, floor and masks of the water columns.
        flow: the velocity field, interpolated in (x, y, z, t).
        source: where the data came from.
    """

    def __init__(self, dataset: xr.Dataset, *, cyclic: bool | None = None,
                 where: str | None = None):
        where = where or str(dataset.attrs.get("icenav_source", "cavity dataset"))
        _validate_velocities(dataset, where)
        self.dataset = dataset
        self.source = where
        self.grid = CGrid.from_dataset(dataset, where=where)
        ice_draft = dataset["rSurfC"].values if "rSurfC" in dataset.variables else None
        self.geometry = Geometry(self.grid, ice_draft=ice_draft)
        if cyclic is None:
            cyclic = bool(int(dataset.attrs.get("icenav_cyclic", 0)))
        self.flow = FlowField(dataset, self.grid, cyclic=cyclic, where=where)

    @cached_property
    def fingerprint(self) -> str:
        """SHA-256 of the grid, the snapshot times, the icenav attributes and the velocities of the
        first, middle and last snapshots: a cheap content hash for caches and provenance
        (reading every snapshot of a large record just to hash it would cost as much as using it).
        """
        digest = hashlib.sha256()
        g = self.grid
        for array in (g.xc, g.yc, g.xg, g.yg, g.zf, g.hfac_c, g.hfac_w, g.hfac_s,
                      self.flow.times):
            digest.update(np.ascontiguousarray(array, dtype=np.float64).tobytes())
        for key in sorted(k for k in self.dataset.attrs if k.startswith("icenav_")
                          and k != "icenav_source"):
            digest.update(f"{key}={self.dataset.attrs[key]}".encode())
        n = self.flow.times.size
        for index in sorted({0, n // 2, n - 1}):
            for name in ("U", "V", "W"):
                values = self.dataset[name].isel(time=index).values
                digest.update(np.ascontiguousarray(values, dtype=np.float64).tobytes())
        return digest.hexdigest()

    def save(self, path: str | Path) -> Path:
        """Write the cavity dataset to NetCDF (``.nc``) or Zarr (``.zarr``); see ``files``."""
        from icenav.ocean.files import save_dataset

        return save_dataset(self.dataset, path)
