"""Key paths of the mission schema: each field's documentation and allowed values, ``--set``
assignments (``planner.discount=0.99``, ``end_regions[0].reward=50``), and the nearest allowed
key for a misspelt one."""

from __future__ import annotations

import difflib
import functools
import inspect
import json
import re
import tomllib
import types
import typing
from collections.abc import Sequence
from typing import Literal

import annotated_types
from pydantic import BaseModel

from icenav.config import Mission
from icenav.errors import MissionError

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


def sub_model(annotation) -> tuple[type[BaseModel] | None, bool]:
    """(model, is_array) when ``annotation`` is a model, an optional model (``model | None``)
    or a ``tuple[model, ...]``."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation, False
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        models = [a for a in args if a is not type(None)]
        if len(models) == 1 and isinstance(models[0], type) and issubclass(models[0], BaseModel):
            return models[0], False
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


def path_text(parts: Sequence[str | int]) -> str:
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


def check_key_path(parts: Sequence[str | int]) -> str | None:
    """A problem with a key path of the mission schema, or None when it names a key."""
    model: type[BaseModel] | None = Mission
    walked: list[str | int] = []
    expect_index = False
    for part in parts:
        if expect_index:
            if not isinstance(part, int):
                return (f"{path_text(walked)} is an array of tables: give an index, e.g. "
                        f"{path_text(walked)}[0].{part}")
            walked.append(part)
            expect_index = False
            continue
        if model is None:
            return f"{path_text(walked)} is a single value, it has no key {part!r}"
        if isinstance(part, int):
            return f"{path_text(walked) or 'the mission'} is a table, not an array: [{part}]"
        path = path_text([*walked, part])
        if path in REPLACED_KEYS:
            return f"{path}: set {REPLACED_KEYS[path]} instead (it belongs to the data source)"
        if part not in model.model_fields:
            where = f"[{path_text(walked)}]" if walked else "the mission"
            allowed = sorted(_allowed_keys(model, walked))
            return (f"{path}: unknown key{_suggestion(part, allowed)} (allowed in {where}: "
                    f"{', '.join(allowed)})")
        walked.append(part)
        model, expect_index = sub_model(model.model_fields[part].annotation)
    return None


def _allowed_keys(model: type[BaseModel], walked: Sequence[str | int]) -> list[str]:
    prefix = path_text(walked)
    return [name for name in model.model_fields
            if (f"{prefix}.{name}" if prefix else name) not in REPLACED_KEYS]


def field_at(parts: Sequence[str | int]) -> tuple[type[BaseModel], str] | None:
    """The (model, field name) a key path ends on, if any."""
    model: type[BaseModel] | None = Mission
    found = None
    for part in parts:
        if isinstance(part, int):
            continue
        if model is None or part not in model.model_fields:
            return None
        found = (model, part)
        model, _ = sub_model(model.model_fields[part].annotation)
    return found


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
    problem = check_key_path(parts)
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
                raise MissionError([f"{path_text(parts[:k])} is not an array"], "--set")
            if part == len(target):
                target.append({})
            elif part > len(target):
                raise MissionError([f"{path_text(parts[:k + 1])}: index out of range (there "
                                    f"are {len(target)} entries; {len(target)} appends one)"],
                                   "--set")
            target = target[part]
        else:
            if not isinstance(target, dict):
                raise MissionError([f"{path_text(parts[:k])} is not a table"], "--set")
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
        raise MissionError([f"{path_text(parts[:-1])} is not a table"], "--set")
    else:
        target[last] = value
