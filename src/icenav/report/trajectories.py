"""Vehicle trajectories as a CF-1.8 discrete-sampling-geometry NetCDF file, and back.

One file holds every policy's rollouts in the *incomplete multidimensional array*
representation (CF 1.8 §9.3.2): dimensions ``trajectory`` × ``obs``, one row per vehicle,
records after a rollout ended (and padding of shorter batches) are NaN. Per vehicle:
``trajectory`` (cf_role = trajectory_id), ``policy`` and ``outcome`` (flag variables),
``release_time``, ``end_time``, ``arrival_time``, ``region_index``, ``energy``. Per record:
``time`` (model time), ``time_since_release``, ``x``, ``y``, ``z`` (local metres, z positive
up, i.e. negative below the sea surface), ``target_z`` and, on spherical grids, ``lon``/``lat``.
The run's configuration is the global attribute ``icenav_parameters`` (a JSON string), each
batch's diagnostics ``icenav_diagnostics`` (JSON, keyed by policy).

:func:`read_trajectories` restores the :class:`~icenav.simulation.outcomes.Rollouts` exactly,
so figures and tables can be redrawn from a finished output folder.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path

import netCDF4
import numpy as np

from icenav._version import __version__
from icenav.atomic import atomic_path
from icenav.ocean.grid import CGrid
from icenav.ocean.regions import Region
from icenav.report.table import jsonable
from icenav.simulation.outcomes import OUTCOME_MEANINGS, Outcome, Rollouts

#: Units of the model-time variables. MITgcm model time counts seconds from the start of the
#: run; its calendar date is not part of the cavity dataset, so the reference date is nominal
#: unless the caller passes the model's own.
DEFAULT_TIME_UNITS = "seconds since 1970-01-01 00:00:00"

_FLAG_WORD = re.compile(r"^[A-Za-z0-9_.+\-@]+$")
_PER_VEHICLE = ("status", "start_time_s", "end_time_s", "arrival_time_s", "region_index",
                "energy_j")
_PER_RECORD = ("track_time_s", "track_x", "track_y", "track_z", "track_target_z")
_COMPRESSION = {"zlib": True, "complevel": 4, "shuffle": True}


def _batches(rollouts: Mapping[str, Rollouts] | Iterable[Rollouts]) -> list[Rollouts]:
    batches = list(rollouts.values() if isinstance(rollouts, Mapping) else rollouts)
    names = [b.policy for b in batches]
    for batch in batches:
        if names.count(batch.policy) > 1:
            raise ValueError(f"write_trajectories: policy {batch.policy!r} appears twice")
        if not _FLAG_WORD.match(batch.policy):
            raise ValueError(
                f"write_trajectories: policy name {batch.policy!r} cannot be a CF flag meaning; "
                "use letters, digits and _.+-@ only"
            )
        n = batch.n
        for name in _PER_VEHICLE:
            shape = np.shape(getattr(batch, name))
            if shape != (n,):
                raise ValueError(
                    f"write_trajectories: policy {batch.policy!r}: {name} has shape {shape}, "
                    f"expected ({n},) like status"
                )
        obs_shape = np.shape(batch.track_time_s)
        for name in _PER_RECORD:
            shape = np.shape(getattr(batch, name))
            if len(shape) != 2 or shape[0] != n or shape != obs_shape:
                raise ValueError(
                    f"write_trajectories: policy {batch.policy!r}: {name} has shape {shape}, "
                    f"expected ({n}, n_obs) like track_time_s {obs_shape}"
                )
    if not batches:
        raise ValueError("write_trajectories: no rollouts given")
    return batches


def _flag_word(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+\-@]", "_", name) or "unnamed"


def _padded(batches: list[Rollouts], name: str, width: int) -> np.ndarray:
    rows = []
    for batch in batches:
        values = np.asarray(getattr(batch, name), dtype=np.float64)
        pad = np.full((values.shape[0], width - values.shape[1]), np.nan)
        rows.append(np.concatenate([values, pad], axis=1))
    return np.concatenate(rows, axis=0)


def _variable(ds: netCDF4.Dataset, name: str, dtype, dims: tuple[str, ...], data,
              attrs: Mapping, fill: bool = False) -> None:
    kwargs = dict(_COMPRESSION) if len(dims) == 2 else {}
    if fill:
        kwargs["fill_value"] = np.nan
    var = ds.createVariable(name, dtype, dims, **kwargs)
    var.setncatts(dict(attrs))
    var[...] = data


def write_trajectories(
    path: str | Path,
    rollouts: Mapping[str, Rollouts] | Iterable[Rollouts],
    *,
    parameters: Mapping | None = None,
    grid: CGrid | None = None,
    regions: Sequence[Region] = (),
    time_units: str = DEFAULT_TIME_UNITS,
    title: str = "icenav Monte Carlo rollouts",
) -> Path:
    """Write all policies' trajectories to one CF-1.8 trajectory NetCDF file (atomically).

    Args:
        path: the ``.nc`` file to write.
        rollouts: the batches, one per policy (names must be valid CF flag words).
        parameters: the run's configuration, stored as JSON in ``icenav_parameters``.
        grid: the cavity's grid; on a spherical grid ``lon``/``lat`` are added.
        regions: the end regions, to name ``region_index``'s flags.
        time_units: CF units of model time (``"seconds since <model start date>"``).
        title: the file's title attribute.
    """
    batches = _batches(rollouts)
    width = max(b.track_time_s.shape[1] for b in batches)
    policy_code = np.concatenate([np.full(b.n, k, dtype=np.int8) for k, b in enumerate(batches)])
    vehicle = np.concatenate([np.arange(b.n, dtype=np.int32) for b in batches])

    def per_vehicle(name, dtype):
        return np.concatenate([np.asarray(getattr(b, name)).astype(dtype) for b in batches])

    start = per_vehicle("start_time_s", np.float64)
    elapsed = _padded(batches, "track_time_s", width)
    x, y, z = (_padded(batches, name, width) for name in ("track_x", "track_y", "track_z"))
    spherical = grid is not None and grid.spherical
    coordinates = "time lat lon z y x" if spherical else "time y x z"
    outcome_values = np.array([int(o) for o in Outcome], dtype=np.int8)
    with atomic_path(path) as temporary:
        with netCDF4.Dataset(temporary, "w", format="NETCDF4") as ds:
            ds.setncatts({
                "Conventions": "CF-1.8",
                "featureType": "trajectory",
                "title": title,
                "source": f"icenav {__version__}",
                "history": f"{datetime.now(UTC).isoformat(timespec='seconds')} "
                           "written by icenav.report.trajectories",
                "references": "Rossi et al. (JPL), Stochastic Guidance of Buoyancy Controlled "
                              "Vehicles under Ice Shelves using Ocean Currents",
                "comment": "Positions in the cavity's local frame in metres (projected about "
                           "the domain centre on spherical grids); z is height above the sea "
                           "surface (negative below). Records after a rollout ended are NaN.",
                "icenav_parameters": json.dumps(jsonable(parameters or {}), allow_nan=False),
                "icenav_obs_per_policy": json.dumps(
                    {b.policy: int(b.track_time_s.shape[1]) for b in batches}),
                "icenav_diagnostics": json.dumps(
                    {b.policy: jsonable(b.diagnostics) for b in batches}, allow_nan=False),
            })
            ds.createDimension("trajectory", policy_code.size)
            ds.createDimension("obs", width)
            _variable(ds, "trajectory", np.int32, ("trajectory",),
                      np.arange(policy_code.size, dtype=np.int32),
                      {"cf_role": "trajectory_id", "long_name": "vehicle identifier", "units": "1"})
            _variable(ds, "policy", np.int8, ("trajectory",), policy_code, {
                "long_name": "guidance policy",
                "flag_values": np.arange(len(batches), dtype=np.int8),
                "flag_meanings": " ".join(b.policy for b in batches),
            })
            _variable(ds, "vehicle", np.int32, ("trajectory",), vehicle,
                      {"long_name": "index of the vehicle within its policy's batch", "units": "1"})
            _variable(ds, "outcome", np.int8, ("trajectory",), per_vehicle("status", np.int8), {
                "long_name": "how the rollout ended",
                "flag_values": outcome_values,
                "flag_meanings": " ".join(OUTCOME_MEANINGS[o] for o in Outcome),
            })
            region_attrs = {"long_name": "index of the end region reached (-1: none)"}
            if not regions:
                region_attrs["units"] = "1"
            else:
                region_attrs["flag_values"] = np.arange(-1, len(regions), dtype=np.int32)
                region_attrs["flag_meanings"] = " ".join(
                    ["none", *(_flag_word(r.name) for r in regions)])
            _variable(ds, "region_index", np.int32, ("trajectory",),
                      per_vehicle("region_index", np.int32), region_attrs)
            _variable(ds, "release_time", np.float64, ("trajectory",), start, {
                "long_name": "model time of release", "units": time_units})
            _variable(ds, "end_time", np.float64, ("trajectory",),
                      per_vehicle("end_time_s", np.float64), {
                          "long_name": "model time the rollout ended (arrival, loss or horizon)",
                          "units": time_units})
            _variable(ds, "arrival_time", np.float64, ("trajectory",),
                      per_vehicle("arrival_time_s", np.float64), {
                          "long_name": "time from release to reaching an end region "
                                       "(NaN if not reached)", "units": "s"}, fill=True)
            _variable(ds, "energy", np.float64, ("trajectory",),
                      per_vehicle("energy_j", np.float64),
                      {"long_name": "energy used (hotel load plus ascent)", "units": "J"})
            _variable(ds, "time", np.float64, ("trajectory", "obs"), start[:, None] + elapsed, {
                "standard_name": "time", "long_name": "model time of the record",
                "units": time_units, "calendar": "standard", "axis": "T"}, fill=True)
            _variable(ds, "time_since_release", np.float64, ("trajectory", "obs"), elapsed, {
                "long_name": "time since release", "units": "s", "coordinates": coordinates},
                fill=True)
            _variable(ds, "x", np.float64, ("trajectory", "obs"), x, {
                "standard_name": "projection_x_coordinate", "units": "m", "axis": "X",
                "long_name": "x (eastward) in the cavity's local frame"}, fill=True)
            _variable(ds, "y", np.float64, ("trajectory", "obs"), y, {
                "standard_name": "projection_y_coordinate", "units": "m", "axis": "Y",
                "long_name": "y (northward) in the cavity's local frame"}, fill=True)
            _variable(ds, "z", np.float64, ("trajectory", "obs"), z, {
                "standard_name": "height_above_mean_sea_level", "units": "m",
                "positive": "up", "axis": "Z",
                "long_name": "vertical position (negative below the sea surface)"}, fill=True)
            if spherical:
                lon, lat = grid.to_native(x, y)
                _variable(ds, "lon", np.float64, ("trajectory", "obs"), lon, {
                    "standard_name": "longitude", "units": "degrees_east"}, fill=True)
                _variable(ds, "lat", np.float64, ("trajectory", "obs"), lat, {
                    "standard_name": "latitude", "units": "degrees_north"}, fill=True)
            _variable(ds, "target_z", np.float64, ("trajectory", "obs"),
                      _padded(batches, "track_target_z", width), {
                          "long_name": "commanded z, negative below the sea surface (NaN when "
                                       "uncontrolled)", "units": "m",
                          "coordinates": coordinates}, fill=True)
    return Path(path)


def _flags(var, path: Path) -> dict[int, str]:
    try:
        values = np.atleast_1d(var.getncattr("flag_values")).tolist()
        meanings = str(var.getncattr("flag_meanings")).split()
    except AttributeError as error:
        raise ValueError(f"{path}: variable {var.name!r} lacks flag_values/flag_meanings") \
            from error
    if len(values) != len(meanings):
        raise ValueError(f"{path}: {var.name!r} has {len(values)} flag_values but "
                         f"{len(meanings)} flag_meanings")
    return dict(zip((int(v) for v in values), meanings, strict=True))


def read_trajectories(path: str | Path) -> dict[str, Rollouts]:
    """Read a file written by :func:`write_trajectories`: the rollouts keyed by policy."""
    path = Path(path)
    with netCDF4.Dataset(path, "r") as ds:
        ds.set_auto_mask(False)
        if getattr(ds, "featureType", None) != "trajectory" or "icenav_obs_per_policy" not in \
                ds.ncattrs():
            raise ValueError(f"{path}: not an icenav trajectory file (featureType='trajectory' "
                             "and attribute icenav_obs_per_policy expected)")
        expected = {int(o): OUTCOME_MEANINGS[o] for o in Outcome}
        if _flags(ds["outcome"], path) != expected:
            raise ValueError(f"{path}: outcome flags {_flags(ds['outcome'], path)} do not match "
                             f"this icenav's Outcome codes {expected}")
        policies = _flags(ds["policy"], path)
        obs_per_policy = json.loads(ds.getncattr("icenav_obs_per_policy"))
        diagnostics = json.loads(ds.getncattr("icenav_diagnostics")) \
            if "icenav_diagnostics" in ds.ncattrs() else {}
        data = {name: ds[name][...] for name in (
            "policy", "outcome", "release_time", "end_time", "arrival_time", "region_index",
            "energy", "time_since_release", "x", "y", "z", "target_z")}
    result: dict[str, Rollouts] = {}
    for code, name in sorted(policies.items()):
        rows = data["policy"] == code
        width = int(obs_per_policy[name])
        per_record = {field: data[variable][rows, :width] for field, variable in (
            ("track_time_s", "time_since_release"), ("track_x", "x"), ("track_y", "y"),
            ("track_z", "z"), ("track_target_z", "target_z"))}
        result[name] = Rollouts(
            policy=name,
            status=data["outcome"][rows].astype(np.int8),
            start_time_s=data["release_time"][rows],
            end_time_s=data["end_time"][rows],
            arrival_time_s=data["arrival_time"][rows],
            region_index=data["region_index"][rows].astype(np.int64),
            energy_j=data["energy"][rows],
            **per_record,
            diagnostics=diagnostics.get(name, {}),
        )
    return result


def read_trajectory_parameters(path: str | Path) -> dict:
    """The run's configuration stored in a trajectory file's ``icenav_parameters``."""
    with netCDF4.Dataset(path, "r") as ds:
        return json.loads(ds.getncattr("icenav_parameters"))
