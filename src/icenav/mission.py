"""Mission files: one TOML file that says everything a run needs, checked as a whole.

A mission has the sections ``[data]`` (with ``[data.synthetic]``), ``[vehicle]``, ``[planner]``,
``[localisation]``, ``[experiment]``, ``[start]`` and ``[[end_regions]]``; every key is optional
and defaults to the parameter models of :mod:`icenav.config` (``icenav init`` writes them all,
with their meaning, from the models' docstrings). Checking happens in two passes and reports
every problem at once, each naming its key path and what is allowed:

1. :func:`load_mission` — the file itself: TOML syntax, unknown sections and keys (with the
   nearest allowed name: keys carry their unit, ``_m``, ``_s``, ``_km``, ``_days``), types
   (strict: ``"0.5"`` is not a number, ``1.0`` is not an integer), ranges (the models'
   constraints: positive rates, γ in (0, 1), ...), NaN or Inf, and rules between keys (box
   corners in order, polygons of at least three vertices, unique region names);
2. :func:`resolve` — against the data: the source opens, the lattice strides fit the domain,
   every end region holds navigable water within the depth rating and lattice nodes, the
   start lies in navigable water outside the end regions, and a non-periodic record covers
   the horizon.

The command-line options of ``icenav`` are overrides of key paths (:func:`load_mission`'s
``sets`` and ``overrides``), so a mission file, ``--set key.path=value`` and the dedicated
options all pass through the same checks. :func:`run`, :func:`solve`, :func:`report` and
:func:`inspect_data` hold the output folder's lock and call :mod:`icenav.experiment`.
"""

from __future__ import annotations

import contextlib
import difflib
import functools
import inspect
import json
import math
import re
import textwrap
import tomllib
import types
import typing
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import annotated_types
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from icenav.config import (
    ExperimentConfig,
    LocalisationConfig,
    PlannerConfig,
    SyntheticConfig,
    VehicleConfig,
)
from icenav.errors import InputError, MissionError

if typing.TYPE_CHECKING:
    from icenav.experiment import ExperimentResult
    from icenav.ocean.cavity import Cavity
    from icenav.ocean.regions import Region


# ----------------------------------------------------------------------------- errors
# ----------------------------------------------------------------------------- the schema
class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class DataConfig(_Section):
    """Where the flow comes from.

    Attributes:
        path: MITgcm output folder (.data/.meta files), or a NetCDF (.nc) / Zarr (.zarr)
            cavity file (docs/data-model.md); a relative path is relative to the mission
            file's folder. Not set: the built-in synthetic Pine-Island-like scenario, set up
            by [data.synthetic].
        format: "auto" (a folder of MITgcm output, or from the suffix .nc / .zarr),
            "mitgcm", "netcdf" or "zarr".
        delta_t_s: MITgcm model time step, s, to turn iteration numbers into times (MITgcm
            output only). Not set: deltaT from the `data` namelist in the folder.
        cyclic: treat the record as periodic in time, so a record shorter than the horizon
            loops. Not set: the source decides (the built-in scenario is periodic, MITgcm
            output is not, .nc/.zarr files say so in their icenav_cyclic attribute).
        synthetic: the built-in scenario's parameters (used only when path is not set).
    """

    path: str | None = Field(None, min_length=1, examples=["/data/pig-run"])
    format: Literal["auto", "mitgcm", "netcdf", "zarr"] = "auto"
    delta_t_s: float | None = Field(None, gt=0, examples=[300.0])
    cyclic: bool | None = Field(None, examples=[True])
    synthetic: SyntheticConfig = Field(default_factory=SyntheticConfig)


class StartConfig(_Section):
    """Where the vehicles are released.

    Attributes:
        position: [x, y, z]: x, y in the dataset's horizontal coordinates (degrees east and
            north on a spherical grid, metres on a Cartesian one), z in m, negative downward.
            Not set: automatic, on the ice-front face with the strongest time-mean inflow.
    """

    position: tuple[float, float, float] | None = Field(
        None, examples=[(25000.0, 10000.0, -450.0)])


#: Characters allowed in an end region's name (they name CF flags in the trajectory file).
REGION_NAME_PATTERN = r"^[A-Za-z0-9_.+\-@]+$"


class EndRegionConfig(_Section):
    """An end region: where a vehicle may land, and what landing there is worth.

    A region with neither box nor polygon is the grounding zone (navigable water within
    grounding_zone_km of the grounding line); a box or a polygon may be combined with
    grounding_zone_km and with a depth range. A lattice node inside several regions belongs to
    the first of them.

    Attributes:
        name: label in the outputs: letters, digits and _.+-@, unique among the regions.
        reward: lump reward for arriving, reward units. Not set: planner.end_reward.
        box: [xmin, xmax, ymin, ymax] in the dataset's horizontal coordinates (degrees east
            and north on a spherical grid, metres on a Cartesian one).
        polygon: [[x, y], [x, y], [x, y], ...] vertices in the dataset's horizontal
            coordinates, at least 3 (the last joins the first).
        grounding_zone_km: keep only water within this distance of the grounding line, km.
            Not set: planner.grounding_zone_km for a region with neither box nor polygon, no
            limit otherwise.
        zmin_m, zmax_m: depth range, m (z negative downward). Not set: the whole water column.
    """

    name: str = Field(pattern=REGION_NAME_PATTERN, examples=["grounding_zone"])
    reward: float | None = Field(None, examples=[100.0])
    box: tuple[float, float, float, float] | None = Field(
        None, examples=[(60000.0, 76000.0, 0.0, 38000.0)])
    polygon: tuple[tuple[float, float], ...] | None = Field(
        None, min_length=3, examples=[((60000.0, 0.0), (76000.0, 0.0), (76000.0, 38000.0))])
    grounding_zone_km: float | None = Field(None, gt=0, examples=[5.0])
    zmin_m: float | None = Field(None, le=0, examples=[-1000.0])
    zmax_m: float | None = Field(None, le=0, examples=[-600.0])


