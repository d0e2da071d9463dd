"""The ``icenav`` command line: parses arguments, loads the mission, calls the library (no
science here).

Every command reads a mission (:mod:`icenav.mission`) and calls its library function in
:mod:`icenav.app`; both are imported inside the commands, the library only once the mission has
passed its checks, so ``--help``, usage errors and a mission's mistakes answer without loading
it (in a fraction of a second rather than the library's 3 s). The mission is: the file of
``--config FILE`` (default: all defaults), then the ``--set key.path=value`` overrides in order
(the value a TOML value), then the command's dedicated options (``--data``, ``--rollouts``,
``--start``, ...), which are overrides of key paths too. The whole mission is checked before
anything runs.

Exit codes: 0 success; 2 bad input (mission, command-line value, data, output folder in use),
with a message and no traceback; 1 internal error, with its traceback; 130 interrupted (the
finished stages stay cached: rerun the same command to resume).
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import logging
import signal
import sys
import warnings
from pathlib import Path

from pydantic import ValidationError

from icenav._version import __version__
from icenav.errors import InputError, UsageError

log = logging.getLogger("icenav")

EXIT_OK, EXIT_INTERNAL, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130
#: After a Ctrl-C swallowed by a finalizer or deferred, how long before it is delivered again, s.
REDELIVERY_DELAY_S = 0.05
#: A Ctrl-C landing in code of these packages waits until it has returned (see
#: ``_InterruptRecorder``): they hold locks or native state across Python statements, which an
#: exception raised in between leaves taken or half built (numba, llvmlite: LLVM objects; the
#: I/O stack: e.g. xarray's ``CombinedLock`` takes its locks one by one, so an interrupt between
#: two left the first held and the ``close()`` that followed waited on it forever; the standard
#: library's threads, queues, futures and logging; tqdm's write locks; matplotlib's lock file on
#: its font cache).
DEFERRED_PACKAGES = ("numba", "llvmlite", "xarray", "dask", "xmitgcm", "netCDF4", "h5netcdf",
                     "h5py", "zarr", "numcodecs", "fsspec", "threading", "queue", "concurrent",
                     "logging", "tqdm", "matplotlib")

#: Dedicated options and the mission key each one sets.
OPTION_KEYS = {"data": "data.path", "delta_t": "data.delta_t_s",
               "rollouts": "experiment.rollouts", "seed": "experiment.seed",
               "horizon_days": "experiment.horizon_days", "vehicles": "fleet.vehicles"}


def _floats(text: str, counts: tuple[int, ...], option: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if len(values) not in counts:
        allowed = " or ".join(str(c) for c in counts)
        raise UsageError(f"{option}: expected {allowed} comma-separated numbers, got {len(values)}")
    return values


def _overrides(args: argparse.Namespace) -> dict:
    """The mission key paths the dedicated options set."""
    overrides = {}
    for option, key in OPTION_KEYS.items():
        value = getattr(args, option, None)
        if value is not None:
            overrides[key] = str(value.absolute()) if isinstance(value, Path) else value
    if getattr(args, "cyclic", False):
        overrides["data.cyclic"] = True
    if getattr(args, "plan_data", None):
        paths = [str(p.absolute()) for p in args.plan_data]
        overrides["plan.path"] = paths[0] if len(paths) == 1 else paths
    if getattr(args, "compare_in_sample", False):
        overrides["experiment.compare_in_sample"] = True
    if getattr(args, "oracle", False):
        overrides["experiment.oracle"] = True
    if getattr(args, "start", None):
        overrides["start.position"] = _floats(args.start, (3,), "--start")
    if getattr(args, "target", None):
        from icenav.mission import target_region

        overrides["end_regions"] = [target_region(_floats(args.target, (4, 6), "--target"))]
    return overrides


def _mission(args: argparse.Namespace):
    from icenav.mission import load_mission

    return load_mission(args.config, sets=args.set or (), overrides=_overrides(args))


def _source(args: argparse.Namespace) -> str:
    return str(args.config) if args.config else "mission (defaults and command line)"


# ------------------------------------------------------------------------ commands
def cmd_init(args: argparse.Namespace) -> int:
    from icenav.mission import render_mission

    mission = _mission(args)
    if str(args.file) == "-":
        sys.stdout.write(render_mission(mission))
        return EXIT_OK
    from icenav import app

    app.init(args.file, mission, overwrite=args.force)
    print(f"wrote {args.file}: every key with its default, unit and meaning; edit it and run "
          f"`icenav run --config {args.file}`")
    return EXIT_OK


def cmd_inspect(args: argparse.Namespace) -> int:
    mission = _mission(args)
    from icenav import app
    from icenav.ocean.summary import format_summary

    info = app.inspect_data(mission, _source(args))
    print(json.dumps(info, indent=2) if args.json else format_summary(info))
    return EXIT_OK


def cmd_solve(args: argparse.Namespace) -> int:
    mission = _mission(args)
    from icenav import app

    print(app.solve(mission, args.out, progress=not args.quiet, source=_source(args),
                scheduler=args.scheduler, workers=args.workers, worker_memory=args.worker_memory))
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    mission = _mission(args)
    from icenav import app

    result = app.run(mission, args.out, progress=not args.quiet, source=_source(args),
                 scheduler=args.scheduler, workers=args.workers, worker_memory=args.worker_memory)
    print(result.table_text)
    print(f"\nOutputs written to {args.out}")
    return EXIT_OK


def cmd_release(args: argparse.Namespace) -> int:
    mission = _mission(args)
    from icenav import app

    result = app.release(mission, args.out, progress=not args.quiet, source=_source(args))
    print(result.text)
    print(f"\nOutputs written to {args.out} (release.csv, release.json, release_map.png, "
          "release_times.png, release_sweep.csv, release_sweep.png)")
    return EXIT_OK


def cmd_fleet(args: argparse.Namespace) -> int:
    mission = _mission(args)
    from icenav import app

    result = app.fleet(mission, args.out, progress=not args.quiet, source=_source(args))
    print(result.text)
    print(f"\nOutputs written to {args.out} (fleet.json, fleet.csv, fleet.png)")
    return EXIT_OK


def cmd_full_mission(args: argparse.Namespace) -> int:
    mission = _mission(args)
    from icenav import app

    result = app.full_mission(mission, args.out, progress=not args.quiet,
                              source=_source(args))
    print(result.text)
    print(f"\nOutputs written to {args.out} (full_mission.json, full_mission.csv, "
          "trajectories_ingress.png, trajectories_egress.png)")
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    from icenav import app

    result = app.sweep(args.keys.split(","), args.values, args.out, config=args.config,
                       sets=args.set or (), overrides=_overrides(args), progress=not args.quiet,
                       source=_source(args), scheduler=args.scheduler, workers=args.workers,
                       worker_memory=args.worker_memory)
    print(result.table_text)
    print(f"Outputs written to {args.out} (sweep.txt, sweep.csv, sweep.json, sweep.png; one "
          f"run folder per value: {', '.join(result.runs)})")
    return EXIT_OK


def cmd_report(args: argparse.Namespace) -> int:
    from icenav import app

    print(app.report(args.out_dir, config=args.config, sets=args.set or (),
                 overrides=_overrides(args)))
    return EXIT_OK


# ------------------------------------------------------------------------ parser
def _add_common(p: argparse.ArgumentParser, *, mission_help: str = "") -> None:
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="mission file (TOML; `icenav init` writes one with every key) "
                        + (mission_help or "(default: all defaults)"))
    p.add_argument("--set", metavar="KEY.PATH=VALUE", action="append",
                   help="override one mission key, e.g. planner.discount=0.99 or "
                        "end_regions[0].reward=50 (the value a TOML value; repeatable)")
    verbosity = p.add_mutually_exclusive_group()
    verbosity.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                           help="only results and errors (no progress bars)")
    verbosity.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                           help="more detail")


def _add_data_options(p: argparse.ArgumentParser, *, plan: bool = False) -> None:
    p.add_argument("--data", metavar="PATH", type=Path,
                   help="MITgcm output folder (.data/.meta), or a NetCDF (.nc) / Zarr (.zarr) "
                        "cavity file: the flow the vehicles fly in (data.path; default: the "
                        "built-in synthetic Pine-Island-like cavity)")
    if plan:
        p.add_argument("--plan-data", metavar="PATH", type=Path, action="append",
                       help="plan on this model output instead (plan.path; repeat it to pool "
                            "several records on one grid; --delta-t and --cyclic apply to it "
                            "too unless [plan] sets its own)")
    _add_time_options(p)


def _add_time_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--delta-t", metavar="SECONDS", type=float,
                   help="MITgcm model time step, to turn iteration numbers into times "
                        "(data.delta_t_s; default: deltaT from the folder's `data` namelist)")
    p.add_argument("--cyclic", action="store_true",
                   help="treat the record as periodic (data.cyclic = true): loop a record "
                        "shorter than the horizon")


def _add_out(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, default=Path("icenav-output"), metavar="DIR",
                   help="output folder (default: icenav-output); one run at a time per folder")


def _add_target(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", metavar="XMIN,XMAX,YMIN,YMAX[,ZMIN,ZMAX]",
                   help="one box end region in the dataset's horizontal coordinates (degrees "
                        "on a spherical grid, metres on a Cartesian one), z in m negative "
                        "down; replaces the mission's end_regions (default: the grounding zone)")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive whole number, got {text!r}")
    return value


def _add_cluster_options(p: argparse.ArgumentParser) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("--scheduler", metavar="ADDRESS",
                       help="run the flow statistics (and rollouts) on this dask.distributed "
                            "scheduler (tcp://host:8786, or a scheduler .json file; e.g. "
                            "started by dask-jobqueue); same results as in-process")
    group.add_argument("--workers", type=_positive_int, metavar="N",
                       help="run them on a local cluster of N worker processes")
    p.add_argument("--worker-memory", default="2GB", metavar="SIZE",
                   help="memory limit of each --workers process (default: 2GB); a quarter of "
                        "the workers' limit is their snapshot cache")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="icenav", allow_abbrev=False,
        description="Guidance of buoyancy-controlled vehicles under ice shelves using ocean "
                    "currents (stochastic MDP + QMDP, Rossi et al.).",
        epilog="Exit codes: 0 success, 2 bad input, 1 internal error, 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"icenav {__version__}")
    verbosity = parser.add_mutually_exclusive_group()
    verbosity.add_argument("-q", "--quiet", action="store_true", help="only results and errors")
    verbosity.add_argument("-v", "--verbose", action="store_true", help="more detail")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=functools.partial(argparse.ArgumentParser,
                                                               allow_abbrev=False))

    p = sub.add_parser("init", help="write a mission file with every key, its default, unit "
                                    "and meaning")
    p.add_argument("file", nargs="?", type=Path, default=Path("mission.toml"), metavar="FILE",
                   help="where to write it (default: mission.toml; '-' for standard output)")
    p.add_argument("--force", action="store_true", help="replace FILE if it exists")
    _add_data_options(p)
    _add_common(p, mission_help="to start from (default: all defaults)")
    p.set_defaults(func=cmd_init)

    p = sub.add_parser("inspect", help="summarise a cavity (grid, geometry, record, speeds)")
    p.add_argument("data", nargs="?", type=Path, metavar="PATH",
                   help="MITgcm folder or .nc/.zarr file (data.path; default: the mission's "
                        "data, the built-in cavity)")
    _add_time_options(p)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    _add_common(p)
    p.set_defaults(func=cmd_inspect)

    p = sub.add_parser("solve", help="build and solve the guidance MDP, write the policy store")
    _add_data_options(p, plan=True)
    _add_out(p)
    _add_target(p)
    _add_cluster_options(p)
    _add_common(p)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("run", help="the paper's Monte Carlo guidance experiment (main job)")
    _add_run_options(p)
    p.set_defaults(func=cmd_run)

    _add_flight_command(sub, "release", cmd_release,
                        "where to release the floats: the MDP's exact reach probability from "
                        "every open-water point, the best one and the mission's start confirmed "
                        "by rollouts")

    p = sub.add_parser("fleet", help="split a fleet released together over the end regions "
                                     "(one policy per zone) and fly it: expected and simulated "
                                     "zones reached")
    _add_data_options(p, plan=True)
    _add_out(p)
    p.add_argument("--vehicles", type=_positive_int, metavar="N",
                   help="vehicles in the fleet (fleet.vehicles)")
    _add_flight_options(p, rollouts=False)
    _add_common(p)
    p.set_defaults(func=cmd_fleet)

    _add_flight_command(sub, "full-mission", cmd_full_mission,
                        "the whole mission: ingress, landed for full_mission.dwell_days, "
                        "egress to open water; outcomes and energy per leg")

    p = sub.add_parser("sweep", help="run the experiment for each value of a mission key: one "
                                     "table and figure of the reached fractions against it")
    p.add_argument("keys", metavar="KEY[,KEY...]",
                   help="the mission key to sweep, or several set to each value together, e.g. "
                        "localisation.sigma_x_m,localisation.sigma_y_m")
    p.add_argument("values", nargs="+", metavar="VALUE",
                   help="the values, each a TOML value (e.g. 0 500 1000 2000)")
    _add_run_options(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("report", help="re-draw the table and figures of a finished run "
                                      "(no recomputation)")
    p.add_argument("out_dir", type=Path, metavar="DIR", help="output folder of `icenav run`")
    _add_data_options(p)
    _add_common(p, mission_help="(default: DIR/mission.toml, the run's own)")
    p.set_defaults(func=cmd_report)
    return parser


def _add_run_options(p: argparse.ArgumentParser) -> None:
    """The options of ``run`` (and ``sweep``)."""
    _add_data_options(p, plan=True)
    _add_out(p)
    p.add_argument("--compare-in-sample", action="store_true",
                   help="with --plan-data (or [plan]): also fly the policies in the planning "
                        "model and report in- and out-of-sample rows side by side "
                        "(experiment.compare_in_sample)")
    p.add_argument("--oracle", action="store_true",
                   help="also compute the clairvoyant oracle and each policy's regret against "
                        "it (experiment.oracle)")
    _add_flight_options(p)
    _add_target(p)
    _add_cluster_options(p)
    _add_common(p)


def _add_flight_command(sub, name: str, func, help_text: str) -> None:
    """A command that plans and flies the mission's policies in-process (``release``,
    ``full-mission``): data, output folder, flight options, target, common options."""
    p = sub.add_parser(name, help=help_text)
    _add_data_options(p, plan=True)
    _add_out(p)
    _add_flight_options(p)
    _add_target(p)
    _add_common(p)
    p.set_defaults(func=func)


def _add_flight_options(p: argparse.ArgumentParser, rollouts: bool = True) -> None:
    """How many vehicles fly, from where, for how long (``run``, ``sweep``, ``release``;
    ``fleet`` without ``--rollouts``)."""
    if rollouts:
        p.add_argument("--rollouts", type=int, metavar="N",
                       help="vehicles per policy (experiment.rollouts)")
    p.add_argument("--seed", type=int, help="random seed (experiment.seed)")
    p.add_argument("--horizon-days", type=float, metavar="D",
                   help="time limit of each rollout (experiment.horizon_days)")
    p.add_argument("--start", metavar="X,Y,Z",
                   help="release point in the dataset's horizontal coordinates, z in m "
                        "(start.position; default: the strongest inflow at the ice front)")


def _is_user_error(error: BaseException) -> bool:
    """Bad input rather than a bug: the input-error family of ``icenav.errors``, and missing
    files or folders."""
    return isinstance(error, (InputError, ValidationError, FileNotFoundError,
                              NotADirectoryError))


def _log_warning(message, category, filename, lineno, file=None, line=None) -> None:
    log.warning("icenav: warning: %s", message)


class _InterruptRecorder:
    """SIGINT handler that remembers the interrupt before raising ``KeyboardInterrupt``.

    Python cannot raise an exception out of a finalizer (``__del__``, e.g. numba's compiled
    objects being freed): a Ctrl-C landing there would be printed as "Exception ignored ..."
    with a traceback, then lost. The flag keeps it for the exit code, and ``unraisable``
    (installed as ``sys.unraisablehook``) silences that report and delivers the interrupt
    again, outside the finalizer, so the run still stops at once.

    A Ctrl-C landing inside numba or llvmlite (compiling, or loading compiled code from its
    cache) would leave LLVM objects half built: their finalizers fail, or worse, when they are
    collected; one landing inside the I/O stack or the threading machinery can leave a lock
    taken that the cleanup then waits on forever. It is therefore delivered once the
    interrupted code has returned from those packages (``DEFERRED_PACKAGES``: looked up in the
    interrupted frames, redelivered every ``REDELIVERY_DELAY_S``). Should a half-built object
    arise anyway (a constructor cut short elsewhere), ``unraisable`` drops every finalizer's
    report once interrupted; ``main`` collects the garbage at once and leaves the hook
    installed for the rest of the (ending) process.
    """

    def __init__(self):
        self.interrupted = False

    def __call__(self, signum, frame):
        self.interrupted = True
        self.again(signum, frame)

    def again(self, signum, frame):
        """SIGALRM: the interrupt redelivered (``_redeliver``), unless still deferred."""
        if _inside(frame, DEFERRED_PACKAGES):
            _redeliver()
            return
        raise KeyboardInterrupt

    def unraisable(self, report) -> None:
        if issubclass(report.exc_type, KeyboardInterrupt):
            # SIGINT again once this hook and the finalizer have returned (raised here, it
            # would be dropped again)
            _redeliver()
            return
        if self.interrupted:  # the teardown of objects the interrupt cut short
            return
        sys.__unraisablehook__(report)


def _inside(frame, packages: tuple[str, ...]) -> bool:
    """Whether ``frame`` or a frame that called it runs code of one of ``packages``."""
    while frame is not None:
        if str(frame.f_globals.get("__name__", "")).partition(".")[0] in packages:
            return True
        frame = frame.f_back
    return False


def _redeliver() -> None:
    """The interrupt again in ``REDELIVERY_DELAY_S``, by SIGALRM (``_InterruptRecorder.again``):
    a timer of the kernel, since a signal handler must not start a thread (it may have
    interrupted the threading module holding its own lock)."""
    signal.setitimer(signal.ITIMER_REAL, REDELIVERY_DELAY_S)


def _report_interrupt() -> int:
    print("icenav: interrupted; finished stages are cached, rerun the same command to "
          "resume", file=sys.stderr)
    return EXIT_INTERRUPTED


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``icenav`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if args.quiet else (logging.DEBUG if args.verbose else logging.INFO),
        format="%(message)s",
    )
    warnings.showwarning = _log_warning
    interrupt = _InterruptRecorder()
    previous = signal.signal(signal.SIGINT, interrupt)
    previous_alarm = signal.signal(signal.SIGALRM, interrupt.again)
    previous_hook, sys.unraisablehook = sys.unraisablehook, interrupt.unraisable
    try:
        code = args.func(args)
        return _report_interrupt() if interrupt.interrupted else code
    except KeyboardInterrupt:
        return _report_interrupt()
    except Exception as error:
        if _is_user_error(error):
            print(f"icenav: error: {error}", file=sys.stderr)
            return EXIT_BAD_INPUT
        log.exception("icenav: internal error (a bug; please report it with this traceback)")
        return EXIT_INTERNAL
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous_alarm)
        signal.signal(signal.SIGINT, previous)
        if interrupt.interrupted:
            gc.collect()  # finalize what the interrupt cut short while its reports are dropped
        else:
            sys.unraisablehook = previous_hook


if __name__ == "__main__":
    sys.exit(main())
