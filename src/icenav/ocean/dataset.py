"""The cavity dataset's schema (``docs/data-model.md``), shared by every reader: the velocity
variables and their staggered dims, where each field lives (open faces, wet cells), closed faces
set to zero, and the scan of a whole record for non-finite values in wet cells."""

from __future__ import annotations

import numpy as np
import xarray as xr

from icenav.errors import CavityDataError

VELOCITY_DIMS = {
    "U": ("time", "Z", "YC", "XG"),
    "V": ("time", "Z", "YG", "XC"),
    "W": ("time", "Zl", "YC", "XC"),
}


def validate_velocities(ds: xr.Dataset, where: str) -> None:
    """Check U, V, W and their dims, and the time axis (numeric seconds, strictly increasing)."""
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


def validate_record(ds: xr.Dataset, where: str | None = None) -> None:
    """Scan every snapshot, chunk by chunk, for NaN or Inf in wet cells.

    Checks U, V, W on open faces (and THETA, SALT in wet cells when present). Only one chunk
    per dask task is held in memory at a time.

    Raises:
        CavityDataError: naming the variable, the first bad snapshot and time, and the cell.
    """
    where = where or str(ds.attrs.get("icenav_source", "cavity dataset"))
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
                for d, c in zip(dims, cell, strict=True)
            )
            raise CavityDataError(
                f"{where}: {name} holds NaN/Inf in {int(per_snapshot[index])} wet cell(s) at "
                f"snapshot {index} ({time_dim} = {float(ds[time_dim].values[index]):.10g} s), "
                f"first at {position} (index {tuple(int(c) for c in cell)}); "
                f"{int((per_snapshot > 0).sum())} of {per_snapshot.size} snapshots affected"
            )