class Mission(_Section):
    """Everything a run needs.

    Attributes:
        data: the flow data source.
        vehicle: the vehicle.
        planner: the MDP and its solution.
        localisation: the vehicle's position estimate (QMDP).
        experiment: the Monte Carlo protocol.
        start: the release point.
        end_regions: the end regions, each with its reward.
    """

    data: DataConfig = Field(default_factory=DataConfig)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    localisation: LocalisationConfig = Field(default_factory=LocalisationConfig)
    experiment: ExperimentConfig = Field(default_factory=ExperimentConfig)
    start: StartConfig = Field(default_factory=StartConfig)
    end_regions: tuple[EndRegionConfig, ...] = Field(
        (EndRegionConfig(name="grounding_zone"),), min_length=1)


#: Keys of the parameter models that a mission sets elsewhere: key path -> where instead.
REPLACED_KEYS = {"experiment.cyclic": "data.cyclic"}


# ----------------------------------------------------------------------------- schema helpers
_DOC_ENTRY = re.compile(r"^(?P<names>[a-z_][a-z0-9_]*(?:,\s*[a-z_][a-z0-9_]*)*):\s*(?P<text>.*)$")


@functools.cache
def field_docs(model: type[BaseModel]) -> dict[str, str]:
    """Each field's text from the ``Attributes:`` section of ``model``'s docstring (entries
    naming several fields, ``a, b: text``, give the text to each)."""
    lines = inspect.cleandoc(model.__doc__ or "").splitlines()
    docs: dict[str, str] = {}
    if "Attributes:" not in lines:
        return docs
    names: list[str] = []
    for line in lines[lines.index("Attributes:") + 1:]:
        if line and not line.startswith(" "):
            break
        indent = len(line) - len(line.lstrip())
        entry = _DOC_ENTRY.match(line.strip()) if indent == 4 else None
        if entry:
            names = [n.strip() for n in entry["names"].split(",")]
            shared = f"({', '.join(names)}) " if len(names) > 1 else ""
            for name in names:
                docs[name] = shared + entry["text"]
        elif line.strip():
            for name in names:
                docs[name] += " " + line.strip()
    return docs


def _sub_model(annotation) -> tuple[type[BaseModel] | None, bool]:
    """(model, is_array) when ``annotation`` is a model or a ``tuple[model, ...]``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, False
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is tuple and len(args) == 2 and args[1] is Ellipsis \
            and isinstance(args[0], type) and issubclass(args[0], BaseModel):
        return args[0], True
    return None, False


def _type_text(annotation) -> str:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is Literal:
        return "one of " + ", ".join(json.dumps(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        kinds = [_type_text(a) for a in args if a is not type(None)]
        return " or ".join(kinds)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"array of ({_type_text(args[0])})"
        return f"array of {len(args)} numbers" if all(a in (float, int) for a in args) \
            else "array"
    return {float: "number", int: "integer", bool: "true or false", str: "text"}.get(
        annotation, getattr(annotation, "__name__", str(annotation)))


def allowed_text(model: type[BaseModel], name: str) -> str:
    """What ``model.name`` takes: its type and constraints, e.g. ``number, > 0, < 1``."""
    info = model.model_fields[name]
    parts = [_type_text(info.annotation)]
    for item in info.metadata:
        for attribute, symbol in (("gt", ">"), ("ge", ">="), ("lt", "<"), ("le", "<=")):
            if isinstance(item, annotated_types.BaseMetadata) and hasattr(item, attribute) \
                    and getattr(item, attribute) is not None:
                parts.append(f"{symbol} {getattr(item, attribute):g}")
        if isinstance(item, annotated_types.MinLen):
            unit = "characters" if "text" in parts[0] else "entries"
            parts.append(f"at least {item.min_length} {unit}")
        if getattr(item, "pattern", None):
            parts.append(f"matching {item.pattern}")
    return ", ".join(parts)


def _path_text(parts: Sequence[str | int]) -> str:
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else part)
    return text


def _split_path(path: str) -> list[str | int]:
    """``"end_regions[0].box"`` or ``"end_regions.0.box"`` -> ``["end_regions", 0, "box"]``."""
    parts: list[str | int] = []
    for piece in path.split("."):
        match = re.fullmatch(r"([^\[\]]*)((?:\[\d+\])*)", piece)
        if not match or (not match[1] and not match[2]):
            raise MissionError([f"{path!r} is not a key path (use section.key, e.g. "
                                "planner.discount, or end_regions[0].reward)"], "--set")
        if match[1]:
            parts.append(int(match[1]) if match[1].isdigit() else match[1])
        parts.extend(int(i) for i in re.findall(r"\[(\d+)\]", match[2]))
    return parts


def _suggestion(key: str, allowed: Sequence[str]) -> str:
    """``; did you mean 'x'?`` for the allowed key nearest ``key`` (same stem first: a unit
    suffix mistaken, e.g. ``horizon_hours`` for ``horizon_days``)."""
    stem = key.rsplit("_", 1)[0]
    same_stem = [a for a in allowed if a.rsplit("_", 1)[0] == stem and "_" in a]
    close = same_stem or difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    if not close:
        return ""
    hint = f"; did you mean {close[0]!r}?"
    if same_stem:
        hint += " (keys carry their unit: _m metres, _s seconds, _km, _days, _h hours, ...)"
    return hint


def _check_key_path(parts: Sequence[str | int]) -> str | None:
    """A problem with a key path of the mission schema, or None when it names a key."""
    model: type[BaseModel] | None = Mission
    walked: list[str | int] = []
    expect_index = False
    for part in parts:
        if expect_index:
            if not isinstance(part, int):
                return (f"{_path_text(walked)} is an array of tables: give an index, e.g. "
                        f"{_path_text(walked)}[0].{part}")
            walked.append(part)
            expect_index = False
            continue
        if model is None:
            return f"{_path_text(walked)} is a single value, it has no key {part!r}"
        if isinstance(part, int):
            return f"{_path_text(walked) or 'the mission'} is a table, not an array: [{part}]"
        path = _path_text([*walked, part])
        if path in REPLACED_KEYS:
            return f"{path}: set {REPLACED_KEYS[path]} instead (it belongs to the data source)"
        if part not in model.model_fields:
            where = f"[{_path_text(walked)}]" if walked else "the mission"
            allowed = sorted(_allowed_keys(model, walked))
            return (f"{path}: unknown key{_suggestion(part, allowed)} (allowed in {where}: "
                    f"{', '.join(allowed)})")
        walked.append(part)
        model, expect_index = _sub_model(model.model_fields[part].annotation)
    return None


def _allowed_keys(model: type[BaseModel], walked: Sequence[str | int]) -> list[str]:
    prefix = _path_text(walked)
    return [name for name in model.model_fields
            if (f"{prefix}.{name}" if prefix else name) not in REPLACED_KEYS]


def _field_at(parts: Sequence[str | int]) -> tuple[type[BaseModel], str] | None:
    """The (model, field name) a key path ends on, if any."""
    model: type[BaseModel] | None = Mission
    found = None
    for part in parts:
        if isinstance(part, int):
            continue
        if model is None or part not in model.model_fields:
            return None
        found = (model, part)
        model, _ = _sub_model(model.model_fields[part].annotation)
    return found


# ----------------------------------------------------------------------------- raw documents
def _tuples(value):
    """TOML arrays as tuples, recursively (the schema's arrays are tuples; strict mode)."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def _non_finite(value, parts: list[str | int]) -> list[str]:
    if isinstance(value, float) and not math.isfinite(value):
        return [f"{_path_text(parts)} = {value}: must be a finite number"]
    if isinstance(value, (list, tuple)):
        return [p for k, v in enumerate(value) for p in _non_finite(v, [*parts, k])]
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _non_finite(v, [*parts, k])]
    return []


