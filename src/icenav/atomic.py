"""Atomic writes: write to a temporary name in the same folder, then rename into place.

A reader never sees a truncated file (or directory store) under the final name: either the
previous one (or none) or the complete new one. ``atomic_path``'s temporary name keeps the
final suffix, so writers that pick a format from the file name (matplotlib, netCDF4, xarray)
behave as for the final path; ``atomic_store`` also takes directory stores (Zarr).
"""

from __future__ import annotations

import os
import secrets
import shutil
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


@contextmanager
def atomic_store(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` for a file or a directory store (Zarr); on success
    rename it to ``path``, replacing what was there (a directory cannot be replaced in one
    rename: it is moved aside, then removed). When the block raises, whatever was written at
    the temporary path is removed and ``path`` is left untouched. The folder must exist.
    """
    final = Path(path)
    token = secrets.token_hex(6)
    temporary = final.with_name(f".{final.name}.{token}.tmp")
    try:
        yield temporary
        if final.is_dir() and not final.is_symlink():
            old = final.with_name(f".{final.name}.{token}.old")
            final.rename(old)
            os.replace(temporary, final)
            shutil.rmtree(old)
        else:
            os.replace(temporary, final)
    except BaseException:
        _remove(temporary)
        raise


def _remove(path: Path) -> None:
    """Remove a file, link or directory tree at ``path`` if there is one."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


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
