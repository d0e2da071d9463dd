"""The output folder of a run: its exclusive lock and the record of what the run was made of.

A command holds the folder's exclusive lock (``.icenav.lock``, ``fcntl.flock``) from start to
end, so a second run into the same folder stops with :class:`OutputFolderBusy` instead of mixing
its files with the first's; the lock dies with its process. Each run records
``provenance.json`` (icenav version, data source and fingerprint) and the resolved mission as
``mission.toml``.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

from icenav._version import __version__
from icenav.atomic import write_text
from icenav.errors import InputError, OutputFolderBusy
from icenav.ocean.cavity import Cavity

LOCK_NAME = ".icenav.lock"


def output_folder(out_dir: str | Path) -> Path:
    """The output folder ``out_dir``, created (with its parents) if missing.

    Raises:
        InputError: the folder cannot be created.
    """
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InputError(f"cannot use {out} as the output folder: {error.strerror}") from None
    return out


@contextmanager
def output_lock(out_dir: str | Path) -> Iterator[Path]:
    """Hold the exclusive lock of output folder ``out_dir`` (created) for the block.

    The lock is ``fcntl.flock`` on ``<out>/.icenav.lock``, which names its holder; the operating
    system drops it when the holder exits, killed or not. The application layer
    (``icenav.app``) takes it once per command.

    Raises:
        OutputFolderBusy: another process holds the lock.
        InputError: the folder cannot be created.
    """
    out = output_folder(out_dir)
    handle = open(out / LOCK_NAME, "a+", encoding="utf-8")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise OutputFolderBusy(
            f"{out} is in use by another icenav run ({holder}); wait for it to finish or "
            "choose another output folder (--out)") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {socket.gethostname()} since "
                 f"{datetime.now(UTC).isoformat(timespec='seconds')}\n")
    handle.flush()
    try:
        yield out
    finally:
        handle.close()


def data_record(cavity: Cavity) -> dict:
    """JSON-ready record of a data source: where it is, its fingerprint, its kind of grid,
    whether it loops and how many snapshots it holds."""
    return {"source": cavity.source, "fingerprint": cavity.fingerprint,
            "geometry": cavity.grid.geometry, "cyclic": cavity.flow.cyclic,
            "snapshots": int(cavity.flow.times.size)}


def write_provenance(out_dir: Path, cavity: Cavity, mission_text: str | None,
                     model: Cavity | None = None) -> None:
    """Record what a run is made of: ``provenance.json`` (icenav version, the data source the
    vehicles fly in and, when it is another, the planning model, with their fingerprints; the
    time) and, when given, the resolved mission as ``mission.toml``."""
    out = Path(out_dir)
    record = {"icenav_version": __version__, "data": data_record(cavity)}
    if model is not None and model is not cavity:
        record["planning_data"] = data_record(model)
    record["written"] = datetime.now(UTC).isoformat(timespec="seconds")
    write_text(out / "provenance.json", json.dumps(record, indent=2) + "\n")
    if mission_text is not None:
        header = (f"# The mission of this output folder, as run by icenav {__version__} on data "
                  f"{cavity.source}\n# (fingerprint sha256 {cavity.fingerprint}).\n"
                  "# Rerun it with: icenav run --config mission.toml --out <folder>\n\n")
        write_text(out / "mission.toml", header + mission_text)


def recorded_fingerprint(out_dir: Path) -> str | None:
    """The data fingerprint an output folder recorded (``provenance.json``), if any."""
    path = Path(out_dir) / "provenance.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))["data"]["fingerprint"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
