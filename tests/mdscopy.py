"""Small copies of real MITgcm run folders, and ways to break them, for reader tests.

Everything is copied (never linked), so breaking a copy cannot touch the shared data.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np

_SNAPSHOT = re.compile(r"^(?P<prefix>.+)\.(?P<iteration>\d{10})\.(data|meta)$")


def copy_run(source: Path, target: Path, iterations: list[int],
             prefixes: tuple[str, ...] = ("U", "V", "W", "T", "S"),
             skip: tuple[str, ...] = ()) -> Path:
    """Copy the grid files of ``source`` and the snapshots of ``prefixes`` at ``iterations``
    (those that exist) into ``target``; files whose prefix is in ``skip`` are left out."""
    target.mkdir(parents=True, exist_ok=True)
    for entry in source.iterdir():
        match = _SNAPSHOT.match(entry.name)
        prefix = match["prefix"] if match else entry.name.split(".")[0]
        if prefix in skip or entry.name == "README.txt":
            continue
        if match and not (prefix in prefixes and int(match["iteration"]) in iterations):
            continue
        shutil.copyfile(entry, target / entry.name)
    return target


def meta_sizes(meta: Path) -> tuple[int, ...]:
    """Global sizes (Fortran order: nx, ny[, nz]) of an MDS header."""
    text = meta.read_text()
    block = re.search(r"dimList\s*=\s*\[(.*?)\]", text, re.S)[1]
    numbers = [int(v) for v in re.findall(r"-?\d+", block)]
    return tuple(numbers[0::3])


def read_field(folder: Path, name: str) -> np.ndarray:
    """The array of ``name`` (``"hFacC"`` or ``"U.0000077760"``), C order, float64."""
    sizes = meta_sizes(folder / f"{name}.meta")
    dtype = ">f8" if "float64" in (folder / f"{name}.meta").read_text() else ">f4"
    values = np.fromfile(folder / f"{name}.data", dtype=dtype)
    return values.astype(np.float64).reshape(sizes[::-1])


def write_field(folder: Path, name: str, values: np.ndarray) -> None:
    """Overwrite ``name.data`` with ``values`` in the dtype its header announces."""
    dtype = ">f8" if "float64" in (folder / f"{name}.meta").read_text() else ">f4"
    np.asarray(values, dtype=dtype).tofile(folder / f"{name}.data")


def truncate(path: Path, keep_bytes: int) -> None:
    with open(path, "r+b") as handle:
        handle.truncate(keep_bytes)


def set_meta_sizes(meta: Path, sizes: tuple[int, ...]) -> None:
    """Rewrite the dimList of a header to global sizes ``sizes`` (Fortran order)."""
    rows = ",\n".join(f"{s:6d},{1:6d},{s:6d}" for s in sizes)
    text = re.sub(r"dimList\s*=\s*\[(.*?)\]", f"dimList = [\n{rows}\n ]", meta.read_text(),
                  flags=re.S)
    meta.write_text(text)


def write_diagnostics_file(folder: Path, prefix: str, iteration: int,
                           fields: dict[str, np.ndarray]) -> None:
    """Write several 3-D (nz, ny, nx) fields as one multi-record MDS file, as MITgcm's
    diagnostics package does (``fldList`` in the header)."""
    arrays = list(fields.values())
    nz, ny, nx = arrays[0].shape
    names = " ".join(f"'{name:<8s}'" for name in fields)
    (folder / f"{prefix}.{iteration:010d}.meta").write_text(
        f" nDims = [   3 ];\n dimList = [\n{nx:6d},{1:6d},{nx:6d},\n{ny:6d},{1:6d},{ny:6d},\n"
        f"{nz:6d},{1:6d},{nz:6d}\n ];\n dataprec = [ 'float32' ];\n"
        f" nrecords = [ {len(arrays):5d} ];\n timeStepNumber = [ {iteration:10d} ];\n"
        f" nFlds = [ {len(arrays):4d} ];\n fldList = {{\n {names}\n }};\n"
    )
    np.stack(arrays).astype(">f4").tofile(folder / f"{prefix}.{iteration:010d}.data")
