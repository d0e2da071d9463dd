"""Mission files: one TOML file that says everything a run needs, checked as a whole.

A mission has the sections ``[data]`` (with ``[data.synthetic]``), ``[vehicle]``, ``[planner]``,
``[localisation]``, ``[experiment]``, ``[start]`` and ``[[end_regions]]``; every key is optional
and defaults to the models of :mod:`icenav.config` (``icenav init`` writes them all, with their
meaning, from the models' docstrings). Checking happens in two passes and reports every problem
at once, each naming its key path and what is allowed:

1. :func:`load_mission` (``mission.load``) — the file itself: TOML syntax, unknown sections and
   keys (with the nearest allowed name: keys carry their unit, ``_m``, ``_s``, ``_km``,
   ``_days``), types (strict: ``"0.5"`` is not a number, ``1.0`` is not an integer), ranges (the
   models' constraints: positive rates, γ in (0, 1), ...), NaN or Inf, and rules between keys
   (box corners in order, polygons of at least three vertices, unique region names);
2. :func:`resolve` (``mission.resolved``) — against the data, once: the source opens, the
   lattice strides fit the domain, every end region holds navigable water within the depth
   rating and lattice nodes, the start lies in navigable water outside the end regions, and a
   non-periodic record covers the horizon.

The command-line options of ``icenav`` are overrides of key paths (``mission.keys``:
``--set key.path=value``), so a mission file, ``--set`` and the dedicated options all pass
through the same checks; ``mission.render`` writes a mission back as a commented file.

The first pass needs only the configuration models; ``resolve`` and ``ResolvedMission`` are
imported on first use (they bring in the ocean and planning stack, about 1.5 s), so a mission
with a mistake is reported at once.
"""

from __future__ import annotations

from icenav._lazy import lazy_exports
from icenav.mission.keys import field_docs, set_key
from icenav.mission.load import load_mission, target_region, validate
from icenav.mission.render import render_mission, write_mission

_ON_FIRST_USE = dict.fromkeys(("ResolvedMission", "resolve"), "icenav.mission.resolved")

__all__ = ["ResolvedMission", "field_docs", "load_mission", "render_mission", "resolve",
           "set_key", "target_region", "validate", "write_mission"]

__getattr__, __dir__ = lazy_exports(__name__, _ON_FIRST_USE, globals())
