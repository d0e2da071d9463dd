"""The ice-shelf cavity: C-grid, navigable geometry and time-varying flow in one object."""

from __future__ import annotations

import hashlib
from functools import cached_property

import numpy as np
import xarray as xr

from icenav.errors import CavityDataError
from icenav.ocean.dataset import validate_velocities
from icenav.ocean.flow import FlowField
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid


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
        validate_velocities(dataset, where)
        self.dataset = dataset
        self.source = where
        self.grid = CGrid.from_dataset(dataset, where=where)
        ice_draft = dataset["rSurfC"].values if "rSurfC" in dataset.variables else None
        self.geometry = Geometry(self.grid, ice_draft=ice_draft)
        if cyclic is None:
            cyclic = bool(int(dataset.attrs.get("icenav_cyclic", 0)))
        self.flow = FlowField(dataset, self.grid, cyclic=cyclic, where=where)

    def time_window(self, start_days: float, end_days: float) -> Cavity:
        """The cavity restricted to the snapshots between ``start_days`` and ``end_days`` after
        its first one (both included), not cyclic: a window of the record to plan on.

        Raises:
            CavityDataError: the window holds no snapshot.
        """
        elapsed = (self.flow.times - self.flow.times[0]) / 86400.0
        inside = np.flatnonzero((elapsed >= start_days - 1e-9) & (elapsed <= end_days + 1e-9))
        if inside.size == 0:
            raise CavityDataError(
                f"{self.source}: no snapshot between {start_days:g} and {end_days:g} days after "
                f"the first (the record spans {elapsed[-1]:.6g} days, {elapsed.size} snapshots)")
        where = f"{self.source} [days {start_days:g}..{end_days:g}]"
        return Cavity(self.dataset.isel(time=inside), cyclic=False, where=where)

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
