"""Shared test fixtures: where the real MITgcm output lives, and skipping when it is absent.

Property tests are deterministic: every Hypothesis test draws the same examples on every run and
machine (``derandomize``), no wall-clock deadline can fail a slow draw on a loaded CI machine, and
no example database carries failures of one run into the next. ``HYPOTHESIS_PROFILE=explore``
draws fresh random examples for local bug hunting.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("deterministic", derandomize=True, deadline=None, database=None,
                          print_blob=True)
settings.register_profile("explore", deadline=None, print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

REPO_ROOT = Path(__file__).resolve().parents[1]


def pytest_configure(config) -> None:
    """A per-session cache of file digests (``ocean.fingerprint``), so the suite neither reads
    nor fills the user's own; subprocesses inherit it."""
    if "ICENAV_CACHE_DIR" not in os.environ:
        folder = tempfile.mkdtemp(prefix="icenav-test-cache-")
        os.environ["ICENAV_CACHE_DIR"] = folder
        config.add_cleanup(lambda: shutil.rmtree(folder, ignore_errors=True))


def pytest_collection_modifyitems(items) -> None:
    """Tag each fault-injection case (``@pytest.mark.fault(category)``) with its category, which
    travels with its report (also from xdist workers) to the summary."""
    for item in items:
        marker = item.get_closest_marker("fault")
        if marker is not None:
            item.user_properties.append(("fault", marker.args[0]))


def pytest_terminal_summary(terminalreporter) -> None:
    """The fault-injection cases by category and outcome."""
    counts: Counter[tuple[str, str]] = Counter()
    for outcome in ("passed", "failed", "error", "skipped", "xfailed"):
        for report in terminalreporter.stats.get(outcome, []):
            category = dict(getattr(report, "user_properties", ())).get("fault")
            if category is not None and (report.when == "call" or outcome != "passed"):
                counts[(category, outcome)] += 1
    if not counts:
        return
    terminalreporter.section("fault-injection cases by category")
    for category in sorted({c for c, _ in counts}):
        outcomes = ", ".join(f"{counts[(category, o)]} {o}" for o in
                             ("passed", "failed", "error", "skipped", "xfailed")
                             if counts[(category, o)])
        terminalreporter.write_line(f"{category:<34} {outcomes}")
    total = sum(counts.values())
    terminalreporter.write_line(f"{'total':<34} {total} cases")


def shared_data_dir(name: str) -> Path:
    """Folder of real MITgcm output ``name`` (``isomip``, ``piglike``).

    Looked up in ``$ICENAV_SHARED_DATA/<name>`` when that variable is set, else in
    ``../shared/data/<name>`` beside the repository root.
    """
    base = os.environ.get("ICENAV_SHARED_DATA")
    root = Path(base) if base else REPO_ROOT.parent / "shared" / "data"
    return root / name


#: Set (to 1) by ``.ci/run``: a test that needs the real MITgcm output fails when it is
#: missing, instead of skipping, so CI cannot go green without it.
REQUIRE_SHARED_DATA = "ICENAV_REQUIRE_SHARED_DATA"


def require_shared_data(name: str) -> Path:
    path = shared_data_dir(name)
    if not (path / "hFacC.data").exists():
        reason = (f"real MITgcm output {name!r} not found at {path} "
                  "(set ICENAV_SHARED_DATA to the folder holding isomip/ and piglike/)")
        if os.environ.get(REQUIRE_SHARED_DATA) == "1":
            pytest.fail(f"{reason}; {REQUIRE_SHARED_DATA}=1 requires it", pytrace=False)
        pytest.skip(reason)
    return path


@pytest.fixture(scope="session")
def isomip_dir() -> Path:
    return require_shared_data("isomip")


@pytest.fixture(scope="session")
def piglike_dir() -> Path:
    return require_shared_data("piglike")
