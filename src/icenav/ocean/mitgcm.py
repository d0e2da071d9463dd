"""Read MITgcm output, MDS (``.data``/``.meta`` pairs) or mnc NetCDF, into the cavity dataset.

See ``docs/data-model.md`` for the dataset. A run folder holds the grid files MITgcm writes at
start-up (``XC``, ``YC``, ``XG``, ``YG``, ``RC``, ``RF``, ``DRF``, ``hFacC``, ``hFacW``,
``hFacS``; optionally ``rSurfC``, ``rLowC``, ``Depth``, ``DXG``, ``DYG``) and one file pair per
field and snapshot, ``PREFIX.<10-digit iteration>.data``. Everything is checked against the
``.meta`` headers before xmitgcm reads it, so a missing, truncated or mis-shaped file is reported
by name instead of failing later inside dask.

Files written per tile (``PREFIX.<iteration>.XXX.YYY.data``, MITgcm's default unless
``globalFiles=.TRUE.``; the grid files too, ``XC.001.001.data`` ...): every tile's header is
checked (size, precision, records, the same sNx x sNy shape) and the tiles must cover the grid
exactly once; xmitgcm does not read tiles, so MITgcmutils' ``rdmds`` assembles each snapshot
when dask computes it (one chunk per snapshot, as for global files).

mnc output (``grid.t001.nc``, ``state.<iteration>.t001.nc`` ..., one NetCDF-3 file per tile) is
read by ``_MncOutput`` into the same grid arrays and snapshots, so both formats share one
assembly (``_cavity_dataset``) and give bit-identical datasets for the same run.

Traps handled here (both sample runs have several of them):

- ``Depth`` is the water-column thickness (``rSurfC - rLowC``), not the sea-bed depth; it is
  kept under its own name and never used as a floor.
- Dry cells hold 0, not NaN; velocities on closed faces are set to 0 (NaN there is harmless).
- The ice draft is ``rSurfC`` when that file exists, else a SHELFICE topography file (named in
  ``data.shelfice`` or given as ``ice_draft_file``), else ``Geometry`` derives it from hFacC.
- Fields are written at different intervals (piglike: U/V/W 6-hourly, T/S daily): iterations
  are discovered per prefix from the file names and each group is opened on its own; THETA and
  SALT get their own ``time_tracer`` axis.
- The model wraps periodically in x and y; walls (solid first column/row) close the box. Open
  faces across the wrap are reported with a warning, since icenav treats the edges as walls.

Time is ``baseTime + iteration * deltaT`` in seconds (float64); deltaT comes from ``delta_t`` or
from MITgcm's ``data`` namelist in the folder.
"""

from __future__ import annotations

import glob
import re
import threading
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import dask
import dask.array as da
import numpy as np
import xarray as xr
import xmitgcm
from MITgcmutils import rdmds
from MITgcmutils.mnc import MNC, mnc_files
from xmitgcm.utils import parse_meta_file

from icenav.errors import CavityDataError
from icenav.ocean.cavity import Cavity
from icenav.ocean.files import zero_closed_faces
from icenav.ocean.fingerprint import RecordFiles
from icenav.ocean.grid import CURVILINEAR_VARIABLES, GEOMETRIES, CGrid
from icenav.ocean.projection import METRES_PER_DEGREE

#: Canonical name -> MDS file prefixes / field names that hold it (state output, diagnostics).
VELOCITY_ALIASES = {"U": ("U", "UVEL"), "V": ("V", "VVEL"), "W": ("W", "WVEL")}
TRACER_ALIASES = {"THETA": ("T", "THETA"), "SALT": ("S", "SALT")}
REQUIRED_GRID_FILES = ("XC", "YC", "XG", "YG", "RC", "RF", "DRF", "hFacC", "hFacW", "hFacS")
OPTIONAL_GRID_FILES = ("rSurfC", "rLowC", "Depth", "DXG", "DYG", "DXF", "DYF")
VERTICAL_GRID_FILES = ("RC", "RF", "DRF")

#: Relative tolerance when matching the grid spacings DXG/DYG against a geometry hypothesis
#: (covers float32 rounding and MITgcm's rSphere = 6370 km against EARTH_RADIUS_M).
GEOMETRY_SPACING_RTOL = 1e-2

#: ``PREFIX.<iteration>.data``, or one tile of it, ``PREFIX.<iteration>.XXX.YYY.data``.
_SNAPSHOT_FILE = re.compile(r"^(?P<prefix>.+)\.(?P<iteration>\d{10})(\.\d{3}\.\d{3})?\.data$")
_DIMS_RENAME = {"i": "XC", "i_g": "XG", "j": "YC", "j_g": "YG", "k": "Z", "k_l": "Zl"}
_DELTA_T_HELP = ("pass delta_t=... (CLI: --delta-t SECONDS), or put MITgcm's `data` namelist "
                 "(with deltaT) in the folder")


# ----------------------------------------------------------------------------- namelists
class Namelist(dict):
    """Parameters of a namelist file: lower-case name -> last value, as written (a ``dict``).

    Attributes:
        settings: every value written for each name, in file order (a name set twice with
            different values is reported by the typed readers below).
        where: the file the text came from (for messages).
    """

    def __init__(self, where: str = "namelist"):
        super().__init__()
        self.settings: dict[str, list[str]] = {}
        self.where = where


def _fault(where: str, message: str) -> CavityDataError:
    return CavityDataError(f"{where}: {message}")


def _strip_comments(text: str, where: str = "namelist") -> str:
    """Drop ``#`` and ``!`` comments (to the end of the line) that are not inside quotes.

    Raises:
        CavityDataError: a quote opened on a line is not closed on it (naming the line and the
            parameter it belongs to).
    """
    lines = []
    for number, line in enumerate(text.splitlines(), start=1):
        quote = None
        opened = 0
        for n, char in enumerate(line):
            if quote:
                quote = None if char == quote else quote
            elif char in "'\"":
                quote, opened = char, n
            elif char in "#!":
                line = line[:n]
                break
        if quote:
            names = re.findall(r"([A-Za-z_]\w*)\s*(?:\([^)]*\))?\s*=", line[:opened])
            key = f"{names[-1]} = " if names else ""
            raise _fault(where, f"line {number}: unterminated string {key}{line[opened:]!r} "
                                f"(expected a closing {quote} on the same line)")
        lines.append(line)
    return "\n".join(lines)


_ASSIGNMENT = re.compile(
    r"(?<![\w(%])(?P<name>[A-Za-z_]\w*)\s*(?:\([^)]*\))?\s*=\s*"
    r"(?P<value>'[^']*'|\"[^\"]*\"|[^,\s/&]+)"
)
_QUOTED = re.compile(r"'[^'\n]*'|\"[^\"\n]*\"")
_GROUP_MARK = re.compile(r"(?P<open>&(?!end\b)[A-Za-z_]\w*)|(?P<close>&end\b|&|\$end\b|/)",
                         re.IGNORECASE)


def _check_groups(text: str, where: str) -> None:
    """Every ``&NAME`` group is closed (``/``, ``&``, ``&end``) before the next opens."""
    unquoted = _QUOTED.sub(lambda m: " " * len(m[0]), text)
    opened = None
    for match in _GROUP_MARK.finditer(unquoted):
        line = unquoted.count("\n", 0, match.start()) + 1
        if match["open"]:
            if opened:
                raise _fault(where, f"namelist group {opened[0]} (line {opened[1]}) is not "
                                    f"closed before {match['open']} on line {line} (expected "
                                    "/ or &end or & at its end)")
            opened = (match["open"], line)
        else:
            opened = None
    if opened:
        raise _fault(where, f"namelist group {opened[0]} (line {opened[1]}) is never closed "
                            "(expected / or &end or & at its end; truncated file?)")


def parse_namelist(text: str, where: str = "namelist") -> Namelist:
    """Parameters of Fortran namelist text: lower-case name -> value, as written.

    Comments (``#``/``!``), group markers (``&PARM01``, ``/``, ``&end``) and repeat counts are
    tolerated; for a parameter set more than once the last setting wins, as in Fortran (all
    settings are kept in ``settings``). ``where`` names the file in messages.

    Raises:
        CavityDataError: an unterminated string or namelist group (naming ``where``).
    """
    stripped = _strip_comments(text, where)
    _check_groups(stripped, where)
    values = Namelist(where)
    for match in _ASSIGNMENT.finditer(stripped):
        name = match["name"].lower()
        values[name] = match["value"]
        values.settings.setdefault(name, []).append(match["value"])
    return values


