"""The results table of the Monte Carlo experiment: per-policy summary, JSON, text and CSV.

Times are reported in hours, energies in kJ, fractions in [0, 1]. Every summary is JSON-ready:
plain Python floats and ints, ``None`` where a quantity is undefined (never NaN).
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

from icenav.atomic import write_text
from icenav.errors import InputError
from icenav.simulation.oracle import OracleArrivals, regret
from icenav.simulation.outcomes import OUTCOME_MEANINGS, Outcome, Rollouts

#: How the paper's table names the policies.
POLICY_LABELS = {
    "uncontrolled": "Uncontrolled",
    "depth_fraction": "Const. depth fraction",
    "mdp": "MDP",
    "qmdp": "QMDP",
    "qmdp_pf": "QMDP (particles)",
    "lookahead_pf": "Belief lookahead",
}

#: Columns of the CSV table, in order.
CSV_COLUMNS = (
    "policy", "n", "reached", "reached_fraction", "reached_ci95_low", "reached_ci95_high",
    "median_time_h", "std_time_h", "swept", "swept_fraction", "grounded", "grounded_fraction",
    "timeout", "timeout_fraction", "running", "mean_energy_kj", "oracle_reached_fraction",
    "missed_fraction", "time_ratio_median", "planned_on", "flown_in",
)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n`` (scipy's
    ``binomtest(...).proportion_ci(method="wilson")``); exactly 0 when k = 0 and 1 when k = n.

    Raises:
        ValueError: n < 1, successes outside [0, n], or confidence outside (0, 1).
    """
    if n < 1:
        raise ValueError(f"wilson_interval: n must be at least 1, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: successes must lie in [0, n={n}], got {successes}")
    interval = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence,
                                                               method="wilson")
    return float(interval.low), float(interval.high)


def _fraction(count: int, n: int) -> float | None:
    return count / n if n else None


def summarise(rollouts: Rollouts) -> dict:
    """Summary of one policy's rollouts (JSON-ready).

    Keys: ``policy``, ``n``, ``counts`` (vehicles per outcome name), ``reached_fraction``,
    ``reached_ci95`` ([low, high], Wilson score), ``median_time_h`` and ``std_time_h`` (time
    from release to the end region over the vehicles that reached it; std with ddof = 1),
    ``swept_fraction``, ``grounded_fraction``, ``timeout_fraction``, ``mean_energy_kj`` (over
    all vehicles), ``estimate_error_m`` (the horizontal distance between the position steered
    by and the truth over every decision: ``median``, ``p90``, and ``median_at_loss``, at each
    swept or grounded vehicle's last decision), ``diagnostics`` (the batch's, as given).
    Undefined quantities are ``None``: fractions and energy when n = 0, the median when no
    vehicle reached, the std when fewer than two did, the estimate errors when no decision was
    steered by a position (uncontrolled).
    """
    status = np.asarray(rollouts.status)
    n = int(status.size)
    unknown = ~np.isin(status, [int(o) for o in Outcome])
    if unknown.any():
        raise ValueError(
            f"summarise: policy {rollouts.policy!r} has status codes "
            f"{sorted(set(status[unknown].tolist()))} outside Outcome {[int(o) for o in Outcome]}"
        )
    counts = {OUTCOME_MEANINGS[o]: int(np.count_nonzero(status == o)) for o in Outcome}
    reached = status == Outcome.REACHED
    hours = np.asarray(rollouts.arrival_time_s, dtype=np.float64)[reached] / 3600.0
    if not np.all(np.isfinite(hours)):
        raise ValueError(
            f"summarise: policy {rollouts.policy!r} has {int((~np.isfinite(hours)).sum())} "
            "vehicles marked REACHED without a finite arrival_time_s"
        )
    energy_kj = np.asarray(rollouts.energy_j, dtype=np.float64) / 1000.0
    if n and not np.all(np.isfinite(energy_kj)):
        raise ValueError(f"summarise: policy {rollouts.policy!r} has non-finite energy_j")
    return {
        "policy": rollouts.policy,
        "n": n,
        "counts": counts,
        "reached_fraction": _fraction(counts["reached"], n),
        "reached_ci95": list(wilson_interval(counts["reached"], n)) if n else None,
        "median_time_h": float(np.median(hours)) if hours.size else None,
        "std_time_h": float(np.std(hours, ddof=1)) if hours.size >= 2 else None,
        "swept_fraction": _fraction(counts["swept"], n),
        "grounded_fraction": _fraction(counts["grounded"], n),
        "timeout_fraction": _fraction(counts["timeout"], n),
        "mean_energy_kj": float(energy_kj.mean()) if n else None,
        "estimate_error_m": _estimate_errors(rollouts),
        "diagnostics": jsonable(rollouts.diagnostics),
    }