def parse_value(text: str):
    """A ``--set`` value: a TOML value (number, boolean, string, array, inline table), or the
    text itself when it is not one and does not look like an array or table."""
    try:
        return tomllib.loads(f"value = {text}")["value"]
    except tomllib.TOMLDecodeError as error:
        if text.strip()[:1] in "[{\"'":
            raise MissionError([f"{text!r} is not a TOML value ({error})"], "--set") from None
        return text


def set_key(document: dict, path: str, value) -> None:
    """Set ``path`` (``section.key``, ``end_regions[0].reward``) in a raw mission document.

    The default end region is filled in before an index into ``end_regions`` is used, and an
    index one past the end appends a new region.

    Raises:
        MissionError: the path is not a key of the mission schema.
    """
    parts = _split_path(path)
    problem = _check_key_path(parts)
    if problem:
        raise MissionError([problem], "--set")
    if parts[0] == "end_regions" and len(parts) > 1 and "end_regions" not in document:
        document["end_regions"] = [r.model_dump(exclude_none=True)
                                   for r in Mission.model_fields["end_regions"].default]
    target = document
    for k, part in enumerate(parts[:-1]):
        following = parts[k + 1]
        if isinstance(part, int):
            if not isinstance(target, list):
                raise MissionError([f"{_path_text(parts[:k])} is not an array"], "--set")
            if part == len(target):
                target.append({})
            elif part > len(target):
                raise MissionError([f"{_path_text(parts[:k + 1])}: index out of range (there "
                                    f"are {len(target)} entries; {len(target)} appends one)"],
                                   "--set")
            target = target[part]
        else:
            if not isinstance(target, dict):
                raise MissionError([f"{_path_text(parts[:k])} is not a table"], "--set")
            target = target.setdefault(part, [] if isinstance(following, int) else {})
    last = parts[-1]
    if isinstance(last, int):
        if not isinstance(target, list) or last > len(target):
            raise MissionError([f"{path}: index out of range"], "--set")
        if last == len(target):
            target.append(value)
        else:
            target[last] = value
    elif not isinstance(target, dict):
        raise MissionError([f"{_path_text(parts[:-1])} is not a table"], "--set")
    else:
        target[last] = value


