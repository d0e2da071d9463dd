"""Cavity datasets in NetCDF (``.nc``) and Zarr (``.zarr``) files, and opening any source.

The files hold the cavity dataset of ``docs/data-model.md`` as it is, with the same names,
values and attributes, so ``read_dataset(save_dataset(ds, path))`` gives ``ds`` back. Writes go
to a temporary name in the target's folder and are renamed into place only when complete.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

import numpy as np
import xarray as xr

from icenav.ocean.cavity import Cavity
from icenav.ocean.grid import CavityDataError

FORMATS = {".nc": "NetCDF", ".zarr": "Zarr"}
REQUIRED_VARIABLES = ("U", "V", "W", "hFacC", "hFacW", "hFacS")
TIME_UNITS = ("s", "seconds", "second", "sec")
#: The open fraction that says where each field lives (W: top faces of wet cells), and the
#: renaming of its dims onto the field's.
_OPEN_FRACTION = {"U": ("hFacW", {}), "V": ("hFacS", {}), "W": ("hFacC", {"Z": "Zl"}),
                  "THETA": ("hFacC", {}), "SALT": ("hFacC", {})}


def open_masks(ds: xr.Dataset) -> dict[str, xr.DataArray]:
    """Where U, V, W (and THETA, SALT) live: open faces / wet cells, as coordinate-free masks
    (W's ``Zl`` faces pair with hFacC's ``Z`` cells by position, not by value)."""
    masks = {}
    for name, (hfac_name, rename) in _OPEN_FRACTION.items():
        if name in ds.data_vars and hfac_name in ds.variables:
            hfac = ds[hfac_name]
            masks[name] = xr.DataArray(np.asarray(hfac.values) > 0,
                                       dims=[rename.get(d, d) for d in hfac.dims])
    return masks


def zero_closed_faces(ds: xr.Dataset) -> xr.Dataset:
    """Set velocities on closed faces (and tracers in dry cells) to 0, lazily.

    The cavity dataset holds 0 there (``docs/data-model.md``); sources that write NaN or a fill
    value in dry cells (MITgcm writes 0) are made to agree, so no NaN can leak into the
    interpolation from a closed face.
    """
    masked = ds.copy()
    for name, mask in open_masks(ds).items():
        masked[name] = ds[name].where(mask, 0)
    return masked


def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"{path}: unknown cavity file type {suffix or '(none)'!r}; "
                         "use .nc (NetCDF) or .zarr (Zarr)")
    return suffix


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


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
    token = uuid.uuid4().hex[:12]
    temporary = path.with_name(f".{path.name}.{token}.tmp")
    clean = ds.drop_encoding()
    try:
        if suffix == ".nc":
            clean.to_netcdf(temporary, engine="netcdf4", format="NETCDF4")
        else:
            clean.to_zarr(temporary, mode="w-", consolidated=False)
        if path.is_dir() and not path.is_symlink():
            # a directory cannot be replaced in one rename: move it aside, then drop it
            old = path.with_name(f".{path.name}.{token}.old")
            path.rename(old)
            os.replace(temporary, path)
            shutil.rmtree(old)
        else:
            os.replace(temporary, path)
    except BaseException:
        _remove(temporary)
        raise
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
        raise CavityDataError(
            f"{where}: cannot be read as {FORMATS[suffix]} ({type(exc).__name__}: {exc})"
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
    ds.attrs.setdefault("icenav_source", where)
    return zero_closed_faces(ds)


def open_cavity(path: str | Path, *, cyclic: bool | None = None) -> Cavity:
    """A :class:`Cavity` from a ``.nc``/``.zarr`` cavity file; ``cyclic`` None: from the file's
    ``icenav_cyclic`` attribute."""
    return Cavity(read_dataset(path), cyclic=cyclic, where=str(path))


def open_any(path: str | Path, delta_t: float | None = None,
             cyclic: bool | None = None) -> Cavity:
    """A :class:`Cavity` from any supported source.

    A ``.nc`` file or ``.zarr`` store opens with :func:`open_cavity`; a folder of MITgcm MDS
    output (``*.meta`` files) with :func:`icenav.ocean.mitgcm.open_mitgcm` (``delta_t`` is the
    model time step there, s). ``cyclic`` None: from the file, or not cyclic for MITgcm output.
    """
    from icenav.ocean.mitgcm import open_mitgcm

    path = Path(path)
    if path.suffix.lower() in FORMATS:
        return open_cavity(path, cyclic=cyclic)
    if path.is_dir() and any(path.glob("*.meta")):
        return open_mitgcm(path, delta_t=delta_t, cyclic=bool(cyclic))
    if not path.exists():
        raise CavityDataError(f"{path}: no such file or folder")
    raise CavityDataError(
        f"{path}: not a cavity source; expected a .nc file, a .zarr store, or a folder of "
        "MITgcm MDS output (.data/.meta files)"
    )


# ----------------------------------------------------------------------------- validation
def validate_record(record: Cavity | xr.Dataset, *, where: str | None = None) -> None:
    """Scan every snapshot, chunk by chunk, for NaN or Inf in wet cells.

    Checks U, V, W on open faces (and THETA, SALT in wet cells when present). Only one chunk
    per dask task is held in memory at a time.

    Raises:
        CavityDataError: naming the variable, the first bad snapshot and time, and the cell.
    """
    ds = record.dataset if isinstance(record, Cavity) else record
    where = where or (record.source if isinstance(record, Cavity)
                      else str(ds.attrs.get("icenav_source", "cavity dataset")))
    masks = open_masks(ds)
    names = list(masks)
    bad = {n: (~np.isfinite(ds[n]) & masks[n]) for n in names}
    counts = xr.Dataset(
        {n: b.sum(dim=[d for d in b.dims if not d.startswith("time")]) for n, b in bad.items()}
    ).compute()
    for name in names:
        per_snapshot = counts[name].values
        if per_snapshot.any():
            index = int(np.argmax(per_snapshot > 0))
            time_dim = ds[name].dims[0]
            snapshot = bad[name].isel({time_dim: index}).values
            cell = np.unravel_index(int(np.argmax(snapshot)), snapshot.shape)
            dims = ds[name].dims[1:]
            position = ", ".join(
                f"{d}={float(ds[d].values[c]):.6g}" if d in ds.coords else f"{d}[{c}]"
                for d, c in zip(dims, cell)
            )
            raise CavityDataError(
                f"{where}: {name} holds NaN/Inf in {int(per_snapshot[index])} wet cell(s) at "
                f"snapshot {index} ({time_dim} = {float(ds[time_dim].values[index]):.10g} s), "
                f"first at {position} (index {tuple(int(c) for c in cell)}); "
                f"{int((per_snapshot > 0).sum())} of {per_snapshot.size} snapshots affected"
            )