def read_namelist_file(path: Path, expected: str) -> Namelist | None:
    """Parse namelist file ``path`` (None when absent); ``expected`` says what it should hold.

    Raises:
        CavityDataError: ``path`` is a directory or unreadable, binary or empty, or has an
            unterminated string or group.
    """
    if not path.exists() and not path.is_symlink():
        return None
    what = f"expected {expected}"
    if path.is_dir():
        raise _fault(str(path), f"is a directory, not a file ({what})")
    if not path.is_file():
        reason = "a dangling link" if path.is_symlink() else "not a regular file"
        raise _fault(str(path), f"is {reason} ({what})")
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise _fault(str(path), f"cannot be read ({error.strerror}; {what})") from None
    control = re.search(rb"[\x00-\x08\x0e-\x1f\x7f]", raw)
    if control:
        raise _fault(str(path), f"byte {control[0]!r} at offset {control.start()}: a binary "
                                f"file, not namelist text ({what})")
    text = raw.decode("utf-8", errors="replace")
    if not text.strip():
        raise _fault(str(path), f"is empty ({what})")
    return parse_namelist(text, str(path))


def _single_value(values: dict[str, str], name: str, where: str) -> str | None:
    settings = getattr(values, "settings", {}).get(name.lower(), [])
    if len(set(settings)) > 1:
        raise _fault(where, f"{name} is set {len(settings)} times with different values "
                            f"({', '.join(settings)}); expected one setting")
    return values.get(name.lower())


def namelist_float(values: dict[str, str], name: str, where: str) -> float | None:
    """A real parameter (Fortran ``d``/``e`` exponents, ``300.``, repeat counts ``3*300.``
    allowed), or None when absent.

    Raises:
        CavityDataError: not a finite real number, or set twice with different values.
    """
    raw = _single_value(values, name, where)
    if raw is None:
        return None
    text = raw.split("*")[-1]  # a repeat count "3*300." -> "300."
    expected = f"expected a real number, e.g. {name}=300."
    if "\ufffd" in raw:
        raise _fault(where, f"{name} = {raw!r} holds bytes that are not UTF-8 text ({expected})")
    if raw[:1] in "'\"":
        raise _fault(where, f"{name} = {raw} is a quoted string, not a number ({expected})")
    if not re.fullmatch(r"[+-]?(\d+\.?\d*|\.\d+)([dDeEqQ][+-]?\d+)?", text):
        kind = "not finite" if re.fullmatch(r"[+-]?(nan|inf(inity)?)", text, re.I) else \
            "not a number"
        raise _fault(where, f"{name} = {raw!r} is {kind} ({expected})")
    number = float(re.sub(r"[dDqQ]", "e", text))
    if not np.isfinite(number):
        raise _fault(where, f"{name} = {raw!r} overflows a float64 ({expected}, finite)")
    return number


def namelist_bool(values: dict[str, str], name: str, where: str = "namelist") -> bool | None:
    """A logical parameter (``.TRUE.``, ``T``, ``.false.``, ...), or None when absent.

    Raises:
        CavityDataError: not a Fortran logical.
    """
    raw = _single_value(values, name, where)
    if raw is None:
        return None
    if not re.fullmatch(r"\.?[tTfF]\w*\.?", raw):
        raise _fault(where, f"{name} = {raw!r} is not a logical (expected .TRUE. or .FALSE.)")
    return raw.strip(".").lower().startswith("t")


def namelist_string(values: dict[str, str], name: str) -> str | None:
    raw = values.get(name.lower())
    return None if raw is None else raw.strip("'\"").strip()


@dataclass(frozen=True)
class RunParameters:
    """What the MITgcm ``data`` namelist says about time and grid (None where it is silent).

    Attributes:
        delta_t: model time step behind the iteration numbers, s (deltaTClock, else deltaT,
            else deltaTtracer, else deltaTmom — MITgcm's own fallback order).
        base_time: model time of iteration 0, s.
        geometry: ``"cartesian"``/``"sphericalpolar"``/``"curvilinear"``, or the unsupported
            grid's name.
    """

    delta_t: float | None = None
    base_time: float = 0.0
    geometry: str | None = None


_DATA_EXPECTED = "MITgcm's main `data` namelist, e.g. &PARM03 deltaT=300., /"
_TIME_STEPS = ("deltaTClock", "deltaT", "deltaTtracer", "deltaTmom")


def read_run_parameters(folder: Path) -> RunParameters:
    """Parse ``folder/data`` (MITgcm's main namelist); empty parameters when it is absent.

    Raises:
        CavityDataError: naming ``data`` and the parameter at fault and what was expected (a
            time step that is not a positive finite number, a file that is no namelist).
    """
    path = folder / "data"
    values = read_namelist_file(path, _DATA_EXPECTED)
    if values is None:
        return RunParameters()
    where = str(path)
    steps = {name: namelist_float(values, name, where) for name in _TIME_STEPS}
    for name, step in steps.items():
        if step is not None and step < 0:
            raise _fault(where, f"{name} = {values[name.lower()]} is negative (expected the "
                                "model time step in seconds, > 0)")
    delta_t = next((step for step in steps.values() if step), None)
    zero = [name for name, step in steps.items() if step == 0]
    if delta_t is None and zero:
        raise _fault(where, f"{zero[0]} = {values[zero[0].lower()]} is zero (expected the "
                            "model time step in seconds, > 0)")
    geometry = "cartesian"  # MITgcm's default
    for flag, name in (("usingSphericalPolarGrid", "sphericalpolar"),
                       ("usingCurvilinearGrid", "curvilinear"),
                       ("usingCylindricalGrid", "cylindrical")):
        if namelist_bool(values, flag, where):
            geometry = name
    return RunParameters(
        delta_t=delta_t,
        base_time=namelist_float(values, "baseTime", where) or 0.0,
        geometry=geometry,
    )


# ----------------------------------------------------------------------------- .meta checks
@dataclass(frozen=True)
class MdsHeader:
    """The parts of an MDS ``.meta`` header that matter here, for a global file or for the
    tiles of one (``PREFIX.001.001.meta`` ..., as MITgcm writes with ``globalFiles=.FALSE.``).

    Attributes:
        sizes: global size per dimension in Fortran order (nx, ny[, nz]).
        dtype: big-endian element type of the ``.data`` file(s).
        nrecords: records (fields) in the file.
        fields: field names (``fldList``), or the file prefix when the header has none.
        tiled: whether the field is written as tiles.
    """

    sizes: tuple[int, ...]
    dtype: np.dtype
    nrecords: int
    fields: tuple[str, ...]
    tiled: bool = False


