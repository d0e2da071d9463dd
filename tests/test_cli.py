"""The ``icenav`` command as a user runs it (a subprocess): exit codes 0 / 2 / 1 / 130, every
problem of a mission reported at once without a traceback, the output folder's record
(mission.toml, provenance) and lock, ``report`` re-drawing from a finished folder with and
without its data, and a run killed part-way that resumes to identical results."""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import (
    HANG_GUARD_S,
    RULES,
    TINY_DOCUMENT,
    assert_complete,
    assert_user_error,
    environment,
    final_files,
    icenav,
    icenav_command,
    rule_assignments,
    write_tiny_mission,
)

from icenav.cli import DEFERRED_PACKAGES
from icenav.config import Mission
from icenav.mission import load_mission
from icenav.ocean.files import open_cavity, save_dataset
from icenav.ocean.synthetic import make_synthetic_dataset

#: Subprocesses and end-to-end runs: the slow part of the suite (``-m 'not slow'`` skips it).
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """A folder with the tiny mission (``tiny.toml``) and its cavity as a NetCDF file."""
    folder = tmp_path_factory.mktemp("cli")
    write_tiny_mission(folder)
    mission = load_mission(folder / "tiny.toml")
    save_dataset(make_synthetic_dataset(mission.data.synthetic), folder / "tiny.nc")
    return folder


def run_args(workspace: Path, out: Path, *extra: str) -> list[str]:
    """``icenav run`` on the tiny mission with its cavity read from ``tiny.nc``."""
    return ["run", "--config", "tiny.toml", "--data", str(workspace / "tiny.nc"),
            "--out", str(out), "--quiet", *extra]


@pytest.fixture(scope="module")
def finished(workspace) -> Path:
    """A finished tiny run (the reference for the report and resume tests)."""
    out = workspace / "finished"
    result = icenav(*run_args(workspace, out), cwd=workspace)
    assert result.returncode == 0, result.stderr
    assert "Outputs written to" in result.stdout and "QMDP" in result.stdout
    assert "flow statistics" not in result.stderr  # --quiet: no progress bars
    return out


