"""The switch that ``.ci/run`` sets: without the real MITgcm output a test that needs it fails
loudly in CI (``ICENAV_REQUIRE_SHARED_DATA=1``) and skips, saying why, everywhere else."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from conftest import REPO_ROOT, REQUIRE_SHARED_DATA
from support import HANG_GUARD_S

NEEDS_DATA = "tests/ocean/test_readers.py::test_piglike_dimensions_times_and_grid"


def pytest_on_missing_data(tmp_path, required: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "ICENAV_SHARED_DATA": str(tmp_path / "nowhere"),
           REQUIRE_SHARED_DATA: required}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-p", "no:xdist", "-rs", NEEDS_DATA], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=HANG_GUARD_S)


@pytest.mark.slow
def test_missing_shared_data_fails_in_ci_and_skips_elsewhere(tmp_path):
    ci = pytest_on_missing_data(tmp_path, "1")
    assert ci.returncode == 1, ci.stdout
    assert f"{REQUIRE_SHARED_DATA}=1 requires it" in ci.stdout and "1 error" in ci.stdout
    elsewhere = pytest_on_missing_data(tmp_path, "0")
    assert elsewhere.returncode == 0, elsewhere.stdout
    assert "1 skipped" in elsewhere.stdout and "not found at" in elsewhere.stdout