@dataclass(frozen=True)
class _Piece:
    """One ``.data``/``.meta`` pair: the global sizes and this file's index ranges."""

    meta: Path
    sizes: tuple[int, ...]
    start: tuple[int, ...]  # 0-based first index per dimension (Fortran order)
    stop: tuple[int, ...]  # one past the last
    dtype: np.dtype
    nrecords: int
    fields: tuple[str, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        """Size of this file per dimension (Fortran order)."""
        return tuple(b - a for a, b in zip(self.start, self.stop, strict=True))


def _read_piece(base: Path, prefix: str, expected: tuple[int, ...] | None, what: str,
                tile: bool) -> _Piece:
    """Parse ``base.meta``, check its global sizes against ``expected`` and that ``base.data``
    has the size it announces (a ``tile``: its dimList index ranges; else the global size)."""
    meta, data = base.with_name(base.name + ".meta"), base.with_name(base.name + ".data")
    for path in (data, meta):
        if path.is_dir():
            raise CavityDataError(f"{path}: is a directory, not a file (expected an MDS "
                                  ".data/.meta pair)")
        if not path.is_file():
            raise CavityDataError(f"{path}: file is missing (expected an MDS .data/.meta pair)")
    try:
        parsed = parse_meta_file(str(meta))
        rows = [tuple(int(v) for v in row) for row in parsed["dimList"]]
        sizes = tuple(row[0] for row in rows)
        start = tuple(row[1] - 1 if len(row) == 3 else 0 for row in rows)
        stop = tuple(row[2] if len(row) == 3 else row[0] for row in rows)
        dtype = np.dtype(parsed["dataprec"]).newbyteorder(">")
        nrecords = int(parsed["nrecords"])
    except Exception as exc:  # xmitgcm asserts/regex failures on a damaged header
        raise CavityDataError(
            f"{meta}: cannot parse the MDS header ({type(exc).__name__}: {exc}); expected "
            "nDims, dimList, dataprec and nrecords as MITgcm writes them"
        ) from exc
    if len(sizes) != parsed["nDims"]:
        raise CavityDataError(
            f"{meta}: nDims = {parsed['nDims']} but dimList has {len(sizes)} rows"
        )
    if expected is not None and sizes != expected:
        got, want = (" x ".join(map(str, s)) for s in (sizes, expected))
        raise CavityDataError(f"{meta}: dimList gives {got}, expected {want} ({what})")
    if not tile:
        start, stop = (0,) * len(sizes), sizes
    elif any(not 0 <= a < b <= n for a, b, n in zip(start, stop, sizes, strict=True)):
        ranges = [f"{a + 1}-{b}" for a, b in zip(start, stop, strict=True)]
        raise CavityDataError(f"{meta}: dimList index ranges {ranges} lie outside the global "
                              f"sizes {list(sizes)}")
    fields = tuple(parsed.get("fldList") or (prefix,))
    extent = [b - a for a, b in zip(start, stop, strict=True)]
    expected_bytes = int(np.prod(extent)) * nrecords * dtype.itemsize
    actual = data.stat().st_size
    if actual != expected_bytes:
        shape = " x ".join(str(s) for s in extent)
        raise CavityDataError(
            f"{data}: {actual} bytes, but {meta.name} announces {nrecords} record(s) of "
            f"{shape} {dtype.name} = {expected_bytes} bytes (truncated or overwritten file?)"
        )
    return _Piece(meta, sizes, start, stop, dtype, nrecords, fields)


def _tile_bases(base: Path) -> list[Path]:
    """The tiles ``base.XXX.YYY`` of an MDS file written per tile, when there is no global
    file ``base.data``/``base.meta``; else []."""
    if any(base.with_name(base.name + suffix).exists() for suffix in (".data", ".meta")):
        return []
    pattern = glob.escape(base.name) + ".[0-9][0-9][0-9].[0-9][0-9][0-9].meta"
    return sorted(m.with_name(m.name[:-len(".meta")]) for m in base.parent.glob(pattern))


def _check_tiles(base: Path, pieces: list[_Piece]) -> None:
    """Tiles of one field agree on their header and shape (MITgcm writes sNx x sNy tiles)
    and cover the horizontal grid exactly once."""
    first = pieces[0]
    for piece in pieces[1:]:
        for what in ("sizes", "dtype", "nrecords", "fields", "shape"):
            if getattr(piece, what) != getattr(first, what):
                raise CavityDataError(
                    f"{piece.meta}: {what} {getattr(piece, what)} differ from "
                    f"{first.meta.name}'s {getattr(first, what)} (tiles of one field must agree)")
    if len(first.sizes) < 2:
        return
    nx, ny = first.sizes[:2]
    cover = np.zeros((ny, nx), dtype=np.int64)
    for piece in pieces:
        if piece.start[2:] != (0,) * (len(first.sizes) - 2) or piece.stop[2:] != first.sizes[2:]:
            raise CavityDataError(f"{piece.meta}: a tile must hold every level "
                                  f"(dimList rows 3+ from 1 to {list(first.sizes[2:])})")
        cover[piece.start[1]:piece.stop[1], piece.start[0]:piece.stop[0]] += 1
    for wrong, problem in ((cover == 0, "no tile covers"), (cover > 1, "tiles overlap at")):
        cells = np.argwhere(wrong)
        if cells.size:
            j, i = (int(v) + 1 for v in cells[0])
            raise CavityDataError(
                f"{base}.*.*.meta: {problem} {len(cells)} cell(s) of the {nx} x {ny} grid, "
                f"the first at i = {i}, j = {j} (1-based; a lost or extra tile file?)")


def read_header(base: Path, expected: tuple[int, ...] | None = None,
                what: str = "") -> MdsHeader:
    """Parse ``base.meta`` (or, for a field written per tile, every ``base.XXX.YYY.meta``),
    check the global dimList against ``expected`` sizes (nx, ny[, nz]; ``what`` says where
    they come from), that the tiles agree and cover the grid once, and that each ``.data``
    file has the size its header announces."""
    prefix = base.name.split(".")[0]
    tiles = _tile_bases(base)
    pieces = [_read_piece(b, prefix, expected, what, bool(tiles)) for b in tiles or [base]]
    if tiles:
        _check_tiles(base, pieces)
    first = pieces[0]
    return MdsHeader(sizes=first.sizes, dtype=first.dtype, nrecords=first.nrecords,
                     fields=first.fields, tiled=bool(tiles))


def read_mds_record(base: Path, record: int | None = None,
                    dtype: np.dtype | None = None) -> np.ndarray:
    """The array of MDS file ``base`` (global or tiled; MITgcmutils' ``rdmds`` assembles the
    tiles), C order (nz, ny, nx) or (ny, nx): every record, or record ``record`` alone; as
    ``dtype`` (default: the file's precision, native byte order)."""
    with warnings.catch_warnings():  # rdmds leaves each .meta file to the garbage collector
        warnings.simplefilter("ignore", ResourceWarning)
        values = rdmds(glob.escape(str(base)), rec=record, astype=None)
    return np.ascontiguousarray(values, dtype=dtype or values.dtype.newbyteorder("="))


# ----------------------------------------------------------------------------- grid
@dataclass(frozen=True)
class _MdsGrid:
    """The grid arrays under their MDS names and shapes (float64, C order; vertical ones 1-D),
    and the file each came from (relative to the run folder), whatever the output format."""

    nx: int
    ny: int
    nz: int
    arrays: dict[str, np.ndarray]
    origin: dict[str, str]


def _optional_grid_files(folder: Path) -> list[str]:
    return [name for name in OPTIONAL_GRID_FILES
            if (folder / f"{name}.data").is_file() or _tile_bases(folder / name)]


def _read_grid(folder: Path) -> _MdsGrid:
    """Read and check the grid files, global or tiled (shapes against XC and RC)."""
    for name in REQUIRED_GRID_FILES:
        for suffix in (".data", ".meta"):
            if not (folder / f"{name}{suffix}").is_file() and not _tile_bases(folder / name):
                raise CavityDataError(
                    f"{folder / name}{suffix}: required grid file is missing (MITgcm writes "
                    "it at start-up; copy it next to the snapshot files)"
                )
    xc_header = read_header(folder / "XC")
    rc_header = read_header(folder / "RC")
    if len(xc_header.sizes) != 2:
        raise CavityDataError(f"{folder / 'XC'}.meta: expected a 2-D (nx x ny) grid file")
    nx, ny = xc_header.sizes
    if len(rc_header.sizes) != 3 or rc_header.sizes[:2] != (1, 1):
        raise CavityDataError(f"{folder / 'RC'}.meta: expected dimList 1 x 1 x nz")
    nz = rc_header.sizes[2]
    where = "from XC.meta and RC.meta"
    expected = {"RC": (1, 1, nz), "RF": (1, 1, nz + 1), "DRF": (1, 1, nz),
                "hFacC": (nx, ny, nz), "hFacW": (nx, ny, nz), "hFacS": (nx, ny, nz)}
    arrays = {}
    for name in (*REQUIRED_GRID_FILES, *_optional_grid_files(folder)):
        base = folder / name
        read_header(base, expected.get(name, (nx, ny)), where)
        values = read_mds_record(base, dtype=np.dtype(np.float64))
        arrays[name] = values.ravel() if name in VERTICAL_GRID_FILES else values
    return _MdsGrid(nx=nx, ny=ny, nz=nz, arrays=arrays,
                    origin={name: f"{name}.data" for name in arrays})


def _spread_along(values: np.ndarray, axis: int) -> float:
    """How far a 2-D grid coordinate varies along ``axis``, as a fraction of its smallest step
    across it (0 for a rectilinear grid's coordinate)."""
    line = values.take(0, axis=axis)
    scale = np.abs(np.diff(line)).min() if line.size > 1 else 1.0
    spread = float(np.ptp(values, axis=axis).max())
    return spread / scale if scale > 0 else (0.0 if spread == 0 else np.inf)


def _is_curvilinear(a: dict[str, np.ndarray]) -> bool:
    return any(_spread_along(a[name], axis) > 1e-3
               for name, axis in (("XC", 0), ("XG", 0), ("YC", 1), ("YG", 1)))


def _rectilinear_axis(values: np.ndarray, axis: int, name: str, folder: Path,
                      geometry: str) -> np.ndarray:
    """The 1-D coordinate of a 2-D grid file that must be constant along ``axis``."""
    if _spread_along(values, axis) > 1e-3:
        varying = "j (y)" if axis == 0 else "i (x)"
        raise CavityDataError(
            f"{folder / name}.data: {name} varies along {varying}, so the grid is curvilinear, "
            f"not {geometry}: set usingCurvilinearGrid = .TRUE. in the data namelist or pass "
            "geometry='curvilinear'"
        )
    return values.take(0, axis=axis)


def _east_edge(centres: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Cell widths from the faces, the last one closed by mirroring the last face at its centre."""
    return np.diff(np.append(faces, 2 * centres[-1] - faces[-1]))


def detect_geometry(grid: _MdsGrid, folder: Path) -> str:
    """Cartesian, spherical-polar or curvilinear, from the grid files alone.

    Coordinates that vary along both grid axes mean a curvilinear grid. Otherwise the spacings
    DXG/DYG (metres) decide: on a Cartesian grid they equal the coordinate differences, on a
    spherical-polar one ``R cos(lat) dlon`` and ``R dlat``. Without them, coordinates outside
    the range of degrees mean metres; otherwise the geometry must be given.
    """
    a = grid.arrays
    if _is_curvilinear(a):
        return "curvilinear"
    xc, yc = a["XC"][0], a["YC"][:, 0]
    xg, yg = a["XG"][0], a["YG"][:, 0]
    dx, dy = _east_edge(xc, xg), _east_edge(yc, yg)
    looks_like_degrees = (np.all(np.abs(np.concatenate([yc, yg])) < 90)
                          and np.ptp(np.concatenate([xc, xg])) <= 360)
    if not looks_like_degrees:
        return "cartesian"
    hypotheses = {  # expected DXG (south faces, ny x nx) and DYG (west faces, ny x nx)
        "cartesian": (dx[None, :], dy[:, None]),
        "sphericalpolar": (METRES_PER_DEGREE * np.cos(np.radians(yg))[:, None] * dx[None, :],
                           METRES_PER_DEGREE * dy[:, None]),
    }
    spacings = [(name, a[name]) for name in ("DXG", "DYG") if name in a]
    matches = [
        geometry for geometry, expected in hypotheses.items()
        if all(np.allclose(values, np.broadcast_to(expected[n == "DYG"], values.shape),
                           rtol=GEOMETRY_SPACING_RTOL) for n, values in spacings)
    ]
    if spacings and len(matches) == 1:
        return matches[0]
    raise CavityDataError(
        f"{folder}: cannot tell whether the grid is Cartesian or spherical-polar (coordinates "
        "look like degrees, and DXG/DYG do not decide); pass geometry='cartesian' or "
        "'sphericalpolar', or put MITgcm's `data` namelist in the folder"
    )


def _resolve_geometry(argument: str | None, run: RunParameters, grid: _MdsGrid,
                      folder: Path) -> str:
    if argument is not None and argument not in GEOMETRIES:
        raise ValueError(f"geometry={argument!r}; allowed: {', '.join(GEOMETRIES)}")
    if run.geometry is not None and run.geometry not in GEOMETRIES:
        raise CavityDataError(
            f"{folder / 'data'}: the run uses a {run.geometry} grid, which icenav does not "
            "support (it reads Cartesian, spherical-polar and curvilinear grids)"
        )
    if argument is not None and run.geometry is not None and argument != run.geometry:
        raise CavityDataError(
            f"{folder / 'data'}: the namelist says the grid is {run.geometry}, but "
            f"geometry={argument!r} was given"
        )
    return argument or run.geometry or detect_geometry(grid, folder)


# ----------------------------------------------------------------------------- snapshots
def _snapshot_iterations(folder: Path) -> dict[str, list[int]]:
    """Iterations per file prefix, from ``PREFIX.<iteration>.data`` names (global or tiled)."""
    found: dict[str, set[int]] = {}
    for entry in folder.iterdir():
        match = _SNAPSHOT_FILE.match(entry.name)
        if match:
            found.setdefault(match["prefix"], set()).add(int(match["iteration"]))
    return {p: sorted(its) for p, its in found.items()}


def _fields_of(folder: Path, prefix: str, iteration: int) -> tuple[str, ...]:
    return read_header(folder / f"{prefix}.{iteration:010d}").fields


@dataclass(frozen=True)
class _Group:
    """File prefixes opened together at the same iterations."""

    prefixes: tuple[str, ...]
    iterations: tuple[int, ...]
    fields: dict[str, str]  # canonical name -> field name in the files


def _find_fields(folder: Path, available: dict[str, list[int]], prefixes: Sequence[str] | None
                 ) -> dict[str, tuple[str, str]]:
    """Canonical name -> (file prefix, field name) for the velocities and tracers found."""
    aliases = {**VELOCITY_ALIASES, **TRACER_ALIASES}
    located: dict[str, tuple[str, str]] = {}
    if prefixes is None:
        for canonical, names in aliases.items():
            for name in names:
                if name in available:
                    located[canonical] = (name, name)
                    break
    else:
        for prefix in prefixes:
            if prefix not in available:
                raise CavityDataError(
                    f"{folder}: no snapshot files {prefix}.<iteration>.data (prefixes found: "
                    f"{', '.join(sorted(available)) or 'none'})"
                )
            for field in _fields_of(folder, prefix, available[prefix][0]):
                for canonical, names in aliases.items():
                    if field in names and canonical not in located:
                        located[canonical] = (prefix, field)
    missing = [c for c in VELOCITY_ALIASES if c not in located]
    if missing:
        looked = "; ".join(f"{c}: {' or '.join(VELOCITY_ALIASES[c])}" for c in missing)
        raise CavityDataError(
            f"{folder}: no snapshot files for velocity {', '.join(missing)} (looked for "
            f"{looked}.<10-digit iteration>.data; prefixes found: "
            f"{', '.join(sorted(available)) or 'none'})"
        )
    return located


def _velocity_group(folder: Path, located: dict[str, tuple[str, str]],
                    available: dict[str, list[int]], iters: Iterable[int] | None) -> _Group:
    prefixes = tuple(dict.fromkeys(located[c][0] for c in VELOCITY_ALIASES))
    sets = {p: set(available[p]) for p in prefixes}
    if iters is not None:
        wanted = sorted({int(i) for i in iters})
        if not wanted:
            raise ValueError("iters is empty; give at least one iteration number")
        for p in prefixes:
            absent = [i for i in wanted if i not in sets[p]]
            if absent:
                raise CavityDataError(
                    f"{folder}: no {p}.<iteration>.data for requested iteration(s) "
                    f"{absent[:5]}{' ...' if len(absent) > 5 else ''}"
                )
    else:
        union = set().union(*sets.values())
        for p in prefixes:
            absent = sorted(union - sets[p])
            if absent:
                others = ", ".join(q for q in prefixes if absent[0] in sets[q])
                raise CavityDataError(
                    f"{folder / f'{p}.{absent[0]:010d}.data'}: missing, although there are "
                    f"{others} files at iteration {absent[0]}; velocity files disagree: "
                    f"{p}.<iteration>.data is missing at iteration(s) "
                    f"{absent[:5]}{' ...' if len(absent) > 5 else ''} where other velocity "
                    "components exist (pass iters=[...] to read a common subset)"
                )
        wanted = sorted(union)
        _check_no_gap(folder, prefixes, wanted)
    fields = {c: located[c][1] for c in VELOCITY_ALIASES}
    for c in TRACER_ALIASES:
        if c in located and located[c][0] in prefixes:
            fields[c] = located[c][1]
    return _Group(prefixes=prefixes, iterations=tuple(wanted), fields=fields)


def _check_no_gap(folder: Path, prefixes: tuple[str, ...], iterations: list[int],
                  file_name: str = "{prefix}.{it:010d}.data") -> None:
    """Snapshots written every ``d`` iterations with some missing in between (a lost file):
    an error naming the first missing file (``file_name`` of the first prefix and iteration).
    Irregular output that is no multiple of one step is left alone."""
    steps = np.diff(iterations)
    if steps.size < 2 or np.all(steps == steps[0]):
        return
    step = int(steps.min())
    if step <= 0 or np.any(steps % step):
        return
    k = int(np.argmax(steps > step))
    gap = list(range(iterations[k] + step, iterations[k + 1], step))
    first = folder / file_name.format(prefix=prefixes[0], it=gap[0])
    listed = ", ".join(map(str, gap[:5])) + (" ..." if len(gap) > 5 else "")
    raise CavityDataError(
        f"{first}: missing ({', '.join(prefixes)} snapshots are every {step} iterations, but "
        f"none is at iteration(s) {listed}, between {iterations[k]} and {iterations[k + 1]}): "
        "a lost snapshot? Restore it, or remove the snapshots on one side of the gap (in "
        "Python: pass iters=[...] to read an irregular subset)"
    )


def _tracer_group(located: dict[str, tuple[str, str]], available: dict[str, list[int]],
                  velocity: _Group) -> _Group | None:
    names = [c for c in TRACER_ALIASES if c in located and located[c][0] not in velocity.prefixes]
    if not names:
        return None
    prefixes = tuple(dict.fromkeys(located[c][0] for c in names))
    first, last = velocity.iterations[0], velocity.iterations[-1]
    common = set.intersection(*(set(available[p]) for p in prefixes))
    iterations = tuple(i for i in sorted(common) if first <= i <= last)
    skipped = set().union(*(set(available[p]) for p in prefixes)) - common
    if skipped:
        warnings.warn(
            f"tracer files {', '.join(prefixes)} are not all present at {len(skipped)} "
            "iteration(s); only iterations where all of them exist are read",
            stacklevel=3,
        )
    if not iterations:
        return None
    return _Group(prefixes=prefixes, iterations=iterations,
                  fields={c: located[c][1] for c in names})


def _check_snapshot_files(folder: Path, group: _Group, grid: _MdsGrid) -> bool:
    """Every file of the group exists, has a sane header and the size that header announces;
    returns whether any of them is written as tiles."""
    expected = (grid.nx, grid.ny, grid.nz)
    tiled = False
    for prefix in group.prefixes:
        first = None
        for iteration in group.iterations:
            base = folder / f"{prefix}.{iteration:010d}"
            header = read_header(base, expected, "nx x ny x nz of the grid files")
            tiled |= header.tiled
            if first is None:
                first = header.fields
            elif header.fields != first:
                raise CavityDataError(
                    f"{base}.meta: fields {list(header.fields)} differ from the first "
                    f"{prefix} file's {list(first)}"
                )
    return tiled


def _open_group(folder: Path, group: _Group, grid: _MdsGrid, geometry: str,
                delta_t: float) -> xr.Dataset:
    """Open a group of global files lazily with xmitgcm (one dask chunk per file) and rename
    to MITgcm names."""
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Couldn't find available_diagnostics")
            ds = xmitgcm.open_mdsdataset(
                str(folder), prefix=list(group.prefixes), iters=list(group.iterations),
                delta_t=delta_t, read_grid=False, swap_dims=False, geometry=geometry,
                nx=grid.nx, ny=grid.ny, nz=grid.nz, ignore_unknown_vars=True,
            )
    except Exception as exc:
        raise CavityDataError(
            f"{folder}: xmitgcm could not read {', '.join(group.prefixes)} at "
            f"{len(group.iterations)} iteration(s) ({type(exc).__name__}: {exc})"
        ) from exc
    for canonical, field in group.fields.items():
        if field not in ds:
            raise CavityDataError(
                f"{folder}: xmitgcm found no variable {field!r} (for {canonical}) in "
                f"{', '.join(group.prefixes)} files"
            )
    return ds.rename({d: n for d, n in _DIMS_RENAME.items() if d in ds.dims})


#: Dimensions of a snapshot field on the C-grid (tracers at cell centres).
_STAGGERED_DIMS = {"U": ("Z", "YC", "XG"), "V": ("Z", "YG", "XC"), "W": ("Zl", "YC", "XC")}


def _open_tiled_group(folder: Path, group: _Group, grid: _MdsGrid) -> dict[str, xr.DataArray]:
    """Open a group of which some files are written as tiles: one dask chunk per snapshot
    file, assembled from its tiles by MITgcmutils' ``rdmds`` when computed (xmitgcm does not
    read tiles). Field name -> (time, level, y, x) array without coordinates."""
    shape = (grid.nz, grid.ny, grid.nx)
    located: dict[str, tuple[str, int, np.dtype]] = {}
    for prefix in group.prefixes:
        header = read_header(folder / f"{prefix}.{group.iterations[0]:010d}")
        for record, field in enumerate(header.fields):
            located.setdefault(field, (prefix, record, header.dtype.newbyteorder("=")))
    load = dask.delayed(read_mds_record, pure=True)
    opened = {}
    for canonical, field in group.fields.items():
        prefix, record, dtype = located[field]
        snapshots = [da.from_delayed(load(folder / f"{prefix}.{it:010d}", record, dtype),
                                     shape, dtype) for it in group.iterations]
        opened[field] = xr.DataArray(da.stack(snapshots),
                                     dims=("time", *_STAGGERED_DIMS.get(canonical,
                                                                        ("Z", "YC", "XC"))))
    return opened


# ----------------------------------------------------------------------------- ice draft
def read_ice_draft_file(path: Path, ny: int, nx: int) -> np.ndarray:
    """A raw SHELFICE topography file: big-endian float64 or float32 (ny, nx), z of the ice base
    in metres (negative downward); the element size is told from the file size."""
    if not path.is_file():
        raise CavityDataError(f"{path}: ice-draft file is missing")
    size = path.stat().st_size
    for dtype in (">f8", ">f4"):
        if size == ny * nx * np.dtype(dtype).itemsize:
            return np.fromfile(path, dtype=dtype).astype(np.float64).reshape(ny, nx)
    raise CavityDataError(
        f"{path}: {size} bytes; an ice-draft file must hold {ny} x {nx} big-endian float64 "
        f"({ny * nx * 8} bytes) or float32 ({ny * nx * 4} bytes) values"
    )


def _ice_draft_file(folder: Path, explicit: str | Path | None) -> Path | None:
    if explicit is not None:
        path = Path(explicit)
        return path if path.is_absolute() else folder / path
    namelist = folder / "data.shelfice"
    values = read_namelist_file(namelist, "MITgcm's SHELFICE namelist, e.g. &SHELFICE_PARM01 "
                                          "SHELFICEtopoFile='icetopo.bin', /")
    if values is None:
        return None
    _single_value(values, "SHELFICEtopoFile", str(namelist))
    name = namelist_string(values, "SHELFICEtopoFile")
    if not name:
        return None
    path = folder / name
    if path.exists() and not path.is_file():
        raise CavityDataError(f"{path}: SHELFICEtopoFile of {namelist} is not a regular file "
                              "(expected the raw ice-draft file)")
    if not path.is_file():
        warnings.warn(f"{namelist}: SHELFICEtopoFile {name!r} is not in {folder}; the ice "
                      "draft is derived from hFacC", stacklevel=3)
        return None
    return path


def _draft_from_file(path: Path, grid: CGrid) -> np.ndarray:
    """rSurfC from a topography file: the draft in water columns, 0 in dry ones.

    The input draft is what the model was given; MITgcm then rounds partial cells to at least
    hFacMin, so its effective draft (the rSurfC it would write) can differ by up to
    hFacMin * drF. A draft that does not fall within the top wet cell's level (a wrong or
    transposed file) is an error.
    """
    _, ny, nx = grid.shape
    draft = read_ice_draft_file(path, ny, nx)
    wet_cells = grid.hfac_c > 0
    wet = wet_cells.any(axis=0)
    k_top = np.argmax(wet_cells, axis=0)
    top, bottom = grid.zf[k_top], grid.zf[k_top + 1]
    tolerance = 0.5 * grid.drf[k_top]
    bad = wet & ((draft > top + tolerance) | (draft < bottom - tolerance) | ~np.isfinite(draft))
    if bad.any():
        j, i = np.argwhere(bad)[0]
        raise CavityDataError(
            f"{path}: ice draft {draft[j, i]!r} m at column (j, i) = ({j}, {i}) does not lie in "
            f"that column's top wet cell ({bottom[j, i]:g} to {top[j, i]:g} m from hFacC); "
            f"expected z of the ice base (negative, metres) on the {ny} x {nx} model grid"
        )
    return np.where(wet, np.minimum(draft, 0.0), 0.0)


# ----------------------------------------------------------------------------- assembly
def _warn_periodic_openings(hfac_w: np.ndarray, hfac_s: np.ndarray, folder: Path) -> None:
    open_x = int((hfac_w[:, :, 0] > 0).sum())
    open_y = int((hfac_s[:, 0, :] > 0).sum())
    if open_x or open_y:
        warnings.warn(
            f"{folder}: the model wraps periodically and {open_x} west faces of the first "
            f"column and {open_y} south faces of the first row are open; icenav treats the "
            "domain edges as walls, so flow across the wrap is not followed",
            stacklevel=3,
        )


@dataclass(frozen=True)
class _Snapshots:
    """The record of one output format: canonical name -> (time, level, y, x) lazy array
    without coordinates, time axis -> (iterations, seconds), and the format's attributes."""

    fields: dict[str, xr.DataArray]
    times: dict[str, tuple[np.ndarray, np.ndarray]]
    attrs: dict[str, str | float]