# ----------------------------------------------------------------------------- exit code 0
def test_init_writes_every_default_and_refuses_to_overwrite(tmp_path):
    result = icenav("init", "mission.toml", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert load_mission(tmp_path / "mission.toml") == Mission()
    assert_user_error(icenav("init", "mission.toml", cwd=tmp_path), "exists already", "--force")
    result = icenav("init", "-", "--set", "planner.discount=0.9", "--cyclic", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    (tmp_path / "changed.toml").write_text(result.stdout)
    assert load_mission(tmp_path / "changed.toml").planner.discount == 0.9


def test_run_records_mission_and_provenance(finished, workspace):
    for path in final_files(finished):
        assert_complete(path)
    names = {p.name for p in finished.iterdir()}
    assert {"mission.toml", "provenance.json", "results.json", "trajectories.nc", "table.txt",
            "trajectories.png", "value_map.png", "policy_map.png"} <= names
    recorded = load_mission(finished / "mission.toml")
    expected = load_mission(workspace / "tiny.toml",
                            overrides={"data.path": str(workspace / "tiny.nc")})
    assert recorded == expected
    provenance = json.loads((finished / "provenance.json").read_text())
    cavity = open_cavity(workspace / "tiny.nc")
    assert provenance["data"]["fingerprint"] == cavity.fingerprint
    assert provenance["icenav_version"] == json.loads(
        (finished / "results.json").read_text())["parameters"]["icenav_version"]
    assert f"fingerprint sha256 {cavity.fingerprint}" in (finished / "mission.toml").read_text()


def test_solve_reuses_the_policy_a_run_cached(finished, workspace):
    folder = workspace / "solve"
    shutil.copytree(finished, folder)
    (folder / "value_map.png").unlink()
    result = icenav("solve", "--config", "tiny.toml", "--data", str(workspace / "tiny.nc"),
                    "--out", str(folder), "--quiet", cwd=workspace)
    assert result.returncode == 0, result.stderr
    assert "policy: loaded from cache" in result.stdout
    assert_complete(folder / "value_map.png")
    assert load_mission(folder / "mission.toml") == load_mission(finished / "mission.toml")


def test_inspect_prints_the_summary(workspace):
    result = icenav("inspect", str(workspace / "tiny.nc"), "--json", cwd=workspace)
    assert result.returncode == 0, result.stderr
    info = json.loads(result.stdout)
    assert info["grid_cells"] == {"nx": 20, "ny": 14, "nz": 19}


def test_inspect_scans_the_record_and_names_a_nan(workspace, tmp_path):
    dataset = open_cavity(workspace / "tiny.nc").dataset.load()
    u = dataset["U"].values.copy()
    wet = np.argwhere(dataset["hFacW"].values > 0)[5]
    u[(3, *wet)] = np.nan
    bad = save_dataset(dataset.assign(U=(dataset["U"].dims, u, dataset["U"].attrs)),
                       tmp_path / "bad.nc")
    result = icenav("inspect", str(bad), cwd=tmp_path)
    assert_user_error(result, f"data.path: {bad}: U holds NaN/Inf in 1 wet cell(s) at snapshot 3",
                      f"index ({wet[0]}, {wet[1]}, {wet[2]})")
    assert result.stdout == ""


def test_report_redraws_from_the_folder_with_and_without_its_data(finished, workspace):
    folder = workspace / "report"
    shutil.copytree(finished, folder)
    for name in ("value_map.png", "policy_map.png", "trajectories.png", "table.txt"):
        (folder / name).unlink()
    result = icenav("report", str(folder), cwd=workspace)
    assert result.returncode == 0, result.stderr
    assert "QMDP" in result.stdout and "without the cavity background" not in result.stdout
    for name in ("value_map.png", "policy_map.png", "trajectories.png", "table.txt"):
        assert_complete(folder / name)
    assert (folder / "table.txt").read_text() == (finished / "table.txt").read_text()
    # the MDP's forecast, recorded by the run, stays under the re-drawn table
    forecast = "Planning model's forecast for MDP from the state nearest the start"
    assert forecast in result.stdout and forecast in (folder / "table.txt").read_text()
    data = workspace / "tiny.nc"
    moved = data.rename(workspace / "elsewhere.nc")
    try:
        (folder / "value_map.png").unlink()
        result = icenav("report", str(folder), cwd=workspace)
    finally:
        moved.rename(data)
    assert result.returncode == 0, result.stderr
    assert "the data source is unavailable" in result.stdout
    assert "tiny.nc: no such NetCDF file" in result.stdout
    assert "figures drawn without the cavity background" in result.stdout
    assert_complete(folder / "value_map.png")


# ----------------------------------------------------------------------------- exit code 2
@pytest.mark.fault("bad settings")
def test_mission_problems_are_all_reported_without_a_traceback(tmp_path):
    (tmp_path / "bad.toml").write_text(
        "[planer]\ndiscount = 0.9\n"
        "[planner]\ndiscount = 1.5\ndecision_period_h = 4\n"
        "[vehicle]\nascent_rate_m_s = -0.1\ndepth_rating_m = \"2000\"\n"
        "[experiment]\nrollouts = 10.5\ncyclic = true\nhorizon_days = nan\n"
        "[[end_regions]]\nname = \"a\"\nbox = [10, 5, 0, 1]\n"
        "[[end_regions]]\nname = \"b\"\npolygon = [[0, 0], [1, 1]]\nzmin_m = 100\n")
    result = icenav("run", "--config", "bad.toml", "--set", "localisation.sigma_x_m=-1",
                    cwd=tmp_path)
    assert_user_error(result, "bad.toml: 12 problems",
                      "planer: unknown key; did you mean 'planner'",
                      "planner.discount = 1.5: Input should be less than 1 (allowed: number, "
                      "> 0, < 1",
                      "planner.decision_period_h: unknown key; did you mean 'decision_period_s'",
                      "vehicle.ascent_rate_m_s = -0.1", 'vehicle.depth_rating_m = "2000"',
                      "experiment.rollouts = 10.5", "experiment.cyclic: set data.cyclic",
                      "experiment.horizon_days = nan: must be a finite number",
                      "end_regions[0].box = [10.0, 5.0, 0.0, 1.0]: need [xmin, xmax, ymin, ymax]",
                      "end_regions[1].polygon", "end_regions[1].zmin_m = 100",
                      "localisation.sigma_x_m = -1")


def rule_groups() -> list[tuple[dict, list[str]]]:
    """The schema rules of ``RULES`` packed into few missions, at most one rule per section in
    each (rules on one section could hide each other's model-level checks)."""
    groups: list[tuple[dict, list[str]]] = []
    for document, fragments in RULES:
        for merged, expected in groups:
            if not set(document) & set(merged):
                merged.update(document)
                expected.extend(fragments)
                break
        else:
            groups.append((dict(document), list(fragments)))
    return groups


@pytest.mark.fault("bad settings")
@pytest.mark.parametrize(("document", "fragments"), rule_groups(),
                         ids=lambda v: ",".join(v) if isinstance(v, dict) else "")
def test_every_schema_rule_through_the_command_line(tmp_path, document, fragments):
    arguments = [a for assignment in rule_assignments(document) for a in ("--set", assignment)]
    assert_user_error(icenav("run", *arguments, cwd=tmp_path), *fragments)


@pytest.mark.fault("bad command lines")
@pytest.mark.parametrize(("arguments", "fragments"), [
    (["run", "--set", "planner.discont=0.9"],
     ["--set planner.discont=0.9: planner.discont: unknown key; did you mean 'discount'"]),
    (["solve", "--set", "end_regions.reward=5"], ["end_regions is an array of tables"]),
    (["run", "--start", "1,2"], ["--start: expected 3 comma-separated numbers, got 2"]),
    (["run", "--target", "a,b,c,d"], ["--target: expected comma-separated numbers"]),
    (["run", "--config", "missing.toml"], ["no such mission file: missing.toml"]),
    (["inspect", "no/such/run"], ["data.path = ", "no/such/run\": no such file or folder"]),
    (["report", "."], ["no trajectories.nc here"]),
])
def test_bad_command_lines_exit_2(tmp_path, arguments, fragments):
    assert_user_error(icenav(*arguments, cwd=tmp_path), *fragments)


@pytest.mark.parametrize("command", ["run", "solve", "inspect", "init", "release", "fleet",
                                     "full-mission"])
def test_a_mistake_in_the_mission_is_reported_before_the_library_loads(tmp_path, command):
    """Checking a mission needs only its models: its mistakes are reported without importing
    the library and its stack (``icenav.app``, xarray, numba, SciPy: about 3 s)."""
    heavy = ("icenav.app", "icenav.mission.resolved", "xarray", "numba", "scipy", "matplotlib")
    code = (f"import sys; from icenav.cli import main; "
            f"code = main([{command!r}, '--set', 'planner.discount=2', '--quiet']); "
            f"print(code, [m for m in {heavy!r} if m in sys.modules])")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                            text=True, timeout=HANG_GUARD_S, env=environment())
    assert "planner.discount = 2: Input should be less than 1" in result.stderr, result.stderr
    assert result.stdout.split(maxsplit=1) == ["2", "[]\n"], result.stdout


def test_unknown_option_is_a_usage_error(tmp_path):
    result = icenav("run", "--rollout", "5", cwd=tmp_path)  # no abbreviations of --rollouts
    assert result.returncode == 2 and "unrecognized arguments" in result.stderr


def test_problems_against_the_data_are_all_reported(workspace):
    result = icenav(
        "run", "--config", "tiny.toml", "--set", "planner.stride_xy_m=1e6",
        "--set", "planner.stride_z_m=5000",
        "--set", "vehicle.depth_rating_m=300", "--start", "30000,45000,-500",
        "--set", 'end_regions[1]={name="land", box=[24000, 36000, 42000, 54000]}',
        "--set", "data.cyclic=false", "--horizon-days", "5", cwd=workspace)
    assert_user_error(result, "tiny.toml: 6 problems",
                      "planner.stride_xy_m = 1e+06: larger than the domain",
                      "planner.stride_z_m = 5000: larger than the usable depth range",
                      "end_regions[0] ('grounding_zone'): unreachable by the depth rating",
                      "end_regions[1] ('land'): holds no navigable water",
                      "start.position = [30000.0, 45000.0, -500.0]: not in navigable water",
                      "experiment.horizon_days = 5: the record spans 1.875 days (16 snapshots), "
                      "shorter than the horizon: loop it with data.cyclic = true (--cyclic)")


@pytest.mark.fault("odd output locations")
def test_a_busy_output_folder_is_refused(workspace, tmp_path):
    out = tmp_path / "busy"
    out.mkdir()
    with open(out / ".icenav.lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        lock.write("pid 1234 on a-test since now")
        lock.flush()
        started = time.perf_counter()
        result = icenav(*run_args(workspace, out), cwd=workspace)
        assert_user_error(result, f"{out} is in use by another icenav run (pid 1234 on a-test")
        assert not (out / "mission.toml").exists()  # refused before touching anything
        assert time.perf_counter() - started < 30


# ----------------------------------------------------------------------------- exit code 1
@pytest.mark.parametrize("bug", ["1 / 0", "int('not a number')"])
def test_an_internal_error_exits_1_with_its_traceback(tmp_path, bug):
    code = ("import sys, icenav.cli as cli\n"
            "def broken(args):\n"
            f"    return {bug}\n"
            "cli.cmd_inspect = broken\n"
            "sys.exit(cli.main(['inspect']))\n")
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                            text=True, timeout=HANG_GUARD_S, env=environment())
    assert result.returncode == 1, result.stderr
    assert "icenav: internal error" in result.stderr and "Traceback" in result.stderr


# ----------------------------------------------------------------------------- interruption
INTERRUPTED_MESSAGE = ("icenav: interrupted; finished stages are cached, rerun the same "
                       "command to resume")


def run_as_inspect(tmp_path: Path, script: str) -> subprocess.CompletedProcess:
    """``icenav inspect`` in a fresh interpreter with its command replaced by ``command(args)``
    of ``script`` (which may import gc, os, signal, sys, time, types)."""
    code = ("import gc, os, signal, sys, time, types, icenav.cli as cli\n" + script
            + "cli.cmd_inspect = command\nsys.exit(cli.main(['inspect']))\n")
    return subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                          text=True, timeout=HANG_GUARD_S, env=environment())


