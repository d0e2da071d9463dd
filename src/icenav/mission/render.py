"""Writing a mission as a commented TOML file that reads back to an equal mission: every key
with its meaning, type and allowed values (``icenav init``), or the resolved mission of a run."""

from __future__ import annotations

import inspect
import json
import textwrap
from pathlib import Path

from pydantic import BaseModel

from icenav.atomic import write_text
from icenav.config import DataConfig, EndRegionConfig, Mission
from icenav.errors import InputError
from icenav.mission.keys import REPLACED_KEYS, allowed_text, field_docs, sub_model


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
        if name in skip or sub_model(info.annotation)[0] is not None:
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
    for name in ("data", "plan", "vehicle", "planner", "localisation", "experiment", "start"):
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
        if name == "plan" and mission.plan.synthetic is not None:
            blocks.append(_table_lines(mission.plan.synthetic, "plan.synthetic", False, set()))
    for name in ("fleet", "full_mission"):
        block = _comment(f"[{name}] {field_docs(Mission)[name]}") if comments else []
        block.extend(_table_lines(getattr(mission, name), name, comments, set()))
        blocks.append(block)
    recovery = mission.full_mission.recovery
    if recovery is not None:
        blocks.append(_table_lines(recovery, "full_mission.recovery", comments, set()))
    elif comments:
        blocks.append(_comment(
            f"[full_mission.recovery] {field_docs(type(mission.full_mission))['recovery']} "
            "A table with the keys of an [[end_regions]] block."))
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
    return write_text(path, render_mission(mission or Mission()))