def _mds_snapshots(folder: Path, grid_files: _MdsGrid, geometry: str, delta_t: float,
                   run: RunParameters, prefix: Sequence[str] | None,
                   iters: Iterable[int] | None) -> _Snapshots:
    """The velocity (and tracer) snapshots of MDS output, global or tiled."""
    available = _snapshot_iterations(folder)
    located = _find_fields(folder, available, prefix)
    velocity_group = _velocity_group(folder, located, available, iters)
    tracer_group = _tracer_group(located, available, velocity_group)
    groups = [g for g in (velocity_group, tracer_group) if g is not None]
    tiled = [_check_snapshot_files(folder, group, grid_files) for group in groups]
    fields: dict[str, xr.DataArray] = {}
    times: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for group, time_dim, in_tiles in zip(groups, ("time", "time_tracer"), tiled, strict=False):
        opened = (_open_tiled_group(folder, group, grid_files) if in_tiles else
                  _open_group(folder, group, grid_files, geometry, delta_t))
        iterations = np.asarray(group.iterations, dtype=np.int64)
        times[time_dim] = (iterations, run.base_time + iterations * delta_t)
        for canonical, field in group.fields.items():
            values = opened[field].drop_vars(list(opened[field].coords))
            if canonical in TRACER_ALIASES:  # own axis, even when written with the velocities
                times["time_tracer"] = times[time_dim]
                values = values.rename(time="time_tracer")
            fields[canonical] = values.astype(values.dtype.newbyteorder("="))
    return _Snapshots(fields, times, {
        "mitgcm_output": "mds",
        "mitgcm_velocity_prefixes": ",".join(velocity_group.prefixes),
        "mitgcm_tracer_prefixes": ",".join(() if tracer_group is None else tracer_group.prefixes),
    })