@pytest.mark.fault("kills at each stage")
def test_ctrl_c_inside_a_finalizer_stops_the_run_without_a_traceback(tmp_path):
    """Regression: a Ctrl-C landing while a finalizer ran (numba freeing compiled objects)
    printed "Exception ignored ... Traceback" and, before that, was lost altogether. The
    interrupt here is raised inside ``__del__``; the run must still stop at once, exit 130."""
    result = run_as_inspect(tmp_path, "class Dies:\n"
                                      "    def __del__(self):\n"
                                      "        os.kill(os.getpid(), signal.SIGINT)\n"
                                      "        time.sleep(0.2)\n"
                                      "def command(args):\n"
                                      "    Dies()\n"
                                      "    for _ in range(500):\n"
                                      "        time.sleep(0.01)\n"
                                      "    print('finished')\n"
                                      "    return 0\n")
    assert result.returncode == 130, result.stderr
    assert "finished" not in result.stdout
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr
    assert "icenav: interrupted; finished stages are cached" in result.stderr


@pytest.mark.fault("kills at each stage")
def test_ctrl_c_cutting_a_constructor_short_leaves_no_traceback(tmp_path):
    """Regression (seen once in 20 suite runs, llvmlite's ``ObjectRef.__del__``): a Ctrl-C
    landing inside a constructor leaves a half-built object whose finalizer fails when it is
    collected, after ``main`` returned. Nothing of that may reach the user: exit 130 with the
    one message. Here the object sits in a reference cycle and the collector is off, so
    nothing but an explicit collection finalizes it before the interpreter exits."""
    result = run_as_inspect(tmp_path, "class HalfBuilt:\n"
                                      "    def __init__(self):\n"
                                      "        self.cycle = self\n"
                                      "        os.kill(os.getpid(), signal.SIGINT)\n"
                                      "        time.sleep(0.2)\n"
                                      "        self.pointer = 1\n"
                                      "    def __del__(self):\n"
                                      "        self.pointer\n"
                                      "def command(args):\n"
                                      "    HalfBuilt()\n"
                                      "    return 0\n"
                                      "gc.disable()\n")
    assert result.returncode == 130, result.stderr
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr
    assert result.stderr.strip() == INTERRUPTED_MESSAGE


