"""Cavity datasets in NetCDF (``.nc``) and Zarr (``.zarr``) files.

The files hold the cavity dataset of ``docs/data-model.md`` as it is, with the same names,
values and attributes, so ``read_dataset(save_dataset(ds, path))`` gives ``ds`` back. Writes go
to a temporary name in the target's folder and are renamed into place only when complete.
"""

from __future__ import annotations

from pathlib import Path

import dask.array as da
import numpy as np
import xarray as xr

from icenav.atomic import atomic_store
from icenav.errors import CavityDataError
from icenav.ocean.cavity import Cavity
from icenav.ocean.dataset import zero_closed_faces
from icenav.ocean.fingerprint import RecordFiles

FORMATS = {".nc": "NetCDF", ".zarr": "Zarr"}
REQUIRED_VARIABLES = ("U", "V", "W", "hFacC", "hFacW", "hFacS")
TIME_UNITS = ("s", "seconds", "second", "sec")
def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"{path}: unknown cavity file type {suffix or '(none)'!r}; "
                         "use .nc (NetCDF) or .zarr (Zarr)")
    return suffix


# ----------------------------------------------------------------------------- writing
def save_dataset(ds: xr.Dataset, path: str | Path) -> Path:
    """Write a cavity dataset to ``path`` (``.nc`` or ``.zarr``); returns the path.

    Dask-backed variables are written chunk by chunk (the record is never loaded whole). The
    data go to a temporary name in the same folder first; only a complete file is renamed to
    ``path`` (replacing what was there), so a failed write leaves no truncated output behind.
    """
    path = Path(path)
    suffix = _format_of(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean = ds.drop_encoding()
    with atomic_store(path) as temporary:
        if suffix == ".nc":
            clean.to_netcdf(temporary, engine="netcdf4", format="NETCDF4")
        else:
            clean.to_zarr(temporary, mode="w-", consolidated=False)
    return path


# ----------------------------------------------------------------------------- reading
def _seconds(ds: xr.Dataset, name: str, where: str) -> xr.Dataset:
    """Check a time coordinate: numeric seconds, finite, strictly increasing."""
    if name not in ds.variables:
        raise CavityDataError(f"{where}: coordinate {name!r} is missing")
    var = ds[name]
    values = np.asarray(var.values)
    units = str(var.attrs.get("units", "s")).strip().lower()
    if not np.issubdtype(values.dtype, np.number) or (
        units.split(" since ")[0] not in TIME_UNITS
    ):
        raise CavityDataError(
            f"{where}: {name} must be model time in seconds (numeric, units 's'); got dtype "
            f"{values.dtype}, units {var.attrs.get('units')!r}"
        )
    values = values.astype(np.float64)
    if not np.all(np.isfinite(values)):
        raise CavityDataError(f"{where}: {name} holds NaN or Inf")
    steps = np.diff(values)
    if values.size > 1 and not np.all(steps > 0):
        k = int(np.argmax(steps <= 0))
        what = "repeats the time of" if steps[k] == 0 else "comes before"
        raise CavityDataError(
            f"{where}: {name} must be strictly increasing, but snapshot {k + 1} "
            f"({name} = {values[k + 1]!r} s) {what} snapshot {k} ({values[k]!r} s): "
            "duplicated or unordered snapshots"
        )
    return ds.assign_coords({name: (var.dims, values, var.attrs)})


class _GuardedChunks:
    """A lazy variable whose reads turn decoding and I/O failures (a corrupt Zarr chunk, a
    damaged NetCDF block) into :class:`CavityDataError` naming the file, variable and slice,
    wherever the record is read (inflow, statistics, rollouts), not only in the record scan."""

    def __init__(self, array: da.Array, where: str, name: str, dims: tuple[str, ...]):
        self.array, self.where, self.name, self.dims = array, where, name, dims
        self.shape, self.dtype, self.ndim = array.shape, array.dtype, array.ndim

    def __getitem__(self, key) -> np.ndarray:
        try:
            return np.asarray(self.array[key].compute(scheduler="synchronous"))
        except MemoryError:
            raise
        except Exception as error:
            keys = key if isinstance(key, tuple) else (key,)
            where = ", ".join(
                f"{dim}={k.start or 0}:{size if k.stop is None else k.stop}"
                if isinstance(k, slice) else f"{dim}={k}"
                for dim, k, size in zip(self.dims, keys, self.shape, strict=False))
            raise CavityDataError(
                f"{self.where}: variable {self.name} cannot be read at {where} "
                f"({type(error).__name__}: {error}); the file or store is damaged (a corrupt "
                "or truncated chunk?)") from None


def _guard_reads(ds: xr.Dataset, where: str) -> xr.Dataset:
    for name, var in ds.variables.items():
        if isinstance(var.data, da.Array):
            guarded = da.from_array(_GuardedChunks(var.data, where, str(name), var.dims),
                                    chunks=var.data.chunks, name=f"icenav-read-{var.data.name}",
                                    asarray=False, meta=np.empty((0,) * var.ndim, var.dtype))
            ds[name] = var.copy(data=guarded)
    return ds


def _zarr_culprit(path: Path) -> str:
    """The first array of a Zarr store whose metadata cannot be opened (``''``: none found)."""
    import zarr

    for meta in sorted(path.glob("*/zarr.json")) + sorted(path.glob("*/.zarray")):
        try:
            zarr.open_array(store=str(path), path=meta.parent.name, mode="r")
        except Exception as error:
            return f" (variable {meta.parent.name}: {meta} cannot be used: " \
                   f"{type(error).__name__}: {error})"
    return ""


def read_dataset(path: str | Path) -> xr.Dataset:
    """Open a cavity dataset from a ``.nc`` file or ``.zarr`` store, lazily (one dask chunk per
    snapshot), and check its names and time axes.

    Raises:
        CavityDataError: naming the file and the variable at fault.
    """
    path = Path(path)
    suffix = _format_of(path)
    where = str(path)
    if not path.exists():
        raise CavityDataError(f"{where}: no such {FORMATS[suffix]} file")
    options = {"decode_times": False, "decode_timedelta": False}
    try:
        if suffix == ".nc":
            ds = xr.open_dataset(path, engine="netcdf4", chunks={}, **options)
        else:
            ds = xr.open_zarr(path, consolidated=False, **options)
    except Exception as exc:
        culprit = _zarr_culprit(path) if suffix == ".zarr" and path.is_dir() else ""
        raise CavityDataError(
            f"{where}: cannot be read as {FORMATS[suffix]} ({type(exc).__name__}: {exc})"
            f"{culprit}"
        ) from exc
    missing = [n for n in REQUIRED_VARIABLES if n not in ds.variables]
    if missing:
        raise CavityDataError(
            f"{where}: variable(s) {', '.join(missing)} missing (a cavity dataset needs "
            f"{', '.join(REQUIRED_VARIABLES)}; see docs/data-model.md)"
        )
    ds = _seconds(ds, "time", where)
    if any("time_tracer" in ds[n].dims for n in ds.data_vars):
        ds = _seconds(ds, "time_tracer", where)
    for dim in ("time", "time_tracer"):
        if dim in ds.dims:
            ds = ds.chunk({dim: 1})
    ds = _guard_reads(ds, where)
    ds.attrs.setdefault("icenav_source", where)
    return zero_closed_faces(ds)


def open_cavity(path: str | Path, *, cyclic: bool | None = None) -> Cavity:
    """A :class:`Cavity` from a ``.nc``/``.zarr`` cavity file; ``cyclic`` None: from the file's
    ``icenav_cyclic`` attribute."""
    return Cavity(read_dataset(path), cyclic=cyclic, where=str(path),
                  files=RecordFiles.tree(path))