def read_document(path: str | Path) -> dict:
    """The raw content of a mission file, with ``data.path`` made absolute (relative to the
    file's folder).

    Raises:
        MissionError: the file is missing, unreadable or not valid TOML.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise MissionError([f"no such mission file: {path}"], str(path)) from None
    except (OSError, UnicodeDecodeError) as error:
        raise MissionError([f"cannot be read ({error})"], str(path)) from None
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise MissionError([f"not valid TOML: {error}"], str(path)) from None
    data = document.get("data")
    if isinstance(data, dict) and isinstance(data.get("path"), str) and data["path"]:
        data_path = Path(data["path"]).expanduser()
        if not data_path.is_absolute():
            data["path"] = str((path.parent / data_path).absolute())
    return document


def _error_text(prefix: list[str | int], error: dict) -> str:
    parts = [*prefix, *error["loc"]]
    path = _path_text(parts) or "the mission"
    kind = error["type"]
    if kind == "extra_forbidden":
        return _check_key_path(parts) or f"{path}: unknown key"
    message = error["msg"].removeprefix("Value error, ")
    found = _field_at(parts)
    if kind == "missing":
        message, value = "missing (required)", ""
    else:
        value = "" if kind in ("value_error", "assertion_error") else \
            f" = {_shown(error.get('input'))}"
    if found is None or kind in ("value_error", "assertion_error"):
        return f"{path}{value}: {message}"
    model, name = found
    meaning = field_docs(model).get(name, "")
    first_sentence = meaning.split(". ")[0].rstrip(".")
    return f"{path}{value}: {message} (allowed: {allowed_text(model, name)}; {first_sentence})"


def _shown(value) -> str:
    """A value as the user wrote it (TOML-like: arrays in brackets, strings in quotes)."""
    try:
        return json.dumps(value, ensure_ascii=False, allow_nan=False)
    except (TypeError, ValueError):
        return repr(value)


def _validate_section(model: type[BaseModel], value, prefix: list[str | int],
                      problems: list[str]) -> BaseModel | None:
    if not isinstance(value, dict):
        problems.append(f"{_path_text(prefix)}: expected a table ([{_path_text(prefix)}] with "
                        f"keys), got {_shown(value)}")
        return None
    try:
        return model.model_validate(_tuples(value), strict=True)
    except ValidationError as error:
        for e in error.errors():
            text = _error_text(prefix, e)
            if not any(text.startswith(p.split(" = ")[0] + " = ") and "finite" in p
                       for p in problems):
                problems.append(text)
        return None


def _region_rules(region: EndRegionConfig, k: int) -> list[str]:
    where = f"end_regions[{k}]"
    problems = []
    if region.box is not None and region.polygon is not None:
        problems.append(f"{where}: give a box or a polygon, not both")
    if region.box is not None:
        xmin, xmax, ymin, ymax = region.box
        if not (xmin < xmax and ymin < ymax):
            problems.append(f"{where}.box = {list(region.box)}: need [xmin, xmax, ymin, ymax] "
                            "with xmin < xmax and ymin < ymax")
    if region.polygon is not None:
        vertices = region.polygon
        x = [v[0] for v in vertices]
        y = [v[1] for v in vertices]
        area = 0.5 * abs(sum(x[i] * y[i - 1] - x[i - 1] * y[i] for i in range(len(x))))
        if area <= 0:
            problems.append(f"{where}.polygon: its vertices enclose no area (all on one line)")
    if region.zmin_m is not None and region.zmax_m is not None and \
            not region.zmin_m < region.zmax_m:
        problems.append(f"{where}: need zmin_m < zmax_m (z negative downward), got "
                        f"zmin_m = {region.zmin_m}, zmax_m = {region.zmax_m}")
    return problems


def validate(document: Mapping, source: str = "mission") -> Mission:
    """Check a raw mission document (see the module docstring) and build the :class:`Mission`.

    Raises:
        MissionError: listing every problem found.
    """
    problems = _non_finite(dict(document), [])
    sections: dict[str, Any] = {}
    for name, value in document.items():
        if name not in Mission.model_fields:
            problems.append(_check_key_path([name]) or f"{name}: unknown section")
            continue
        if name == "end_regions":
            if not isinstance(value, list) or not value:
                problems.append("end_regions: expected an array of one or more tables "
                                "([[end_regions]] blocks)")
                continue
            regions = [_validate_section(EndRegionConfig, r, ["end_regions", k], problems)
                       for k, r in enumerate(value)]
            if all(r is not None for r in regions):
                sections[name] = tuple(regions)
            for k, region in enumerate(regions):
                if region is not None:
                    problems.extend(_region_rules(region, k))
            names = [r.name for r in regions if r is not None]
            for repeated in sorted({n for n in names if names.count(n) > 1}):
                problems.append(f"end_regions: the name {repeated!r} is used more than once "
                                "(names must be unique)")
            continue
        model, _ = _sub_model(Mission.model_fields[name].annotation)
        if isinstance(value, dict):
            for key, replacement in REPLACED_KEYS.items():
                section, _, field = key.partition(".")
                if section == name and field in value:
                    problems.append(f"{key}: set {replacement} instead (it belongs to the data "
                                    "source)")
                    value = {k: v for k, v in value.items() if k != field}
        checked = _validate_section(model, value, [name], problems)
        if checked is not None:
            sections[name] = checked
    data = document.get("data")
    if isinstance(data, dict) and data.get("path") is not None and "synthetic" in data:
        problems.append("data.synthetic: applies only to the built-in scenario, but data.path "
                        "is set")
    if isinstance(data, dict) and data.get("path") is None and (
            data.get("format", "auto") != "auto" or data.get("delta_t_s") is not None):
        problems.append("data.format / data.delta_t_s: apply only to a data file (data.path); "
                        "the built-in scenario is set up by [data.synthetic]")
    start = sections.get("start")
    if start is not None and start.position is not None and start.position[2] > 0:
        problems.append(f"start.position = {list(start.position)}: z must be <= 0 (metres, "
                        "negative downward)")
    if problems:
        raise MissionError(problems, source)
    return Mission(**sections)


def load_mission(path: str | Path | None = None, *, sets: Sequence[str] = (),
                 overrides: Mapping[str, Any] | None = None) -> Mission:
    """The mission of file ``path`` (None: all defaults) with overrides, checked as a whole.

    Args:
        path: the mission file (TOML).
        sets: ``key.path=value`` assignments (``--set``), the value a TOML value.
        overrides: key path -> value, applied last (the dedicated command-line options).

    Setting ``data.path`` (``--data``) replaces the file's data source, so its
    ``[data.synthetic]`` no longer applies and is dropped.

    Raises:
        MissionError: listing every problem found.
    """
    document = read_document(path) if path is not None else {}
    source = str(path) if path is not None else "mission (defaults and command line)"
    problems = []
    assigned = [a.partition("=")[0].strip() for a in sets] + list(overrides or {})
    data = document.get("data")
    if "data.path" in assigned and isinstance(data, dict):
        data.pop("synthetic", None)  # a new data path replaces the built-in scenario
    for assignment in sets:
        key, sign, text = assignment.partition("=")
        if not sign or not key.strip():
            problems.append(f"--set {assignment!r}: expected key.path=value")
            continue
        try:
            set_key(document, key.strip(), parse_value(text.strip()))
        except MissionError as error:
            problems.extend(f"--set {assignment}: {p}" for p in error.problems)
    for key, value in (overrides or {}).items():
        try:
            set_key(document, key, value)
        except MissionError as error:
            problems.extend(error.problems)
    try:
        mission = validate(document, source)
    except MissionError as error:
        raise MissionError(problems + error.problems, source) from None
    if problems:
        raise MissionError(problems, source)
    return mission


def target_region(values: Sequence[float]) -> dict:
    """The end region of ``--target XMIN,XMAX,YMIN,YMAX[,ZMIN,ZMAX]`` (dataset coordinates)."""
    region: dict[str, Any] = {"name": "target", "box": list(values[:4])}
    if len(values) == 6:
        region["zmin_m"], region["zmax_m"] = float(values[4]), float(values[5])
    return region


# ----------------------------------------------------------------------------- writing
def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} as TOML")


def _comment(text: str) -> list[str]:
    return textwrap.wrap(text, width=96, initial_indent="# ", subsequent_indent="#   ")


def _table_lines(model_instance: BaseModel, header: str, comments: bool,
                 skip: set[str]) -> list[str]:
    model = type(model_instance)
    docs = field_docs(model)
    lines = [f"[{header}]" if not header.startswith("[") else header]
    for name, info in model.model_fields.items():
        if name in skip or _sub_model(info.annotation)[0] is not None:
            continue
        value = getattr(model_instance, name)
        if comments:
            lines.extend(_comment(f"{docs.get(name, '')} [{allowed_text(model, name)}]"))
        if value is None:
            example = info.examples[0] if info.examples else None
            shown = _toml_value(example) if example is not None else "..."
            lines.append(f"# {name} = {shown}")
        else:
            lines.append(f"{name} = {_toml_value(value)}")
    return lines


def render_mission(mission: Mission, *, comments: bool = True) -> str:
    """The mission as TOML text that :func:`load_mission` reads back to an equal mission;
    with ``comments``, every key is preceded by its meaning, type and allowed values."""
    blocks: list[list[str]] = []
    if comments:
        blocks.append(_comment(
            "icenav mission file. Every key is optional: a missing key takes the default "
            "shown here. Keys carry their unit (_m metres, _s seconds, _km kilometres, _days, "
            "_h hours, _w watts); z is metres, negative downward; x, y are the dataset's own "
            "horizontal coordinates (degrees east/north on a spherical grid, metres on a "
            "Cartesian one). Commented-out keys are not set; their value is an example."))
    for name in ("data", "vehicle", "planner", "localisation", "experiment", "start"):
        section = getattr(mission, name)
        skip = {key.partition(".")[2] for key in REPLACED_KEYS if key.startswith(name + ".")}
        block = []
        if comments:
            block.extend(_comment(f"[{name}] {field_docs(Mission)[name]}"))
        block.extend(_table_lines(section, name, comments, skip))
        blocks.append(block)
        if name == "data" and mission.data.path is None:
            synthetic = []
            if comments:
                synthetic.extend(_comment(
                    f"[data.synthetic] {field_docs(DataConfig)['synthetic']}"))
            synthetic.extend(_table_lines(mission.data.synthetic, "data.synthetic", comments,
                                          set()))
            blocks.append(synthetic)
    for k, region in enumerate(mission.end_regions):
        block = []
        if comments and k == 0:
            block.extend(_comment(f"[[end_regions]] {field_docs(Mission)['end_regions']} "
                                  "One [[end_regions]] block per region. " +
                                  inspect.cleandoc(EndRegionConfig.__doc__).split("\n\n")[1]
                                  .replace("\n", " ")))
        block.extend(_table_lines(region, "[[end_regions]]", comments and k == 0, set()))
        blocks.append(block)
    return "\n\n".join("\n".join(block) for block in blocks) + "\n"


def write_mission(path: str | Path, mission: Mission | None = None, *,
                  overwrite: bool = False) -> Path:
    """Write ``mission`` (default: all defaults) as a commented mission file.

    Raises:
        InputError: ``path`` exists and ``overwrite`` is false, or its folder is missing.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError(f"{path} exists already; remove it or choose another file name "
                         "(or pass --force to replace it)")
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: folder {path.parent} does not exist")
    from icenav.atomic import write_text

    return write_text(path, render_mission(mission or Mission()))


