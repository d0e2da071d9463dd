"""Content fingerprints of cavity records: every file a record is read from, hashed in full.

A record's fingerprint (:func:`record_fingerprint`) is the SHA-256 of its description (grid,
snapshot times, icenav attributes) and of the SHA-256 of every file its velocities, grid and
geometry are read from (:class:`RecordFiles`); data held in memory without files are hashed
value by value instead. So a changed snapshot anywhere in a record changes the fingerprint, and
a time window of the record depends on its own snapshots' files only.

Reading a large record just to hash it costs time, so file digests are cached per user in
``$ICENAV_CACHE_DIR`` (else ``$XDG_CACHE_HOME/icenav``, else ``~/.cache/icenav``), one JSON file
per folder, keyed by each file's size, modification time (ns) and inode: a second fingerprint
of an unchanged record reads no data. A file modified within :data:`RACY_S` seconds before it
was hashed is not trusted from the cache (file-system clocks are coarse, so a quick second write
can keep both size and mtime), as git treats "racily clean" files. An unwritable cache folder
only costs the re-hashing.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from icenav.atomic import write_text
from icenav.errors import CavityDataError

log = logging.getLogger("icenav")

#: Seconds: a file modified this close before its hashing is hashed again next time.
RACY_S = 2.0
#: Files hashed at once: reading is I/O-bound and hashlib releases the GIL, so more threads than
#: cores keep the disk busy (10 GB record, 2 cores, cold page cache: 27 s with 1, 14.6 s with 2,
#: 13.1 s with 8; ``benchmarks/bench_fingerprint.py``).
HASH_THREADS = 8
_BLOCK = 1 << 24


@dataclass(frozen=True)
class RecordFiles:
    """The files a record is read from.

    Attributes:
        root: the folder (or file) of the record; the fingerprint hashes paths relative to it,
            so a moved or copied record keeps its fingerprint.
        shared: files every snapshot depends on (grid files, namelists, the ice draft; the whole
            NetCDF file or every file of a Zarr store, whose snapshots cannot be told apart).
        snapshots: the files of each velocity snapshot, in time order (empty when the snapshots
            are not in files of their own).
    """

    root: Path
    shared: tuple[Path, ...]
    snapshots: tuple[tuple[Path, ...], ...] = ()

    @classmethod
    def tree(cls, path: str | Path) -> RecordFiles:
        """Every file of ``path``: the file itself, or every file under a folder (a Zarr store)."""
        path = Path(path)
        if path.is_dir():
            return cls(path, tuple(sorted(p for p in path.rglob("*") if p.is_file())))
        return cls(path.parent, (path,))

    def window(self, indices: Sequence[int]) -> RecordFiles:
        """The files of the snapshots at ``indices`` (time indices of this record)."""
        if not self.snapshots:
            return self
        return RecordFiles(self.root, self.shared,
                           tuple(self.snapshots[int(i)] for i in indices))

    def all(self) -> tuple[Path, ...]:
        """Every file, shared ones first."""
        return (*self.shared, *(p for files in self.snapshots for p in files))

    def name(self, path: Path) -> str:
        """``path`` relative to the root (its bare name when it lies outside)."""
        try:
            return path.relative_to(self.root).as_posix()
        except ValueError:
            return path.name


def cache_folder() -> Path:
    """Where file digests are cached (see the module docstring)."""
    explicit = os.environ.get("ICENAV_CACHE_DIR")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "icenav"


def _cache_path(folder: Path) -> Path:
    key = hashlib.sha256(str(folder.resolve()).encode()).hexdigest()[:24]
    return cache_folder() / "file-digests" / f"{key}.json"


def _stamp(stat: os.stat_result) -> list[int]:
    return [stat.st_size, stat.st_mtime_ns, stat.st_ino]


def _read_cache(path: Path) -> dict[str, list]:
    try:
        entries = json.loads(path.read_text(encoding="utf-8"))["files"]
    except (OSError, ValueError, KeyError, TypeError):
        return {}
    return entries if isinstance(entries, dict) else {}


def _hash_file(path: Path, bar: tqdm) -> str:
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            while block := handle.read(_BLOCK):
                digest.update(block)
                bar.update(len(block))
    except OSError as error:
        raise CavityDataError(f"{path}: cannot be read to fingerprint the record "
                              f"({error.strerror or error})") from None
    return digest.hexdigest()


def file_digests(paths: Iterable[Path]) -> dict[Path, str]:
    """SHA-256 (hex) of each file's content, from the per-user cache where the file's size,
    mtime and inode are those it was hashed with, else read in full (in threads).

    Raises:
        CavityDataError: a file is missing or unreadable, naming it.
    """
    paths = list(dict.fromkeys(Path(p) for p in paths))
    stats: dict[Path, os.stat_result] = {}
    for path in paths:
        try:
            stats[path] = path.stat()
        except OSError as error:
            raise CavityDataError(f"{path}: cannot be read to fingerprint the record "
                                  f"({error.strerror or error}); was it removed or renamed?"
                                  ) from None
    by_folder: dict[Path, list[Path]] = {}
    for path in paths:
        by_folder.setdefault(path.parent, []).append(path)
    caches = {folder: _read_cache(_cache_path(folder)) for folder in by_folder}
    digests: dict[Path, str] = {}
    stale: list[Path] = []
    for path in paths:
        entry = caches[path.parent].get(path.name)
        if (isinstance(entry, list) and len(entry) == 4 and entry[:3] == _stamp(stats[path])):
            digests[path] = entry[3]
        else:
            stale.append(path)
    if stale:
        total = sum(stats[p].st_size for p in stale)
        started_ns = time.time_ns()
        clock = time.perf_counter()
        with tqdm(total=total, desc="fingerprint", unit="B", unit_scale=True,
                  disable=not log.isEnabledFor(logging.INFO) or total < 1 << 28) as bar, \
                ThreadPoolExecutor(HASH_THREADS) as pool:
            for path, digest in zip(stale, pool.map(lambda p: _hash_file(p, bar), stale),
                                    strict=True):
                digests[path] = digest
        log.debug("fingerprint: %d of %d files hashed (%.3g GB, %.1f s)", len(stale),
                  len(paths), total / 1e9, time.perf_counter() - clock)
        trusted_before = started_ns - int(RACY_S * 1e9)
        for folder, members in by_folder.items():
            changed = [p for p in members if p in stale]
            if not changed:
                continue
            entries = caches[folder]
            for path in changed:
                if stats[path].st_mtime_ns < trusted_before:
                    entries[path.name] = [*_stamp(stats[path]), digests[path]]
                else:
                    entries.pop(path.name, None)
            _write_cache(_cache_path(folder), folder, entries)
    return {path: digests[path] for path in paths}


def _write_cache(path: Path, folder: Path, entries: Mapping[str, list]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_text(path, json.dumps({"folder": str(folder.resolve()), "files": entries}) + "\n")
    except OSError as error:
        log.debug("fingerprint cache %s not written (%s)", path, error)


def record_fingerprint(description: Iterable[np.ndarray | str], files: RecordFiles | None,
                       values: Iterable[np.ndarray] = ()) -> tuple[str, dict[str, str]]:
    """The fingerprint of a record and its manifest (file path relative to the record's root ->
    SHA-256; empty for data in memory).

    ``description``: arrays and strings that describe the record (grid, times, attributes).
    ``files``: the files its data are read from; None: hash ``values`` (arrays, e.g. one
    snapshot at a time) instead, for data held in memory.
    """
    digest = hashlib.sha256()
    for part in description:
        if isinstance(part, str):
            digest.update(part.encode())
        else:
            digest.update(np.ascontiguousarray(part, dtype=np.float64).tobytes())
    manifest: dict[str, str] = {}
    if files is None:
        for array in values:
            array = np.ascontiguousarray(array)
            digest.update(f"{array.dtype.str}{array.shape}".encode())
            digest.update(array.tobytes())
    else:
        for path, file_digest in file_digests(files.all()).items():
            manifest[files.name(path)] = file_digest
            digest.update(f"{files.name(path)}:{file_digest}".encode())
    return digest.hexdigest(), manifest


def changed_files(before: Mapping[str, str], after: Mapping[str, str]) -> list[str]:
    """The files whose content differs between two manifests, or that only one holds."""
    return sorted(name for name in before.keys() | after.keys()
                  if before.get(name) != after.get(name))