def _estimate_errors(rollouts: Rollouts) -> dict | None:
    """Estimate errors over all decisions and at the last decision of each lost vehicle."""
    errors = rollouts.estimate_errors()
    steered = np.isfinite(errors)
    if not steered.any():
        return None
    lost = np.isin(rollouts.status, [Outcome.SWEPT, Outcome.GROUNDED]) & steered.any(axis=1)
    last = steered.shape[1] - 1 - np.argmax(steered[:, ::-1], axis=1)
    at_loss = errors[np.flatnonzero(lost), last[lost]]
    return {"median": float(np.median(errors[steered])),
            "p90": float(np.percentile(errors[steered], 90)),
            "median_at_loss": float(np.median(at_loss)) if at_loss.size else None}


def summarise_all(rollouts: Mapping[str, Rollouts] | Iterable[Rollouts]) -> dict[str, dict]:
    """Summaries keyed by policy name, in the given order."""
    batches = rollouts.values() if isinstance(rollouts, Mapping) else rollouts
    summaries: dict[str, dict] = {}
    for batch in batches:
        if batch.policy in summaries:
            raise ValueError(f"summarise_all: policy {batch.policy!r} appears twice")
        summaries[batch.policy] = summarise(batch)
    return summaries


def oracle_summary(oracle: OracleArrivals, from_cache: bool = False) -> dict:
    """The clairvoyant oracle's block of ``results.json`` (JSON-ready): its reach fraction with
    the Wilson interval, its median arrival time (h) and every vehicle's (None where it cannot
    arrive), the same of its plan flown in the simulator (``"flown"``, with the median ratio of
    the flown arrival times to the oracle's), its resolution and compute time."""

    def reach(arrival: np.ndarray) -> dict:
        reached = np.isfinite(arrival)
        n = int(arrival.size)
        return {"n": n, "reached_fraction": _fraction(int(reached.sum()), n),
                "reached_ci95": list(wilson_interval(int(reached.sum()), n)) if n else None,
                "median_time_h": float(np.median(arrival[reached]) / 3600.0) if reached.any()
                else None,
                "arrival_time_h": jsonable(arrival / 3600.0)}

    estimate = np.asarray(oracle.arrival_time_s, dtype=np.float64)
    flown = np.asarray(oracle.flown_arrival_time_s, dtype=np.float64)
    both = np.isfinite(estimate) & np.isfinite(flown) & (estimate > 0)
    return {**reach(estimate),
            "flown": {**reach(flown), "time_ratio_median": float(np.median(
                flown[both] / estimate[both])) if both.any() else None},
            "resolution": jsonable(oracle.resolution), "seconds": oracle.seconds,
            "from_cache": from_cache}


def with_regret(summaries: Mapping[str, dict],
                rollouts: Mapping[str, Rollouts] | Iterable[Rollouts],
                oracle: Mapping | None) -> dict[str, dict]:
    """``summaries`` with each policy's ``regret`` against the oracle block ``oracle``
    (``oracle_summary``; ``simulation.oracle.regret``), unchanged when there is none."""
    if oracle is None:
        return dict(summaries)
    arrival = np.array([np.nan if t is None else 3600.0 * t for t in oracle["arrival_time_h"]],
                       dtype=np.float64)
    period = oracle["resolution"]["decision_period_s"]
    batches = rollouts.values() if isinstance(rollouts, Mapping) else rollouts
    return {**summaries, **{batch.policy: {**summaries[batch.policy],
                                           "regret": regret(batch, arrival, period)}
                            for batch in batches}}


