"""Atomic file writes: write to a temporary name in the same folder, then rename into place.

A reader never sees a truncated file under the final name: either the previous file (or none)
or the complete new one. The temporary name keeps the final suffix, so writers that pick a
format from the file name (matplotlib, netCDF4, xarray) behave as for the final path.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary file path beside ``path``; on success rename it to ``path``.

    Write the file at the yielded path inside the ``with`` block. When the block finishes, the
    file is flushed to disk and renamed over ``path`` (``os.replace``, atomic on POSIX). When the
    block raises, the temporary file is removed and ``path`` is left untouched. The folder must
    exist. Files only (not directory stores such as Zarr).

    Example::

        with atomic_path("out/figure.png") as tmp:
            fig.savefig(tmp)
    """
    final = Path(path)
    if not final.parent.is_dir():
        raise FileNotFoundError(f"cannot write {final}: folder {final.parent} does not exist")
    temporary = final.with_name(f".{final.stem}.{secrets.token_hex(4)}.tmp{final.suffix}")
    try:
        yield temporary
        if not temporary.is_file():
            raise FileNotFoundError(
                f"writing {final}: nothing was written at the temporary path {temporary}"
            )
        with open(temporary, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, final)
    finally:
        temporary.unlink(missing_ok=True)


def write_text(path: str | Path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as temporary:
        temporary.write_text(text, encoding=encoding)
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; returns the path."""
    with atomic_path(path) as temporary:
        temporary.write_bytes(data)
    return Path(path)