# ----------------------------------------------------------------------------- against the data
@dataclass(frozen=True)
class ResolvedMission:
    """A mission checked against its data.

    Attributes:
        mission: the mission.
        cavity: the opened data source.
        regions: the end regions in local metres (empty when only the data was needed).
    """

    mission: Mission
    cavity: Cavity
    regions: tuple[Region, ...] = ()


def _data_format(data: DataConfig) -> str:
    """The resolved format of ``data.path``; raises MissionError naming the key at fault."""
    path = Path(data.path)
    suffix = path.suffix.lower()
    by_suffix = {".nc": "netcdf", ".zarr": "zarr"}.get(suffix)
    if data.format == "auto":
        if by_suffix:
            return by_suffix
        if path.is_dir():
            return "mitgcm"
        if not path.exists():
            raise MissionError([f"data.path = {json.dumps(data.path)}: no such file or folder"])
        raise MissionError([f"data.path = {json.dumps(data.path)}: not a cavity source; "
                            "expected a folder of MITgcm output, a .nc file or a .zarr store"])
    if data.format in ("netcdf", "zarr") and by_suffix != data.format:
        expected = ".nc" if data.format == "netcdf" else ".zarr"
        raise MissionError([f"data.format = {json.dumps(data.format)} needs a path ending in "
                            f"{expected}, got {json.dumps(data.path)}"])
    return data.format


