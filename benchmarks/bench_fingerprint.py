"""Fingerprint benchmark: the cost of hashing every file of a large record, the first time and
the second (digests cached by size, mtime and inode), against reading the same bytes.

    .venv/bin/python benchmarks/bench_fingerprint.py [--gigabytes 10] [--folder /tmp/icenav-fp]
        [--keep] [--scan]

1. Writes (or reuses, with ``--keep`` from an earlier run) the synthetic Zarr record of
   ``bench_scale.py`` (U, V, W float32, one snapshot per chunk file).
2. Baseline, in the same process: reading every byte of the record's files (no hashing).
3. ``Cavity.fingerprint`` with an empty digest cache (every file hashed), then again in a fresh
   ``Cavity`` (digests from the cache), then after one chunk file is changed in place (one
   file hashed again, and the fingerprint differs).
4. With ``--scan``: the record scan (NaN/Inf and speeds, ``validate_record``) that the first run
   on a record does anyway, as a second baseline.

The page cache is dropped before each timed pass where the process may (root on Linux);
otherwise the figures are for a record in memory, as the printout says.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from bench_scale import write_record

from icenav.ocean.dataset import validate_record
from icenav.ocean.files import open_cavity
from icenav.ocean.fingerprint import RecordFiles


def drop_page_cache() -> bool:
    """Drop the page cache (Linux, root); whether it could."""
    try:
        os.sync()
        Path("/proc/sys/vm/drop_caches").write_text("3\n")
        return True
    except OSError:
        return False


def read_all(files: tuple[Path, ...]) -> int:
    total = 0
    for path in files:
        with open(path, "rb") as handle:
            while block := handle.read(1 << 24):
                total += len(block)
    return total


def timed(action):
    clock = time.perf_counter()
    result = action()
    return result, time.perf_counter() - clock


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gigabytes", type=float, default=10.0)
    parser.add_argument("--shape", default="50,120,200", help="nz,ny,nx (default 50,120,200)")
    parser.add_argument("--folder", type=Path, default=Path("/tmp/icenav-fp"))
    parser.add_argument("--keep", action="store_true", help="keep (and reuse) the record")
    parser.add_argument("--scan", action="store_true", help="also time the record scan")
    args = parser.parse_args()
    shape = tuple(int(v) for v in args.shape.split(","))
    path = args.folder / f"record-{args.gigabytes:g}GB.zarr"
    args.folder.mkdir(parents=True, exist_ok=True)
    if not (args.keep and path.exists()):
        free = shutil.disk_usage(args.folder).free
        if free < 1.1 * args.gigabytes * 1e9:
            raise SystemExit(f"{args.folder}: {free / 1e9:.1f} GB free, the record needs "
                             f"{args.gigabytes:g} GB")
        n_times, seconds = write_record(path, args.gigabytes, shape, 20.0, 500.0)
        print(f"record written: {n_times} snapshots in {seconds:.1f} s")
    files = RecordFiles.tree(path).all()
    size = sum(p.stat().st_size for p in files)
    old = time.time() - 3600  # a record written long ago: its digests may be cached
    for p in files:
        os.utime(p, (old, old))
    print(f"record: {path}, {len(files)} files, {size / 1e9:.2f} GB; {os.cpu_count()} cores")

    os.environ["ICENAV_CACHE_DIR"] = tempfile.mkdtemp(prefix="icenav-fp-cache-")
    cold = drop_page_cache()
    print(f"page cache {'dropped before each pass' if cold else 'NOT dropped (not root)'}")
    _, read_s = timed(lambda: read_all(files))
    print(f"baseline, reading every byte: {read_s:.2f} s ({size / 1e9 / read_s:.2f} GB/s)")

    drop_page_cache()
    first, first_s = timed(lambda: open_cavity(path).fingerprint)
    print(f"fingerprint, first (every file hashed): {first_s:.2f} s "
          f"({size / 1e9 / first_s:.2f} GB/s; {first_s / read_s:.2f} x the baseline)")
    drop_page_cache()
    second, second_s = timed(lambda: open_cavity(path).fingerprint)
    assert second == first
    print(f"fingerprint, second (digests cached): {second_s:.3f} s "
          f"({second_s / first_s:.2%} of the first; opening the record included)")
    chunk = next(p for p in files if p.relative_to(path).parts[:2] == ("U", "c"))
    with open(chunk, "r+b") as handle:
        handle.seek(0)
        value = handle.read(4)
        handle.seek(0)
        handle.write(bytes(b ^ 1 for b in value))
    third, third_s = timed(lambda: open_cavity(path).fingerprint)
    assert third != first, "a changed chunk file must change the fingerprint"
    print(f"fingerprint, one chunk file changed in place: {third_s:.3f} s, fingerprint "
          "differs")
    if args.scan:
        cavity = open_cavity(path)
        drop_page_cache()
        _, scan_s = timed(lambda: validate_record(cavity.dataset, cavity.source))
        print(f"record scan (NaN/Inf, speeds): {scan_s:.1f} s; the first fingerprint costs "
              f"{first_s / scan_s:.1%} of it")
    shutil.rmtree(os.environ["ICENAV_CACHE_DIR"], ignore_errors=True)
    if not args.keep:
        shutil.rmtree(path)


if __name__ == "__main__":
    main()