# ----------------------------------------------------------------------------- mnc output
#: mnc file names: ``grid.t001.nc`` and ``state.<10-digit iteration>.t001.nc``, one per tile.
_MNC_FILE = re.compile(r"^(?P<kind>grid|state)\.(?:(?P<iteration>\d{10})\.)?t\d{3}\.nc$")
#: mnc grid variable -> (MDS name, the part of the mnc array that the MDS file holds: mnc
#: stores every face, Xp1 = nx + 1 and Yp1 = ny + 1, MDS the west and south ones).
_MNC_GRID = {
    "XC": ("XC", np.s_[...]), "YC": ("YC", np.s_[...]),
    "XG": ("XG", np.s_[:-1, :-1]), "YG": ("YG", np.s_[:-1, :-1]),
    "RC": ("RC", np.s_[...]), "RF": ("RF", np.s_[...]), "drF": ("DRF", np.s_[...]),
    "HFacC": ("hFacC", np.s_[...]), "HFacW": ("hFacW", np.s_[..., :-1]),
    "HFacS": ("hFacS", np.s_[..., :-1, :]),
    "Ro_surf": ("rSurfC", np.s_[...]), "R_low": ("rLowC", np.s_[...]),
    "Depth": ("Depth", np.s_[...]), "dxG": ("DXG", np.s_[:-1, :]), "dyG": ("DYG", np.s_[:, :-1]),
    "dxF": ("DXF", np.s_[...]), "dyF": ("DYF", np.s_[...]),
}
_MNC_REQUIRED = ("XC", "YC", "XG", "YG", "RC", "RF", "drF", "HFacC", "HFacW", "HFacS")
#: canonical name -> (mnc state variable, the part of one snapshot the MDS file holds).
_MNC_STATE = {"U": ("U", np.s_[..., :-1]), "V": ("V", np.s_[..., :-1, :]), "W": ("W", np.s_[...]),
              "THETA": ("Temp", np.s_[...]), "SALT": ("S", np.s_[...])}