@pytest.mark.fault("kills at each stage")
@pytest.mark.parametrize("package", DEFERRED_PACKAGES)
def test_ctrl_c_inside_a_package_that_holds_locks_waits_until_it_has_returned(tmp_path,
                                                                              package):
    """Regressions: a run killed by SIGSEGV after Ctrl-C (once in 30 suite runs) and an
    llvmlite traceback (once in 25), from a Ctrl-C landing inside numba or llvmlite; and a run
    that never ended (once in about 30 Ctrl-C tests), from one landing in xarray's
    ``CombinedLock.acquire`` between its two locks while ``to_netcdf`` wrote the flow
    statistics: the first lock stayed taken and the ``close()`` of its ``finally`` waited on it.
    The interrupt is delivered once that code has returned. The "library" here is a function
    of a module named after the package that takes a lock, is interrupted, then releases it;
    the run then stops, exit 130, with the lock free."""
    result = run_as_inspect(tmp_path, "import threading\n"
                                      "lock = threading.Lock()\n"
                                      f"library = types.ModuleType('{package}.fake_library')\n"
                                      "exec('def work(lock):\\n'\n"
                                      "     '    import os, signal, time\\n'\n"
                                      "     '    lock.acquire()\\n'\n"
                                      "     '    os.kill(os.getpid(), signal.SIGINT)\\n'\n"
                                      "     '    time.sleep(0.3)\\n'\n"
                                      "     '    lock.release()\\n'\n"
                                      "     '    print(\"released\", flush=True)\\n',\n"
                                      "     library.__dict__)\n"
                                      "def command(args):\n"
                                      "    try:\n"
                                      "        library.work(lock)\n"
                                      "        for _ in range(500):\n"
                                      "            time.sleep(0.01)\n"
                                      "        print('finished')\n"
                                      "    finally:\n"
                                      "        free = lock.acquire(timeout=5)\n"
                                      "        print('free' if free else 'held')\n"
                                      "    return 0\n")
    assert result.returncode == 130, result.stderr
    assert result.stdout.split() == ["released", "free"]
    assert result.stderr.strip() == INTERRUPTED_MESSAGE


