"""Reading and checking a mission: the file, the ``--set`` overrides and the dedicated options,
validated as a whole against the schema of :mod:`icenav.config` (every problem at once, each
naming its key path and what is allowed)."""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from icenav.config import EndRegionConfig, Mission
from icenav.errors import MissionError
from icenav.mission.keys import (
    REPLACED_KEYS,
    allowed_text,
    check_key_path,
    field_at,
    field_docs,
    parse_value,
    path_text,
    set_key,
    sub_model,
)


def _tuples(value):
    """TOML arrays as tuples, recursively (the schema's arrays are tuples; strict mode)."""
    if isinstance(value, list):
        return tuple(_tuples(v) for v in value)
    if isinstance(value, dict):
        return {k: _tuples(v) for k, v in value.items()}
    return value


def _non_finite(value, parts: list[str | int]) -> list[str]:
    if isinstance(value, float) and not math.isfinite(value):
        return [f"{path_text(parts)} = {value}: must be a finite number"]
    if isinstance(value, (list, tuple)):
        return [p for k, v in enumerate(value) for p in _non_finite(v, [*parts, k])]
    if isinstance(value, dict):
        return [p for k, v in value.items() for p in _non_finite(v, [*parts, k])]
    return []


def read_document(path: str | Path) -> dict:
    """The raw content of a mission file, with ``data.path`` and ``plan.path`` made absolute
    (relative to the file's folder).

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
    def absolute(text: str) -> str:
        source = Path(text).expanduser()
        return text if source.is_absolute() else str((path.parent / source).absolute())

    for name in ("data", "plan"):
        section = document.get(name)
        value = section.get("path") if isinstance(section, dict) else None
        if isinstance(value, str) and value:
            section["path"] = absolute(value)
        elif isinstance(value, list) and all(isinstance(v, str) and v for v in value):
            section["path"] = [absolute(v) for v in value]
    return document


def _error_text(prefix: list[str | int], error: dict) -> str:
    parts = [*prefix, *error["loc"]]
    path = path_text(parts) or "the mission"
    kind = error["type"]
    if kind == "extra_forbidden":
        return check_key_path(parts) or f"{path}: unknown key"
    message = error["msg"].removeprefix("Value error, ")
    found = field_at(parts)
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
        problems.append(f"{path_text(prefix)}: expected a table ([{path_text(prefix)}] with "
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
            problems.append(check_key_path([name]) or f"{name}: unknown section")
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
        model, _ = sub_model(Mission.model_fields[name].annotation)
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
    plan = document.get("plan")
    if isinstance(plan, dict) and plan.get("path") is None and (
            plan.get("format", "auto") != "auto" or plan.get("delta_t_s") is not None):
        problems.append("plan.format / plan.delta_t_s: apply only to a planning data file "
                        "(plan.path)")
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
    for name in ("data", "plan"):
        section = document.get(name)
        if f"{name}.path" in assigned and isinstance(section, dict):
            section.pop("synthetic", None)  # a new data path replaces the built-in scenario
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