#: Held while a tile set is opened or closed. Opening builds numpy record dtypes from
#: strings such as ``"(36, 5, 25)>f4"``, which numpy parses with ``ast.literal_eval``; on
#: CPython 3.11 two threads building ASTs at once (dask reads snapshots on a thread pool) can
#: fail with "SystemError: AST constructor recursion depth mismatch" (python/cpython#106905);
#: and ``warnings.catch_warnings`` around both is not thread-safe either.
_MNC_LOCK = threading.Lock()


def _mnc(pattern: str, files: Sequence[Path]) -> MNC:
    """The tile files ``files`` (glob ``pattern``) opened as one global set by MITgcmutils'
    ``mnc_files`` (one thread at a time: ``_MNC_LOCK``), checked: every tile of the
    model's nSx·nPx × nSy·nPy is there once."""
    try:
        with _MNC_LOCK, warnings.catch_warnings():
            warnings.simplefilter("ignore", ResourceWarning)
            opened = mnc_files(pattern)
    except Exception as exc:
        raise CavityDataError(
            f"{files[0].parent}: cannot read the mnc NetCDF files {files[0].name} ... "
            f"({len(files)} tile file(s); {type(exc).__name__}: {exc}); expected NetCDF-3 "
            "files with MITgcm's global attributes (tile_number, sNx, sNy, nSx, nPx, Nx, ...)"
        ) from exc
    tiles = sorted(int(nc.tile_number) for nc in opened.nc)
    expected = opened.nSx * opened.nPx * opened.nSy * opened.nPy
    if tiles != list(range(1, expected + 1)):
        opened.close()
        missing = sorted(set(range(1, expected + 1)) - set(tiles))
        raise CavityDataError(
            f"{files[0].parent}: the mnc files {files[0].name} ... hold tiles {tiles[:8]}"
            f"{' ...' if len(tiles) > 8 else ''} but the model has {expected} (missing: "
            f"{missing[:8]}); a lost or extra tile file?")
    return opened


def _read_mnc(pattern: str, files: Sequence[Path], name: str, record: int | None,
              part: tuple) -> np.ndarray:
    """Variable ``name`` of a tile set assembled to the global grid (record ``record`` of
    its time axis, or all of it), cut to ``part``, C order, native byte order."""
    opened = _mnc(pattern, files)
    try:
        variable = opened.variables[name]
        values = np.array(variable[:] if record is None else variable[record])[part]
    finally:
        with _MNC_LOCK, warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            opened.close()
    return np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("="))