def start_and_wait_for_flow_statistics(workspace: Path, out: Path) -> subprocess.Popen:
    process = subprocess.Popen(icenav_command(*run_args(workspace, out)), cwd=workspace,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                               env=environment())
    deadline = time.monotonic() + HANG_GUARD_S
    while not list((out / "cache").glob("flowstats-*.nc")):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "the flow statistics were never written"
        time.sleep(0.01)
    return process


@pytest.mark.fault("kills at each stage")
def test_a_killed_run_leaves_no_truncated_output_and_resumes_to_the_same_results(
        workspace, finished):
    out = workspace / "killed"
    process = start_and_wait_for_flow_statistics(workspace, out)
    process.send_signal(signal.SIGKILL)
    process.communicate(timeout=HANG_GUARD_S)
    assert process.returncode == -signal.SIGKILL
    assert not (out / "results.json").exists(), "the run finished before it was killed"
    for path in final_files(out):  # whatever has its final name is whole
        assert_complete(path)
    result = icenav(*run_args(workspace, out), cwd=workspace)  # the lock died with the process
    assert result.returncode == 0, result.stderr
    resumed = json.loads((out / "results.json").read_text())
    reference = json.loads((finished / "results.json").read_text())
    assert resumed["policies"] == reference["policies"]
    assert resumed["parameters"]["stages_from_cache"]["flow_statistics"] is True
    assert resumed["parameters"]["policy_store"]["array_hash"] == \
        reference["parameters"]["policy_store"]["array_hash"]
    for path in final_files(out):
        assert_complete(path)


