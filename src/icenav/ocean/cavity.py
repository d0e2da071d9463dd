"""The ice-shelf cavity: C-grid, navigable geometry and time-varying flow in one object."""

from __future__ import annotations

from functools import cached_property

import numpy as np
import xarray as xr

from icenav.errors import CavityDataError
from icenav.ocean.dataset import validate_velocities
from icenav.ocean.fingerprint import RecordFiles, record_fingerprint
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
        files: the files the record is read from (None: data held in memory), for its
            fingerprint.
    """

    def __init__(self, dataset: xr.Dataset, *, cyclic: bool | None = None,
                 where: str | None = None, files: RecordFiles | None = None):
        where = where or str(dataset.attrs.get("icenav_source", "cavity dataset"))
        validate_velocities(dataset, where)
        self.dataset = dataset
        self.source = where
        self.files = files
        self.grid = CGrid.from_dataset(dataset, where=where)
        ice_draft = dataset["rSurfC"].values if "rSurfC" in dataset.variables else None
        self.geometry = Geometry(self.grid, ice_draft=ice_draft)
        if cyclic is None:
            cyclic = bool(int(dataset.attrs.get("icenav_cyclic", 0)))
        self.flow = FlowField(dataset, self.grid, cyclic=cyclic, where=where)

    def time_window(self, start_days: float, end_days: float, *, cyclic: bool = False
                    ) -> Cavity:
        """The cavity restricted to the snapshots between ``start_days`` and ``end_days`` after
        its first one (both included): a window of the record to plan on or fly in, looped
        (period: the window's span + one snapshot interval) when ``cyclic``.

        Raises:
            CavityDataError: the window holds no snapshot.
        """
        elapsed = (self.flow.times - self.flow.times[0]) / 86400.0
        inside = np.flatnonzero((elapsed >= start_days - 1e-9) & (elapsed <= end_days + 1e-9))
        if inside.size == 0:
            raise CavityDataError(
                f"{self.source}: no snapshot between {start_days:g} and {end_days:g} days after "
                f"the first (the record spans {elapsed[-1]:.6g} days, {elapsed.size} snapshots)")
        return self._snapshots(inside, f"{self.source} [days {start_days:g}..{end_days:g}]",
                               cyclic)

    def time_parts(self, parts: int) -> tuple[Cavity, ...]:
        """The record cut into ``parts`` consecutive runs of snapshots, of (nearly) equal
        length (the first ones one longer where they do not divide evenly), each cyclic as this
        record is.

        Raises:
            CavityDataError: fewer snapshots than ``parts``.
        """
        n = self.flow.times.size
        if parts > n:
            raise CavityDataError(f"{self.source}: {n} snapshot(s) cannot be split into {parts} "
                                  "parts")
        elapsed = (self.flow.times - self.flow.times[0]) / 86400.0
        return tuple(self._snapshots(inside, f"{self.source} [days {elapsed[inside[0]]:g}.."
                                             f"{elapsed[inside[-1]]:g}]", self.flow.cyclic)
                     for inside in np.array_split(np.arange(n), parts))

    def _snapshots(self, inside: np.ndarray, where: str, cyclic: bool) -> Cavity:
        """The cavity of the snapshots at indices ``inside``, described as ``where``."""
        files = None if self.files is None else self.files.window(inside)
        return Cavity(self.dataset.isel(time=inside), cyclic=cyclic, where=where, files=files)

    @cached_property
    def _fingerprint(self) -> tuple[str, dict[str, str]]:
        g = self.grid
        attributes = [f"{key}={self.dataset.attrs[key]}" for key in sorted(self.dataset.attrs)
                      if key.startswith("icenav_") and key != "icenav_source"]
        description = [g.xc, g.yc, g.xg, g.yg, g.zf, g.hfac_c, g.hfac_w, g.hfac_s,
                       self.geometry.ceiling, self.geometry.floor, self.flow.times, *attributes]
        snapshots = (self.dataset[name].isel(time=k).values
                     for k in range(self.flow.times.size) for name in ("U", "V", "W"))
        return record_fingerprint(description, self.files, snapshots)

    @property
    def fingerprint(self) -> str:
        """SHA-256 of the record's grid, geometry, snapshot times and icenav attributes and of
        the full content of every file it is read from (or, for data in memory, of every
        velocity snapshot): any changed snapshot changes it (``ocean.fingerprint``)."""
        return self._fingerprint[0]

    @property
    def manifest(self) -> dict[str, str]:
        """SHA-256 of each file the record is read from, by path relative to the record's
        folder (empty for data in memory): what tells which file changed."""
        return self._fingerprint[1]