@dataclass(frozen=True)
class _MncOutput:
    """MITgcm's mnc NetCDF output in a run folder: one file per tile (``grid.t001.nc`` ...,
    ``state.<iteration>.t001.nc`` ...), in the folder itself or in its ``mnc_*`` sub-folders
    (one per process), a new state set every so many iterations, each holding the
    snapshots from its iteration on along its record axis ``T`` (model time, s).

    The grid is read once and mapped to the MDS names and shapes (``_MNC_GRID``: ``HFacC``
    → hFacC, ``Ro_surf`` → rSurfC, ``R_low`` → rLowC, the east/north faces dropped); U, V, W,
    Temp and S of every snapshot are read lazily, one dask chunk each, assembled from the
    tiles by MITgcmutils' ``mnc_files``.
    """

    folder: Path
    grid_files: tuple[Path, ...]
    state_sets: dict[int, tuple[Path, ...]]  # first iteration -> tile files

    @classmethod
    def find(cls, folder: Path) -> _MncOutput | None:
        """The mnc output of ``folder``, or None when it holds MDS grid files or no mnc grid."""
        if (folder / "XC.meta").exists() or _tile_bases(folder / "XC"):
            return None
        grids: list[Path] = []
        states: dict[int, list[Path]] = {}
        for path in (*folder.glob("*.nc"), *folder.glob("*/*.nc")):
            match = _MNC_FILE.match(path.name)
            if match and match["kind"] == "grid":
                grids.append(path)
            elif match and match["iteration"] is not None:
                states.setdefault(int(match["iteration"]), []).append(path)
        if not grids:
            return None
        return cls(folder, tuple(sorted(grids)),
                   {it: tuple(sorted(paths)) for it, paths in sorted(states.items())})

    def _pattern(self, files: Sequence[Path]) -> str:
        """A glob pattern matching exactly ``files`` (all in the folder, or all one level
        below it)."""
        name = files[0].name
        stem = name[:name.rindex(".t") + 2]
        parents = {p.parent for p in files}
        if parents == {self.folder}:
            where = glob.escape(str(self.folder))
        elif all(p.parent.parent == self.folder for p in files):
            where = glob.escape(str(self.folder)) + "/*"
        else:
            raise CavityDataError(f"{self.folder}: the mnc files {name} ... lie in nested "
                                  "folders; expected them in the run folder or its mnc_* folders")
        return f"{where}/{glob.escape(stem)}[0-9][0-9][0-9].nc"

    def grid(self) -> _MdsGrid:
        pattern = self._pattern(self.grid_files)
        opened = _mnc(pattern, self.grid_files)
        try:
            present = set(opened.variables)
            nx, ny, nz = int(opened.Nx), int(opened.Ny), int(opened.Nr)
        finally:
            opened.close()
        missing = [name for name in _MNC_REQUIRED if name not in present]
        if missing:
            raise CavityDataError(f"{self.grid_files[0]}: mnc grid variable(s) "
                                  f"{', '.join(missing)} missing (MITgcm writes them at start-up)")
        arrays, origin = {}, {}
        for name, (mds_name, part) in _MNC_GRID.items():
            if name in present:
                values = _read_mnc(pattern, self.grid_files, name, None, part)
                arrays[mds_name] = values.astype(np.float64)
                origin[mds_name] = f"{self.grid_files[0].relative_to(self.folder)} ({name})"
        expected = {"XC": (ny, nx), "RC": (nz,), "RF": (nz + 1,), "hFacC": (nz, ny, nx),
                    "hFacW": (nz, ny, nx), "hFacS": (nz, ny, nx)}
        for mds_name, shape in expected.items():
            if arrays[mds_name].shape != shape:
                raise CavityDataError(
                    f"{self.folder / origin[mds_name]}: shape {arrays[mds_name].shape}, "
                    f"expected {shape} (Nx = {nx}, Ny = {ny}, Nr = {nz} of the global attributes)")
        return _MdsGrid(nx=nx, ny=ny, nz=nz, arrays=arrays, origin=origin)

    def snapshots(self, grid: _MdsGrid, iters: Iterable[int] | None) -> _Snapshots:
        if not self.state_sets:
            raise CavityDataError(f"{self.folder}: mnc grid files but no state.<iteration>."
                                  "t001.nc files (the velocity snapshots)")
        wanted = None if iters is None else {int(i) for i in iters}
        load = dask.delayed(_read_mnc, pure=True)
        parts: dict[str, list] = {}
        iterations, seconds = [], []
        for files in self.state_sets.values():
            pattern = self._pattern(files)
            opened = _mnc(pattern, files)
            try:
                present = set(opened.variables)
                absent = [_MNC_STATE[c][0] for c in VELOCITY_ALIASES
                          if _MNC_STATE[c][0] not in present]
                if absent or "T" not in present or "iter" not in present:
                    raise CavityDataError(
                        f"{files[0]}: mnc state variable(s) {', '.join(absent or ['T', 'iter'])}"
                        " missing (expected U, V, W on the record axis T, with iter)")
                found = np.asarray(opened.variables["iter"][:], dtype=np.int64)
                times = np.asarray(opened.variables["T"][:], dtype=np.float64)
                dtypes = {c: np.dtype(opened.variables[name].dtype).newbyteorder("=")
                          for c, (name, _) in _MNC_STATE.items() if name in present}
            finally:
                opened.close()
            for record, (iteration, time) in enumerate(zip(found, times, strict=True)):
                if wanted is not None and iteration not in wanted:
                    continue
                iterations.append(int(iteration))
                seconds.append(float(time))
                for canonical, dtype in dtypes.items():
                    name, part = _MNC_STATE[canonical]
                    shape = (grid.nz, grid.ny, grid.nx)
                    parts.setdefault(canonical, []).append(da.from_delayed(
                        load(pattern, files, name, record, part), shape, dtype))
        if wanted is not None and sorted(wanted) != sorted(iterations):
            absent = sorted(wanted - set(iterations))
            raise CavityDataError(f"{self.folder}: no mnc snapshot at requested iteration(s) "
                                  f"{absent[:5]}{' ...' if len(absent) > 5 else ''}")
        if len({len(v) for v in parts.values()}) > 1:
            raise CavityDataError(f"{self.folder}: the mnc state files do not all hold the "
                                  f"same variables ({', '.join(sorted(parts))})")
        if not iterations:
            raise CavityDataError(f"{self.folder}: the mnc state files hold no snapshot")
        order = np.argsort(iterations, kind="stable")
        if np.any(np.diff(np.asarray(iterations)[order]) == 0):
            raise CavityDataError(f"{self.folder}: two mnc state files hold the same iteration")
        iteration_axis = np.asarray(iterations, dtype=np.int64)[order]
        _check_no_gap(self.folder, ("state",), list(iteration_axis), "{prefix}.{it:010d}.t*.nc")
        axis = (iteration_axis, np.asarray(seconds)[order])
        fields, times = {}, {"time": axis}
        for canonical, arrays in parts.items():
            stacked = da.stack([arrays[i] for i in order])
            time_dim = "time_tracer" if canonical in TRACER_ALIASES else "time"
            times[time_dim] = axis
            dims = (time_dim, *_STAGGERED_DIMS.get(canonical, ("Z", "YC", "XC")))
            fields[canonical] = xr.DataArray(stacked, dims=dims)
        return _Snapshots(fields, times, {"mitgcm_output": "mnc"})

    def files_of(self, iteration: int) -> tuple[Path, ...]:
        """The tile files of the state set that holds ``iteration``."""
        first = max(it for it in self.state_sets if it <= iteration)
        return self.state_sets[first]


