"""Opening a data source: a folder of MITgcm MDS output, a NetCDF or Zarr cavity file, or the
built-in synthetic cavity, as described by a mission's ``[data]`` section (``DataConfig``).

This is the one place that turns a data source into a :class:`~icenav.ocean.cavity.Cavity`; the
mission checks, the commands and the dask workers (``icenav.parallel.CavityRecipe``) all open
data through :func:`open_source`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

from icenav.config import DataConfig
from icenav.errors import CavityDataError, MissionError
from icenav.ocean.cavity import Cavity
from icenav.ocean.plausibility import check_plausible

SourceKind = Literal["synthetic", "mitgcm", "netcdf", "zarr"]

_BY_SUFFIX: dict[str, SourceKind] = {".nc": "netcdf", ".zarr": "zarr"}


def source_kind(data: DataConfig) -> SourceKind:
    """What ``data`` points at: ``"synthetic"`` (no path), ``"mitgcm"``, ``"netcdf"`` or ``"zarr"``.

    ``data.format = "auto"`` decides by the suffix (.nc, .zarr), else a folder is MITgcm output.

    Raises:
        MissionError: the path is missing or of no known kind, or contradicts ``data.format``
            (naming the key at fault).
    """
    if data.path is None:
        return "synthetic"
    path = Path(data.path)
    by_suffix = _BY_SUFFIX.get(path.suffix.lower())
    shown = json.dumps(data.path)
    if data.format == "auto":
        if by_suffix:
            return by_suffix
        if path.is_dir():
            return "mitgcm"
        if not path.exists():
            raise MissionError([f"data.path = {shown}: no such file or folder"])
        raise MissionError([f"data.path = {shown}: not a cavity source; expected a folder of "
                            "MITgcm output, a .nc file or a .zarr store"])
    if data.format in ("netcdf", "zarr") and by_suffix != data.format:
        expected = ".nc" if data.format == "netcdf" else ".zarr"
        raise MissionError([f"data.format = {json.dumps(data.format)} needs a path ending in "
                            f"{expected}, got {shown}"])
    return data.format


def open_source(data: DataConfig | None = None) -> Cavity:
    """The cavity of data source ``data`` (None: the built-in synthetic scenario).

    MITgcm output is read lazily with xmitgcm (``ocean.mitgcm.open_mitgcm``; ``delta_t_s`` or
    the folder's ``data`` namelist turns iterations into seconds), NetCDF/Zarr files lazily one
    snapshot per chunk (``ocean.files.open_cavity``); the synthetic cavity is generated from its
    parameters. ``data.cyclic`` None lets the source decide. The grid and snapshot times are
    checked against ``data.plausible`` (``ocean.plausibility``). ``data.window_days`` keeps
    the snapshots of that window only (``Cavity.time_window``, looped when the record is).

    Raises:
        MissionError: a path or format problem, naming the key.
        CavityDataError: the data themselves are at fault (naming the file and variable).
    """
    data = data or DataConfig()
    cavity = _open(data)
    check_plausible(cavity.grid, cavity.flow.times, cavity.source, data.plausible,
                    cavity.dataset.attrs.get("mitgcm_delta_t"))
    if data.window_days is None:
        return cavity
    try:
        return cavity.time_window(*data.window_days, cyclic=cavity.flow.cyclic)
    except CavityDataError as error:
        raise MissionError([f"data.window_days = {list(data.window_days)}: {error}"]) from None


def _open(data: DataConfig) -> Cavity:
    kind = source_kind(data)
    if kind == "synthetic":
        from icenav.ocean.synthetic import make_synthetic_dataset

        return Cavity(make_synthetic_dataset(data.synthetic), cyclic=data.cyclic)
    if kind == "mitgcm":
        from icenav.ocean.mitgcm import open_mitgcm

        return open_mitgcm(data.path, delta_t=data.delta_t_s, cyclic=bool(data.cyclic))
    if data.delta_t_s is not None:
        raise MissionError([f"data.delta_t_s: applies only to MITgcm output; {data.path} is a "
                            f"{kind} file, whose times are seconds already"])
    from icenav.ocean.files import open_cavity

    return open_cavity(data.path, cyclic=data.cyclic)