def open_data(data: DataConfig) -> Cavity:
    """Open the data source of a mission.

    Raises:
        MissionError: a path or format problem, naming the key.
        CavityDataError: the data themselves are at fault (naming the file and variable).
    """
    kind = _data_format(data) if data.path is not None else "synthetic"
    from icenav.ocean.cavity import Cavity

    if kind == "synthetic":
        from icenav.ocean.synthetic import make_synthetic_dataset

        return Cavity(make_synthetic_dataset(data.synthetic), cyclic=data.cyclic)
    if kind == "mitgcm":
        from icenav.ocean.mitgcm import open_mitgcm

        return open_mitgcm(data.path, delta_t=data.delta_t_s, cyclic=bool(data.cyclic))
    if data.delta_t_s is not None:
        raise MissionError([f"data.delta_t_s: applies only to MITgcm output; "
                            f"{data.path} is a {kind} file, whose times are seconds already"])
    from icenav.ocean.files import open_cavity

    return open_cavity(data.path, cyclic=data.cyclic)


def _native_text(cavity: Cavity) -> str:
    import numpy as np

    g = cavity.grid
    (x0, x1), (y0, y1) = (np.round(v, 6) for v in g.to_native([g.xg[0], g.x_east],
                                                               [g.yg[0], g.y_north]))
    unit = "°" if g.spherical else " m"
    return f"x {x0:.6g}..{x1:.6g}{unit}, y {y0:.6g}..{y1:.6g}{unit}"


def build_region(cavity: Cavity, spec: EndRegionConfig, planner: PlannerConfig) -> Region:
    """The end region ``spec`` in local metres (see :class:`EndRegionConfig`).

    Raises:
        ValueError: a grounding zone cannot be placed in this geometry.
    """
    import dataclasses

    import numpy as np

    from icenav.ocean.regions import Region, grounding_zone

    g = cavity.grid
    reward = planner.end_reward if spec.reward is None else spec.reward
    km = spec.grounding_zone_km
    if km is None and spec.box is None and spec.polygon is None:
        km = planner.grounding_zone_km
    words = []
    box = polygon = None
    if spec.box is not None:
        (x0, x1), (y0, y1) = g.to_local(spec.box[:2], spec.box[2:])
        box = (float(x0), float(x1), float(y0), float(y1))
        words.append(f"box {list(spec.box)}")
    if spec.polygon is not None:
        px, py = g.to_local([v[0] for v in spec.polygon], [v[1] for v in spec.polygon])
        polygon = tuple((float(a), float(b)) for a, b in zip(px, py, strict=True))
        words.append(f"polygon of {len(spec.polygon)} vertices")
    if words:
        words[-1] += " (dataset coordinates)"
    zmin = -np.inf if spec.zmin_m is None else spec.zmin_m
    zmax = np.inf if spec.zmax_m is None else spec.zmax_m
    if spec.zmin_m is not None or spec.zmax_m is not None:
        words.append(f"z {zmin:g}..{zmax:g} m")
    region = Region(name=spec.name, reward=reward, box=box, polygon=polygon, zmin=zmin, zmax=zmax)
    if km is not None:
        zone = grounding_zone(cavity.geometry, km, reward)
        words.insert(0, zone.description)
        region = dataclasses.replace(region, column_distance_m=zone.column_distance_m,
                                     max_distance_m=zone.max_distance_m)
    return dataclasses.replace(region, description="; ".join(words) + f"; reward {reward:g}")


#: Points per axis laid over a box or polygon's extent when looking for its water.
REGION_SAMPLES = 17