def read_mitgcm_dataset(
    path: str | Path,
    *,
    delta_t: float | None = None,
    prefix: Sequence[str] | None = None,
    geometry: str | None = None,
    iters: Iterable[int] | None = None,
    ice_draft_file: str | Path | None = None,
) -> xr.Dataset:
    """Read an MITgcm run folder into the cavity dataset (``docs/data-model.md``).

    Args:
        path: folder of MDS output (grid files and ``PREFIX.<iteration>.data/.meta`` pairs,
            global or tiled), or of mnc NetCDF output (``grid.t001.nc``, ``state.<iteration>.
            t001.nc`` ..., in the folder or in its ``mnc_*`` sub-folders; see ``_MncOutput``).
        delta_t: model time step, s; default: ``deltaT`` from the folder's ``data`` namelist.
            mnc output carries its times in seconds and needs none.
        prefix: MDS file prefixes to read (e.g. a diagnostics file holding UVEL, VVEL, WVEL);
            default: U/V/W (or UVEL/VVEL/WVEL) and T/S (or THETA/SALT) as found.
        geometry: ``"cartesian"``, ``"sphericalpolar"`` or ``"curvilinear"``; default: from the
            ``data`` namelist, else detected from the grid files (``detect_geometry``). A
            curvilinear grid needs DXF and DYF besides the usual grid files.
        iters: iteration numbers of the velocity snapshots to read (default: all); tracers are
            read at their own iterations within that span.
        ice_draft_file: raw SHELFICE topography file (used only when rSurfC is absent; default:
            ``SHELFICEtopoFile`` from ``data.shelfice`` when that namelist is in the folder).

    Returns:
        The cavity dataset; U, V, W (and THETA, SALT) are lazy dask arrays, one chunk per
        snapshot; nothing of the record is loaded.

    Raises:
        CavityDataError: naming the file or variable at fault and what was expected.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise CavityDataError(f"{folder}: not a folder of MITgcm output")
    run = read_run_parameters(folder)
    if delta_t is None:
        delta_t = run.delta_t
    elif run.delta_t is not None and not np.isclose(delta_t, run.delta_t, rtol=1e-9):
        warnings.warn(f"delta_t={delta_t} s overrides deltaT = {run.delta_t} s of "
                      f"{folder / 'data'}", stacklevel=2)
    if delta_t is not None:
        delta_t = float(delta_t)
        if not (np.isfinite(delta_t) and delta_t > 0):
            raise ValueError(f"delta_t must be a positive number of seconds, got {delta_t!r}")
    mnc = _MncOutput.find(folder)
    if mnc is not None:
        if prefix is not None:
            raise ValueError(f"prefix={list(prefix)!r}: applies to MDS output only; {folder} "
                             "holds mnc NetCDF output")
        grid_files = mnc.grid()
        geometry = _resolve_geometry(geometry, run, grid_files, folder)
        snapshots = mnc.snapshots(grid_files, iters)
    else:
        if delta_t is None:
            raise CavityDataError(
                f"{folder}: the model time step is unknown, so iteration numbers cannot be "
                f"turned into times; {_DELTA_T_HELP}"
            )
        grid_files = _read_grid(folder)
        geometry = _resolve_geometry(geometry, run, grid_files, folder)
        snapshots = _mds_snapshots(folder, grid_files, geometry, delta_t, run, prefix, iters)
    return _cavity_dataset(folder, grid_files, geometry, snapshots, delta_t, ice_draft_file)


def _cavity_dataset(folder: Path, grid_files: _MdsGrid, geometry: str, snapshots: _Snapshots,
                    delta_t: float | None, ice_draft_file: str | Path | None) -> xr.Dataset:
    """The cavity dataset from the grid arrays (MDS names and shapes) and the snapshots."""
    a = grid_files.arrays
    variables: dict[str, xr.DataArray] = {}
    if geometry == "curvilinear":  # index coordinates; the positions and widths as variables
        xg, yg = np.arange(grid_files.nx, dtype=np.float64), np.arange(grid_files.ny, dtype=float)
        xc, yc = xg + 0.5, yg + 0.5
        for name, source in (("lonC", "XC"), ("latC", "YC"), ("DXF", "DXF"), ("DYF", "DYF")):
            if source not in a:
                raise CavityDataError(f"{folder / source}.data: missing; a curvilinear grid "
                                      f"needs {source} ({CURVILINEAR_VARIABLES[name]})")
            variables[name] = xr.DataArray(a[source], dims=("YC", "XC"))
    else:
        xc = _rectilinear_axis(a["XC"], 0, "XC", folder, geometry)
        yc = _rectilinear_axis(a["YC"], 1, "YC", folder, geometry)
        xg = _rectilinear_axis(a["XG"], 0, "XG", folder, geometry)
        yg = _rectilinear_axis(a["YG"], 1, "YG", folder, geometry)
    if a["hFacC"].max() <= 0:
        raise CavityDataError(
            f"{folder / grid_files.origin['hFacC']}: every cell is dry (hFacC = 0 "
            "everywhere): there is no navigable water"
        )
    zf = a["RF"]
    space = {"Z": a["RC"], "Zl": zf[:-1], "Zp1": zf, "YC": yc, "XC": xc, "YG": yg, "XG": xg}
    hfac = {
        "hFacC": xr.DataArray(a["hFacC"], dims=("Z", "YC", "XC")),
        "hFacW": xr.DataArray(a["hFacW"], dims=("Z", "YC", "XG")),
        "hFacS": xr.DataArray(a["hFacS"], dims=("Z", "YG", "XC")),
    }
    _warn_periodic_openings(a["hFacW"], a["hFacS"], folder)

    variables.update(hfac, drF=xr.DataArray(a["DRF"], dims=("Z",)))
    for name in ("rSurfC", "rLowC", "Depth"):
        if name in a:
            variables[name] = xr.DataArray(a[name], dims=("YC", "XC"))
    variables.update(snapshots.fields)
    coords = {name: xr.DataArray(values, dims=(name,)) for name, values in space.items()}
    for time_dim, (iterations, seconds) in snapshots.times.items():
        coords[time_dim] = xr.DataArray(seconds, dims=(time_dim,))
        iter_name = "iter" if time_dim == "time" else "iter_tracer"
        coords[iter_name] = xr.DataArray(iterations, dims=(time_dim,))
    ds = xr.Dataset(variables, coords=coords, attrs={
        "icenav_geometry": geometry,
        "icenav_cyclic": 0,
        "icenav_source": str(folder),
        **({} if delta_t is None else {"mitgcm_delta_t": delta_t}),
        **snapshots.attrs,
    })
    ds = zero_closed_faces(ds)  # MITgcm writes 0 there already; NaN there is harmless
    _set_attributes(ds, geometry)
    grid = CGrid.from_dataset(ds, where=str(folder))
    if "rSurfC" in ds and ice_draft_file is not None:
        warnings.warn(f"{folder}: {grid_files.origin['rSurfC']} gives the ice draft; "
                      f"ice_draft_file="
                      f"{str(ice_draft_file)!r} is not used", stacklevel=3)
    if "rSurfC" not in ds:
        draft_path = _ice_draft_file(folder, ice_draft_file)
        if draft_path is not None:
            ds["rSurfC"] = xr.DataArray(_draft_from_file(draft_path, grid), dims=("YC", "XC"),
                                        attrs={"source": str(draft_path)})
            _set_attributes(ds, geometry)
    return ds


_ATTRIBUTES = {
    "Z": ("m", "z of level centres (MITgcm RC), negative downward"),
    "Zl": ("m", "z of the top face of each level"),
    "Zp1": ("m", "z of all level faces (MITgcm RF)"),
    "drF": ("m", "level thickness"),
    "time": ("s", "model time of the velocity snapshots"),
    "time_tracer": ("s", "model time of the tracer snapshots"),
    "iter": ("1", "model iteration of the velocity snapshots"),
    "iter_tracer": ("1", "model iteration of the tracer snapshots"),
    "hFacC": ("1", "open (water) fraction of tracer cells"),
    "hFacW": ("1", "open fraction of west faces"),
    "hFacS": ("1", "open fraction of south faces"),
    "rSurfC": ("m", "z of the ice base (0 without ice and in dry columns)"),
    "rLowC": ("m", "z of the sea floor (0 in dry columns)"),
    "Depth": ("m", "water-column thickness rSurfC - rLowC (NOT the sea-floor depth)"),
    "U": ("m/s", "x velocity on west faces, positive toward +x"),
    "V": ("m/s", "y velocity on south faces, positive toward +y"),
    "W": ("m/s", "vertical velocity on top faces, positive upward"),
    "THETA": ("degC", "potential temperature"),
    "SALT": ("psu", "salinity"),
}


def _set_attributes(ds: xr.Dataset, geometry: str) -> None:
    if geometry == "curvilinear":
        horizontal = {
            "XC": ("1", "index i of cell centres (i + 0.5)"),
            "YC": ("1", "index j of cell centres (j + 0.5)"),
            "XG": ("1", "index i of west faces"), "YG": ("1", "index j of south faces"),
            "lonC": ("degrees_east", CURVILINEAR_VARIABLES["lonC"]),
            "latC": ("degrees_north", CURVILINEAR_VARIABLES["latC"]),
            "DXF": ("m", CURVILINEAR_VARIABLES["DXF"]), "DYF": ("m", CURVILINEAR_VARIABLES["DYF"]),
        }
    else:
        spherical = geometry == "sphericalpolar"
        horizontal = {
            "XC": ("degrees_east" if spherical else "m", "x of cell centres"),
            "YC": ("degrees_north" if spherical else "m", "y of cell centres"),
            "XG": ("degrees_east" if spherical else "m", "x of west faces"),
            "YG": ("degrees_north" if spherical else "m", "y of south faces"),
        }
    for name, (units, long_name) in {**_ATTRIBUTES, **horizontal}.items():
        if name in ds.variables:
            ds[name].attrs.update(units=units, long_name=long_name)


def open_mitgcm(
    path: str | Path,
    *,
    delta_t: float | None = None,
    prefix: Sequence[str] | None = None,
    geometry: str | None = None,
    iters: Iterable[int] | None = None,
    ice_draft_file: str | Path | None = None,
    cyclic: bool = False,
) -> Cavity:
    """A :class:`~icenav.ocean.cavity.Cavity` from an MITgcm run folder.

    Arguments as :func:`read_mitgcm_dataset`; ``cyclic`` marks the record as periodic in time.
    """
    ds = read_mitgcm_dataset(path, delta_t=delta_t, prefix=prefix, geometry=geometry,
                             iters=iters, ice_draft_file=ice_draft_file)
    ds.attrs["icenav_cyclic"] = int(bool(cyclic))
    return Cavity(ds, cyclic=cyclic, where=str(path), files=mitgcm_record_files(path, ds))


def mitgcm_record_files(path: str | Path, ds: xr.Dataset) -> RecordFiles:
    """The files of run folder ``path`` that :func:`read_mitgcm_dataset` read into ``ds``: the
    grid files and namelists (shared), each velocity snapshot's ``.data``/``.meta`` files, and
    the tracer snapshots and ice-draft file (shared); every tile of a tiled file. For mnc
    output: the grid tile files (shared) and, per snapshot, the tile files of its state set."""
    folder = Path(path)
    namelists = [folder / name for name in ("data", "data.shelfice")
                 if (folder / name).is_file()]
    draft = ds["rSurfC"].attrs.get("source") if "rSurfC" in ds else None
    drafts = [Path(draft)] if draft else []
    if ds.attrs.get("mitgcm_output") == "mnc":
        mnc = _MncOutput.find(folder)
        return RecordFiles(folder, (*mnc.grid_files, *namelists, *drafts),
                           tuple(mnc.files_of(int(it)) for it in ds["iter"].values))

    def pair(base: str) -> tuple[Path, ...]:
        tiles = _tile_bases(folder / base) or [folder / base]
        return tuple(t.with_name(t.name + suffix) for t in tiles for suffix in (".data", ".meta"))

    grid = [*REQUIRED_GRID_FILES, *_optional_grid_files(folder)]
    tracers = [p for prefix in filter(None, ds.attrs["mitgcm_tracer_prefixes"].split(","))
               for it in ds["iter_tracer"].values for p in pair(f"{prefix}.{int(it):010d}")]
    velocity = ds.attrs["mitgcm_velocity_prefixes"].split(",")
    snapshots = tuple(tuple(p for prefix in velocity for p in pair(f"{prefix}.{int(it):010d}"))
                      for it in ds["iter"].values)
    return RecordFiles(folder, (*[p for name in grid for p in pair(name)], *namelists,
                                *tracers, *drafts), snapshots)