def sha256_of(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def assert_whole_or_marked(out: Path, workspace: Path) -> str:
    """The folder is complete and consistent (every output listed in provenance.json with its
    SHA-256, one run id throughout) or marked INCOMPLETE (``report`` refuses it, and no output
    of an earlier run remains beside the new ones); returns which."""
    from icenav.report import read_trajectory_parameters

    for path in final_files(out):
        assert_complete(path)
    mark = out / "INCOMPLETE"
    if mark.exists():
        run_id = json.loads(mark.read_text())["run_id"]
        assert_user_error(icenav("report", str(out), cwd=workspace), "INCOMPLETE",
                          "did not finish")
        if (out / "trajectories.nc").exists():
            assert read_trajectory_parameters(out / "trajectories.nc")["run_id"] == run_id
        started = mark.stat().st_mtime  # written before this run removed or wrote anything
        for path in final_files(out):
            if path.parent == out and path.name != "INCOMPLETE":
                assert path.stat().st_mtime >= started, \
                    f"{path.name} of an earlier run sits beside the new outputs"
        return "marked"
    provenance = json.loads((out / "provenance.json").read_text())
    outputs = provenance["outputs"]
    assert {"results.json", "trajectories.nc", "table.txt", "mission.toml"} <= outputs.keys()
    for name, digest in outputs.items():
        assert sha256_of(out / name) == digest, name
    run_id = provenance["run_id"]
    assert json.loads((out / "results.json").read_text())["parameters"]["run_id"] == run_id
    assert read_trajectory_parameters(out / "trajectories.nc")["run_id"] == run_id
    return "complete"


def renewed_since(folder: Path, pattern: str, started: float) -> bool:
    """Whether a file matching ``pattern`` in ``folder`` was written at or after ``started``
    (epoch s). A file that is listed but gone before its stat (an earlier run's output, which
    the run removes as it starts writing over the folder) is not renewed."""
    for path in folder.glob(pattern):
        try:
            if path.stat().st_mtime >= started:
                return True
        except FileNotFoundError:
            continue
    return False


def test_a_file_gone_between_listing_and_stat_is_not_renewed(tmp_path):
    """The kill test's poll once died with FileNotFoundError when an earlier run's figure was
    removed between the glob and the stat (a dangling link is listed and cannot be stat-ed)."""
    (tmp_path / "gone.png").symlink_to(tmp_path / "removed.png")
    started = time.time()
    assert not renewed_since(tmp_path, "*.png", started)
    (tmp_path / "new.png").write_bytes(b"png")
    os.utime(tmp_path / "new.png", (started + 1, started + 1))
    assert renewed_since(tmp_path, "*.png", started)


KILL_POINTS = {  # the file whose appearance (or renewal) is the moment to kill
    "record scanned": "cache/record-ok-*.json",
    "flow statistics": "cache/flowstats-*.nc",
    "policy solved": "cache/policy-*.nc",
    "trajectories written": "trajectories.nc",
    "table written": "table.txt",
    "figures written": "*.png",
    "results written": "results.json",
}


@pytest.mark.fault("kills at each stage")
@pytest.mark.parametrize(("stage", "over_an_earlier_run"), [
    *((stage, False) for stage in KILL_POINTS),
    *((stage, True) for stage in KILL_POINTS if not KILL_POINTS[stage].startswith("cache/")),
])
def test_a_kill_at_any_stage_leaves_a_folder_whole_or_marked_incomplete(
        workspace, finished, tmp_path, stage, over_an_earlier_run):
    out = tmp_path / "out"
    extra: tuple[str, ...] = ()
    if over_an_earlier_run:  # the policy is cached: the kill lands among the outputs
        shutil.copytree(finished, out)
        extra = ("--set", "experiment.seed=7")
    started = time.time()
    process = subprocess.Popen(icenav_command(*run_args(workspace, out, *extra)),
                               cwd=workspace, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True, env=environment())
    deadline = time.monotonic() + HANG_GUARD_S
    while process.poll() is None and time.monotonic() < deadline:
        if renewed_since(out, KILL_POINTS[stage], started):
            process.send_signal(signal.SIGKILL)
            break
        time.sleep(0.005)
    process.communicate(timeout=HANG_GUARD_S)
    state = assert_whole_or_marked(out, workspace)
    # killed as results.json (the last output) appears, the run may have finished already
    assert process.returncode == -signal.SIGKILL or stage == "results written"
    assert state == "marked" or stage == "results written"
    result = icenav(*run_args(workspace, out, *extra), cwd=workspace)
    assert result.returncode == 0, result.stderr
    if state == "marked":
        assert "did not finish" in result.stderr and "its outputs are replaced" in result.stderr
    assert assert_whole_or_marked(out, workspace) == "complete"


@pytest.mark.fault("kills at each stage")
def test_ctrl_c_exits_130_with_a_message_and_releases_the_lock(workspace):
    out = workspace / "interrupted"
    process = start_and_wait_for_flow_statistics(workspace, out)
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=HANG_GUARD_S)
    assert process.returncode == 130, stderr
    assert "icenav: interrupted; finished stages are cached, rerun" in stderr
    assert "Traceback" not in stderr
    assert not [p for p in out.rglob(".*.tmp*")], "temporary files left behind"
    with open(out / ".icenav.lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free again
    for path in final_files(out):
        assert_complete(path)
    assert os.path.getsize(out / "mission.toml") > 0
    assert TINY_DOCUMENT["experiment"]["rollouts"] == load_mission(
        out / "mission.toml").experiment.rollouts