def _region_water(cavity: Cavity, region: Region) -> tuple[float, float] | None:
    """(shallowest, deepest) z (m) of the region's navigable water, sampled at cell centres
    and faces (and ``REGION_SAMPLES`` points per axis across a box or polygon) on every level
    centre and face; None when it holds none."""
    import numpy as np

    g = cavity.grid
    xs, ys = [g.xc, g.xg[1:]], [g.yc, g.yg[1:]]
    corners = np.array(region.polygon) if region.polygon is not None else (
        np.array(region.box).reshape(2, 2).T if region.box is not None else None)
    if corners is not None:
        xs.append(np.linspace(corners[:, 0].min(), corners[:, 0].max(), REGION_SAMPLES))
        ys.append(np.linspace(corners[:, 1].min(), corners[:, 1].max(), REGION_SAMPLES))
    xs, ys = np.unique(np.concatenate(xs)), np.unique(np.concatenate(ys))
    zs = np.sort(np.concatenate([g.zc, g.zf]))[::-1]
    zz, yy, xx = np.meshgrid(zs, ys, xs, indexing="ij")
    inside = region.contains(cavity.geometry, xx, yy, zz)
    if not inside.any():
        return None
    return float(zz[inside].max()), float(zz[inside].min())


def _data_problems(mission: Mission, cavity: Cavity,
                   purpose: str) -> tuple[list[str], tuple[Region, ...]]:
    """Every problem of the mission against the opened data, and the end regions."""
    from icenav.planning.lattice import Lattice

    problems: list[str] = []
    g, geo = cavity.grid, cavity.geometry
    planner, vehicle = mission.planner, mission.vehicle
    extent_x, extent_y = float(g.xc[-1] - g.xc[0]), float(g.yc[-1] - g.yc[0])
    if purpose in ("solve", "run") and planner.stride_xy_m > min(extent_x, extent_y):
        problems.append(
            f"planner.stride_xy_m = {planner.stride_xy_m:g}: larger than the domain "
            f"({extent_x / 1e3:.4g} km x {extent_y / 1e3:.4g} km between the outer cell "
            f"centres); allowed: at most {min(extent_x, extent_y):.6g} m")
    z_top = float(geo.ceiling[geo.wet].max())
    z_bottom = max(float(geo.floor[geo.wet].min()), -vehicle.depth_rating_m)
    if purpose in ("solve", "run") and planner.stride_z_m > z_top - z_bottom:
        problems.append(
            f"planner.stride_z_m = {planner.stride_z_m:g}: larger than the usable depth range "
            f"({z_top:.1f} .. {z_bottom:.1f} m, within the depth rating); allowed: at most "
            f"{z_top - z_bottom:.6g} m")
    if z_bottom > z_top:
        problems.append(f"vehicle.depth_rating_m = {vehicle.depth_rating_m:g}: no navigable "
                        f"water above it (the highest ceiling is at {z_top:.1f} m)")
    regions: list[Region] = []
    for k, spec in enumerate(mission.end_regions):
        where = f"end_regions[{k}] ({spec.name!r})"
        try:
            region = build_region(cavity, spec, planner)
        except ValueError as error:
            problems.append(f"{where}: {error}")
            continue
        water = _region_water(cavity, region)
        if water is None:
            problems.append(f"{where}: holds no navigable water ({region.description}; the "
                            f"domain spans {_native_text(cavity)}, water columns reach "
                            f"z = {float(geo.floor[geo.wet].min()):.1f} m)")
            continue
        if water[0] < -vehicle.depth_rating_m:
            problems.append(
                f"{where}: unreachable by the depth rating: its water lies at z = "
                f"{water[0]:.1f} .. {water[1]:.1f} m, all deeper than vehicle.depth_rating_m = "
                f"{vehicle.depth_rating_m:g} m")
            continue
        regions.append(region)
    if purpose in ("solve", "run") and not problems:
        try:
            Lattice.build(geo, regions, planner.stride_xy_m, planner.stride_z_m,
                          vehicle.depth_rating_m, sea_margin_m=planner.sea_margin_km * 1000.0)
        except ValueError as error:
            problems.append(f"end_regions / planner.stride_xy_m, stride_z_m: {error}")
    if purpose == "run":
        position = mission.start.position
        if position is not None:
            x, y = (float(v) for v in g.to_local(position[0], position[1]))
            ok, ceiling, floor = geo.bounds_at(x, y)
            if not bool(ok):
                problems.append(
                    f"start.position = {list(position)}: not in navigable water: that column is "
                    f"rock, land or within half a cell of the model's edge (the domain spans "
                    f"{_native_text(cavity)})")
            elif not float(floor) <= position[2] <= float(ceiling):
                what = "above the ice base / sea surface" if position[2] > float(ceiling) \
                    else "below the sea bed"
                problems.append(
                    f"start.position = {list(position)}: z is {what}: the water column there "
                    f"spans z = {float(floor):.1f} .. {float(ceiling):.1f} m")
            else:
                inside = [r.name for r in regions if bool(r.contains(geo, x, y, position[2]))]
                if inside:
                    problems.append(f"start.position = {list(position)}: lies inside the end "
                                    f"region {inside[0]!r}")
        flow = cavity.flow
        span = float(flow.times[-1] - flow.times[0])
        horizon = mission.experiment.horizon_days * 86400.0
        if not flow.cyclic and flow.times.size > 1 and span < horizon:
            problems.append(
                f"experiment.horizon_days = {mission.experiment.horizon_days:g}: the record "
                f"spans {span / 86400.0:.4g} days ({flow.times.size} snapshots), shorter than "
                "the horizon: loop it with data.cyclic = true (--cyclic) or shorten the horizon")
    return problems, tuple(regions)


