"""The README's library section: its example keeps to the public API and runs as printed, and
``help(icenav)`` documents every public class and function it points readers to."""

from __future__ import annotations

import contextlib
import inspect
import io
import pydoc
import re
from pathlib import Path

import pytest
from api_check import api_problems, icenav_names_used

import icenav

README = Path(__file__).resolve().parents[1] / "README.md"
HEADING = "## Using icenav as a library"


def library_examples() -> list[str]:
    """The ```python blocks of the README section under ``HEADING`` (up to the next section)."""
    text = README.read_text(encoding="utf-8")
    assert text.count(f"\n{HEADING}\n") == 1, f"README.md has no single {HEADING!r} section"
    section = text.split(f"\n{HEADING}\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"^```python\n(.*?)^```$", section, flags=re.S | re.M)
    assert blocks, f"no ```python block under {HEADING!r}"
    return blocks


def test_library_example_uses_only_the_public_api():
    for code in library_examples():
        problems = api_problems(code)
        assert problems == [], "\n".join(problems)
        assert {"resolve", "plan", "simulate"} <= icenav_names_used(code)


@pytest.mark.parametrize("code", [
    "import icenav.planning",
    "import icenav.planning as p",
    "from icenav.planning.lattice import NodeKind",
    "from icenav import plan, NodeKind",
    "import icenav\nicenav.planning.solve",
    "import icenav as ic\nic.ocean",
    "import icenav\ngetattr(icenav, 'config')",
])
def test_api_check_finds_private_uses(code):
    assert api_problems(code), code


def test_api_check_accepts_public_uses():
    code = ("import icenav\nimport icenav as ic\nfrom icenav import plan\n"
            "icenav.resolve(ic.Mission()).lattice.shape\nprint(icenav.__version__)\n")
    assert api_problems(code) == []
    assert icenav_names_used(code) == {"resolve", "Mission", "plan", "__version__"}


@pytest.mark.slow
def test_library_example_runs(tmp_path, monkeypatch):
    """Each block runs in a fresh namespace in an empty folder; the example's result, the fraction
    of vehicles that reached the end region, is what it prints and is not nothing."""
    monkeypatch.chdir(tmp_path)
    for code in library_examples():
        namespace: dict = {"__name__": "__main__"}
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            exec(compile(code, str(README), "exec"), namespace)
        reached, rollouts = namespace["reached"], namespace["rollouts"]
        assert isinstance(rollouts, icenav.Rollouts) and rollouts.n == 20
        assert 0.0 <= reached <= 1.0
        assert reached > 0, "the README promises guided vehicles that arrive"
        assert f"{reached:.0%} of {rollouts.n} vehicles reached" in printed.getvalue()
        assert list(tmp_path.iterdir()) == [], "the example writes no files"


def test_help_documents_every_public_class_and_function():
    """``help(icenav)`` lists each class in __all__ under CLASSES and each function under
    FUNCTIONS, each with its own docstring."""
    text = pydoc.render_doc(icenav, renderer=pydoc.plaintext)
    missing = []
    for name in icenav.__all__:
        obj = getattr(icenav, name)
        if inspect.isclass(obj):
            pattern = rf"^ {{4}}class {re.escape(name)}\b"
        elif inspect.isfunction(obj):
            pattern = rf"^ {{4}}{re.escape(name)}\("
        else:
            continue
        if not re.search(pattern, text, flags=re.M):
            missing.append(f"{name}: not in help(icenav)")
        elif not (obj.__doc__ or "").strip():
            missing.append(f"{name}: no docstring")
    assert missing == [], "\n".join(missing)