def jsonable(value):
    """``value`` with numpy scalars/arrays, tuples and paths made plain; NaN/±inf become None."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (bool, int, str)):
        return value
    raise TypeError(f"jsonable: cannot write {type(value).__name__} {value!r} as JSON")


def write_results(path: str | Path, rollouts: Mapping[str, Rollouts] | Iterable[Rollouts], *,
                  parameters: Mapping, timings_s: Mapping,
                  in_sample: Mapping[str, Rollouts] | None = None,
                  oracle: Mapping | None = None) -> Path:
    """Write ``results.json``: ``{"policies": {name: summary}, "parameters", "timings_s"}``,
    with ``"in_sample_policies"`` too when ``in_sample`` (the same policies flown in their
    planning model) is given, and ``"oracle"`` (``oracle_summary``) with every policy's
    ``regret`` when ``oracle`` is.

    ``parameters`` (the run's configuration) and ``timings_s`` (stage durations, s) are the
    caller's; they are made JSON-ready with :func:`jsonable`. The write is atomic.
    """
    document = {
        "policies": with_regret(summarise_all(rollouts), rollouts, oracle),
        **({} if in_sample is None else {"in_sample_policies": summarise_all(in_sample)}),
        **({} if oracle is None else {"oracle": jsonable(oracle)}),
        "parameters": jsonable(parameters),
        "timings_s": jsonable(timings_s),
    }
    text = json.dumps(document, indent=2, allow_nan=False) + "\n"
    return write_text(path, text)


def read_results(path: str | Path, expected: Mapping[str, dict] | None = None) -> dict:
    """Read a ``results.json`` written by :func:`write_results`.

    Args:
        path: the file.
        expected: summaries (:func:`summarise_all`) the file must agree with, e.g. those of the
            run's ``trajectories.nc``: the same policies, each with the same ``n`` and
            ``counts``.

    Raises:
        InputError: the file cannot be read, is not JSON, lacks a key of the schema or
            disagrees with ``expected``; the message names the key.
    """
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except OSError as error:
        raise InputError(f"{path}: cannot be read ({error.strerror or error})") from None
    except ValueError as error:  # UnicodeDecodeError and JSONDecodeError
        raise InputError(f"{path}: does not parse as JSON ({error}), expected the results "
                         "object an icenav run writes") from None
    if not isinstance(document, dict):
        raise InputError(f"{path}: is a JSON {type(document).__name__}, expected an object "
                         "with keys policies, parameters, timings_s")
    missing = [key for key in ("policies", "parameters", "timings_s") if key not in document]
    if missing:
        raise InputError(f"{path}: not an icenav results file (missing keys {missing})")
    policies = document["policies"]
    names = list(OUTCOME_MEANINGS.values())
    for name, summary in policies.items() if isinstance(policies, dict) else [(None, None)]:
        counts = summary.get("counts") if isinstance(summary, dict) else None
        if not (isinstance(counts, dict) and isinstance(summary.get("n"), int) and all(
                isinstance(counts.get(k), int) for k in names)):
            raise InputError(f"{path}: key policies{'' if name is None else '.' + name} is "
                             f"{json.dumps(summary if name else policies)[:120]}, expected "
                             f"an object per policy with n and counts of {names}")
    if "oracle" in document:
        _check_oracle(path, document["oracle"], {s["n"] for s in policies.values()})
    if expected is not None:
        found = {k: (s["n"], {o: s["counts"][o] for o in names}) for k, s in policies.items()}
        wanted = {k: (s["n"], {o: s["counts"][o] for o in names}) for k, s in expected.items()}
        if found != wanted:
            differ = sorted(k for k in found.keys() | wanted.keys()
                            if found.get(k) != wanted.get(k))
            raise InputError(f"{path}: key policies.{differ[0]} (n, counts) is "
                             f"{found.get(differ[0], 'missing')}, expected "
                             f"{wanted.get(differ[0], 'no such policy')} as the run's "
                             "trajectories give")
    return document


def _check_oracle(path: Path, oracle, sizes: set[int]) -> None:
    """Raise ``InputError`` naming the key unless ``oracle`` is an oracle block
    (``oracle_summary``) with one arrival time per vehicle of every policy (sizes ``sizes``)."""

    def number(value) -> bool:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and \
            math.isfinite(value)

    def fault(key: str, expected: str) -> InputError:
        found = json.dumps(oracle.get(key) if isinstance(oracle, dict) else oracle)[:120]
        return InputError(f"{path}: key oracle{'.' + key if key else ''} is {found}, expected "
                          f"{expected}")

    if not isinstance(oracle, dict):
        raise fault("", "the clairvoyant oracle's object")
    times = oracle.get("arrival_time_h")
    if not (isinstance(times, list) and all(t is None or number(t) and t >= 0 for t in times)
            and sizes <= {len(times)}):
        raise fault("arrival_time_h", f"a list of {' or '.join(map(str, sorted(sizes)))} "
                                      "arrival times (h, >= 0, or null), one per vehicle")
    resolution = oracle.get("resolution")
    if not (isinstance(resolution, dict) and all(
            number(resolution.get(k)) and resolution[k] > 0
            for k in ("stride_xy_m", "stride_z_m", "decision_period_s"))):
        raise fault("resolution", "an object with positive stride_xy_m, stride_z_m and "
                                  "decision_period_s")
    ci = oracle.get("reached_ci95")
    if not (ci is None or isinstance(ci, list) and len(ci) == 2 and all(map(number, ci))):
        raise fault("reached_ci95", "[low, high] or null")
    for key, block, names in (
            ("", oracle, ("reached_fraction", "median_time_h")),
            ("flown", oracle.get("flown"), ("reached_fraction", "median_time_h",
                                            "time_ratio_median"))):
        if not (isinstance(block, dict) and all(
                block.get(k) is None or number(block.get(k)) for k in names)):
            raise fault(key or names[0], f"numbers or null for {', '.join(names)}")


def _percent(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f}%"


def _number(value: float | None, digits: int = 0) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def format_table(summaries: Mapping[str, dict], oracle: Mapping | None = None) -> str:
    """The results as a readable text table (the paper's Table I, with the loss columns); with
    the regret columns and a line on the clairvoyant oracle when ``oracle``
    (``oracle_summary``) is given and the summaries carry their ``regret``."""
    header = ("Policy", "n", "Reached", "95% CI", "Median [h]", "Std [h]", "Swept",
              "Grounded", "Timeout", "Energy [kJ]")
    regrets = oracle is not None and all("regret" in s for s in summaries.values())
    if regrets:
        header += ("Missed", "T/oracle")
    rows = []
    for name, s in summaries.items():
        ci = s["reached_ci95"]
        rows.append((
            POLICY_LABELS.get(name, name), str(s["n"]), _percent(s["reached_fraction"]),
            _interval(ci), _number(s["median_time_h"]), _number(s["std_time_h"]),
            _percent(s["swept_fraction"]), _percent(s["grounded_fraction"]),
            _percent(s["timeout_fraction"]), _number(s["mean_energy_kj"], 1),
            *((_percent(s["regret"]["missed_fraction"]),
               _number(s["regret"]["time_ratio_median"], 2)) if regrets else ()),
        ))
    widths = [max(len(r[c]) for r in (header, *rows)) for c in range(len(header))]

    def line(cells):
        first = cells[0].ljust(widths[0])
        rest = (cell.rjust(w) for cell, w in zip(cells[1:], widths[1:], strict=True))
        return "  ".join([first, *rest])

    rule = "-" * len(line(header))
    lines = [line(header), rule, *(line(r) for r in rows)]
    if regrets:
        resolution, flown = oracle["resolution"], oracle["flown"]
        lines.append(
            f"Clairvoyant oracle: reaches {_percent(oracle['reached_fraction'])} "
            f"({_interval(oracle['reached_ci95'])}), median {_number(oracle['median_time_h'])} h "
            f"(lattice {resolution['stride_xy_m']:g} m x {resolution['stride_z_m']:g} m, one "
            f"decision period, {resolution['decision_period_s'] / 3600:g} h, in arrival time);\n"
            f"its plan flown in the simulator reaches {_percent(flown['reached_fraction'])}, "
            f"median {_number(flown['median_time_h'])} h (T/oracle "
            f"{_number(flown['time_ratio_median'], 2)}).\n"
            "Missed: vehicles the oracle delivers and the policy does not; T/oracle: median "
            "arrival time over the oracle's.")
    return "\n".join(lines) + "\n"


def _interval(ci) -> str:
    return "—" if ci is None else f"{100 * ci[0]:.1f}–{100 * ci[1]:.1f}%"


def table_csv(summaries: Mapping[str, dict], sources: tuple[str, str] | None = None) -> str:
    """The results as CSV (columns ``CSV_COLUMNS``; empty cells where undefined).
    ``sources``: (planned on, flown in), the data sources of the plan and of the flight."""
    planned_on, flown_in = sources or ("", "")
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for name, s in summaries.items():
        ci = s["reached_ci95"] or (None, None)
        counts = s["counts"]
        regret_of = s.get("regret") or {}
        row = (
            name, s["n"], counts["reached"], s["reached_fraction"], ci[0], ci[1],
            s["median_time_h"], s["std_time_h"], counts["swept"], s["swept_fraction"],
            counts["grounded"], s["grounded_fraction"], counts["timeout"], s["timeout_fraction"],
            counts["running"], s["mean_energy_kj"], regret_of.get("oracle_reached_fraction"),
            regret_of.get("missed_fraction"), regret_of.get("time_ratio_median"), planned_on,
            flown_in,
        )
        writer.writerow(["" if v is None else repr(v) if isinstance(v, float) else v
                         for v in row])
    return buffer.getvalue()


def write_table(folder: str | Path, summaries: Mapping[str, dict], stem: str = "table",
                title: str | None = None, sources: tuple[str, str] | None = None,
                oracle: Mapping | None = None, notes: Sequence[str] = ()) -> tuple[Path, Path]:
    """Write ``<stem>.txt`` (text table, under ``title`` when given; the oracle's line with
    ``oracle``; ``notes`` as lines below it) and ``<stem>.csv`` (with ``sources``, see
    ``table_csv``) into ``folder`` atomically."""
    folder = Path(folder)
    table = format_table(summaries, oracle) + "".join(f"{note}\n" for note in notes)
    text = table if title is None else f"{title}\n{table}"
    return (write_text(folder / f"{stem}.txt", text),
            write_text(folder / f"{stem}.csv", table_csv(summaries, sources)))