def resolve(mission: Mission, purpose: Literal["data", "regions", "solve", "run"] = "run",
            source: str = "mission") -> ResolvedMission:
    """Open the mission's data and check the mission against it (module docstring).

    ``purpose`` says how much is needed: ``"data"`` the source only, ``"regions"`` also the end
    regions, ``"solve"`` also the lattice, ``"run"`` also the start and the record length.

    Raises:
        MissionError: listing every problem found (data errors under ``data.path``).
    """
    try:
        cavity = open_data(mission.data)
    except MissionError as error:
        raise MissionError(error.problems, source) from None
    except ValueError as error:
        from icenav.ocean.grid import CavityDataError

        if not isinstance(error, CavityDataError):
            raise
        raise MissionError([f"data.path: {error}"], source) from None
    if purpose == "data":
        return ResolvedMission(mission, cavity)
    problems, regions = _data_problems(mission, cavity, purpose)
    if problems:
        raise MissionError(problems, source)
    return ResolvedMission(mission, cavity, regions)


# ----------------------------------------------------------------------------- commands
def inspect_data(mission: Mission, source: str = "mission") -> dict:
    """``icenav inspect``: the summary of the mission's data source."""
    cavity = resolve(mission, "data", source).cavity
    from icenav.ocean.summary import describe

    return describe(cavity)


@contextlib.contextmanager
def _cluster(data: DataConfig, scheduler: str | None, workers: int | None,
             worker_memory: str) -> Iterator[Any]:
    """An ``icenav.parallel.Cluster`` on ``scheduler`` or a local cluster of ``workers``
    processes (``worker_memory`` each), or None (in-process) when neither is given."""
    from icenav.parallel import CavityRecipe, Cluster, connect, worker_cache_bytes

    with connect(scheduler, workers, memory_limit=worker_memory) as client:
        yield None if client is None else Cluster(
            client, CavityRecipe(data=data, cache_bytes=worker_cache_bytes(client)))


def solve(mission: Mission, out_dir: str | Path, *, progress: bool = True,
          source: str = "mission", scheduler: str | None = None, workers: int | None = None,
          worker_memory: str = "2GB") -> str:
    """``icenav solve``: check the mission, then build and solve the MDP in ``out_dir``
    (the flow statistics on dask workers with ``scheduler`` / ``workers``, as in ``run``)."""
    from icenav.experiment import output_lock, solve_guidance

    with output_lock(out_dir):
        resolved = resolve(mission, "solve", source)
        m = resolved.mission
        with _cluster(m.data, scheduler, workers, worker_memory) as cluster:
            return solve_guidance(resolved.cavity, out_dir=Path(out_dir),
                                  regions=resolved.regions, planner=m.planner,
                                  vehicle=m.vehicle, mission_text=render_mission(m),
                                  progress=progress, cluster=cluster)


def run(mission: Mission, out_dir: str | Path, *, progress: bool = True,
        source: str = "mission", scheduler: str | None = None, workers: int | None = None,
        worker_memory: str = "2GB") -> ExperimentResult:
    """``icenav run``: check the mission, then run the experiment into ``out_dir``.

    The output folder's lock is taken first, so a second run into the same folder stops
    before it loads anything; the stages cached in ``<out>/cache`` make a rerun resume.
    ``scheduler`` (a dask scheduler address or scheduler file) or ``workers`` (a local cluster
    of that many processes, ``worker_memory`` each) run the flow statistics and the rollouts
    on dask workers (``icenav.parallel``), with the same results; these are run options, not
    mission keys, since they do not change any result.
    """
    from icenav.experiment import output_lock, run_experiment

    with output_lock(out_dir):
        resolved = resolve(mission, "run", source)
        m = resolved.mission
        with _cluster(m.data, scheduler, workers, worker_memory) as cluster:
            return run_experiment(resolved.cavity, out_dir=Path(out_dir),
                                  experiment=m.experiment, planner=m.planner,
                                  vehicle=m.vehicle, localisation=m.localisation,
                                  start=m.start.position, regions=resolved.regions,
                                  mission_text=render_mission(m), progress=progress,
                                  cluster=cluster)


def report(out_dir: str | Path, *, config: str | Path | None = None, sets: Sequence[str] = (),
           overrides: Mapping[str, Any] | None = None) -> str:
    """``icenav report``: re-draw the table and figures of a finished run without recomputing.

    The cavity background (and the end-region outlines) come from the data source of the
    folder's ``mission.toml`` (or ``config``, with ``sets`` and ``overrides``), provided it
    still opens and has the fingerprint the run recorded; otherwise the figures are drawn
    without it and the returned text says why.
    """
    out = Path(out_dir)
    if not (out / "trajectories.nc").is_file():
        raise InputError(f"{out}: no trajectories.nc here; is it the output folder of a "
                         "finished `icenav run`?")
    from icenav.experiment import output_lock, recorded_fingerprint, redraw_report

    mission_file = Path(config) if config is not None else out / "mission.toml"
    notes = []
    cavity, regions = None, ()
    with output_lock(out):
        if not mission_file.is_file() and config is None:
            notes.append(f"no {mission_file.name} in {out}, so the data source is unknown: "
                         "figures drawn without the cavity background")
        else:
            try:
                mission = load_mission(mission_file, sets=sets, overrides=overrides)
                resolved = resolve(mission, "regions", str(mission_file))
            except MissionError as error:
                notes.append(f"the data source is unavailable ({error}): figures drawn without "
                             "the cavity background")
            else:
                recorded = recorded_fingerprint(out)
                if recorded is not None and recorded != resolved.cavity.fingerprint:
                    notes.append(f"the data at {resolved.cavity.source} changed since the run "
                                 "(its fingerprint differs): figures drawn without the cavity "
                                 "background")
                else:
                    cavity, regions = resolved.cavity, resolved.regions
        text = redraw_report(out, cavity=cavity, regions=regions)
    return "\n".join([text, *notes])
