"""Empirical flow distribution at every lattice state (paper: "Transitions").

The paper takes the temporal distribution of the modelled velocity at a point as the distribution
of the velocity a vehicle will meet there. Here it is sampled at the record's snapshots — a
fraction ``PlannerConfig.sample_fraction`` of them, evenly spaced — at every state of the
lattice, as horizontal rates in local projected metres per second (``FlowField.rates``
convention: on spherical grids dx/dt = u · metric factor), so that x + u·δ is the next position.

Memory: the samples are two float32 arrays (n_states, n_samples), 8 bytes per state and sample —
e.g. 150 000 states × 1752 samples (the paper's 20 % of a year of hourly output) = 2.1 GB,
150 000 × 12 samples (20 % of a 60-snapshot record) = 14 MB. The record is read one snapshot per
call (``FlowField.snapshot_velocity``), so a dask-backed record is never loaded whole: memory is
the sample arrays plus the flow field's snapshot cache.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from tqdm import tqdm

from icenav.atomic import atomic_path
from icenav.errors import CavityDataError
from icenav.ocean.flow import sample_indices
from icenav.planning.lattice import Lattice

FORMAT = "icenav-flow-statistics-1"


def sample_snapshots(flow, x: np.ndarray, y: np.ndarray, z: np.ndarray, indices,
                     *, progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(n_points, len(indices)) float32 dx/dt and dy/dt at points (x, y, z) (m) at the given
    snapshots, one vectorised ``flow.snapshot_velocity`` call per snapshot, in order.

    The block of one call is the unit of work of ``FlowStatistics.compute`` and of the
    distributed path (``icenav.parallel``): both give the same bits for the same snapshots.

    Raises:
        CavityDataError: the flow is not finite at some point in some snapshot.
    """
    indices = np.asarray(indices, dtype=np.int64)
    u = np.empty((x.size, indices.size), dtype=np.float32)
    v = np.empty_like(u)
    for n, index in enumerate(tqdm(indices, desc="flow statistics", unit="snapshot",
                                   disable=not progress)):
        dx_dt, dy_dt, _ = flow.snapshot_velocity(x, y, z, int(index))
        bad = ~(np.isfinite(dx_dt) & np.isfinite(dy_dt))
        if bad.any():
            k = int(np.argmax(bad))
            raise CavityDataError(
                f"{getattr(flow, 'where', 'flow')}: non-finite velocity at snapshot {index} "
                f"at lattice state (x, y, z) = ({x[k]:.1f}, {y[k]:.1f}, {z[k]:.1f}) m")
        u[:, n] = dx_dt
        v[:, n] = dy_dt
    return u, v


def _positions_digest(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in (x, y, z):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


def write_netcdf(ds: xr.Dataset, path: Path) -> Path:
    """Write ``ds`` to NetCDF at ``path`` atomically (folder created); returns the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temporary:
        ds.to_netcdf(temporary, engine="netcdf4")
    return path


def read_netcdf(path: Path, expected_format: str, what: str) -> xr.Dataset:
    """Load a NetCDF file written by :func:`write_netcdf`, checking its ``format`` attribute."""
    with xr.open_dataset(path) as ds:
        if ds.attrs.get("format") != expected_format:
            raise ValueError(f"{path}: not an icenav {what} file (attribute format="
                             f"{ds.attrs.get('format')!r}, expected {expected_format!r})")
        return ds.load()


@dataclass(frozen=True, eq=False)
class FlowStatistics:
    """Velocity samples at the lattice states.

    Attributes:
        u, v: (n_states, n_samples) float32 dx/dt and dy/dt, local projected m/s.
        snapshot_index: (n_samples,) index of each sample's snapshot in the record.
        snapshot_time: (n_samples,) time of each sample's snapshot, s.
        state_x, state_y, state_z: (n_states,) where the samples were taken, m.
        sample_fraction: the fraction of the record's snapshots used.
        input_hash: the caller's provenance string for the flow record ("" when not given).
        sample_weight: (n_samples,) probability of each sample in every state's empirical
            distribution, summing to 1; None: equal, 1 / n_samples each (one record).
    """

    u: np.ndarray
    v: np.ndarray
    snapshot_index: np.ndarray
    snapshot_time: np.ndarray
    state_x: np.ndarray
    state_y: np.ndarray
    state_z: np.ndarray
    sample_fraction: float
    input_hash: str = ""
    sample_weight: np.ndarray | None = None

    def __post_init__(self):
        u = np.asarray(self.u, dtype=np.float32)
        v = np.asarray(self.v, dtype=np.float32)
        n = np.asarray(self.state_x).size
        if u.ndim != 2 or u.shape != v.shape or u.shape[0] != n or u.shape[1] < 1:
            raise ValueError(f"FlowStatistics: u and v must be (n_states={n}, n_samples>=1), got "
                             f"{u.shape} and {v.shape}")
        if not (np.isfinite(u).all() and np.isfinite(v).all()):
            raise ValueError("FlowStatistics: u and v must be finite")
        if np.asarray(self.snapshot_index).size != u.shape[1] or np.asarray(
                self.snapshot_time).size != u.shape[1]:
            raise ValueError("FlowStatistics: one snapshot_index and snapshot_time per sample")
        object.__setattr__(self, "u", u)
        object.__setattr__(self, "v", v)
        for name in ("state_x", "state_y", "state_z", "snapshot_time"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), dtype=np.float64))
        object.__setattr__(self, "snapshot_index",
                           np.asarray(self.snapshot_index, dtype=np.int64))
        m = u.shape[1]
        weight = np.full(m, 1.0 / m) if self.sample_weight is None else np.asarray(
            self.sample_weight, dtype=np.float64)
        if weight.shape != (m,) or not (np.isfinite(weight).all() and (weight > 0).all()):
            raise ValueError(f"FlowStatistics: sample_weight must be {m} positive weights")
        if abs(weight.sum() - 1.0) > 1e-12:
            weight = weight / weight.sum()
        object.__setattr__(self, "sample_weight", weight)

    @property
    def n_states(self) -> int:
        return int(self.u.shape[0])

    @property
    def n_samples(self) -> int:
        return int(self.u.shape[1])

    @property
    def equally_weighted(self) -> bool:
        """Whether every sample weighs the same (one record)."""
        return bool(np.all(self.sample_weight == self.sample_weight[0]))

    @property
    def nbytes(self) -> int:
        """Bytes held by the samples."""
        return int(self.u.nbytes + self.v.nbytes)

    @property
    def positions_digest(self) -> str:
        """Short hash of the sampled positions (ties the samples to a lattice)."""
        return _positions_digest(self.state_x, self.state_y, self.state_z)

    # ---------------------------------------------------------------- computation
    @classmethod
    def compute(cls, lattice: Lattice, flow, sample_fraction: float, *, progress: bool = True,
                input_hash: str = "") -> FlowStatistics:
        """Sample ``flow`` (a ``FlowField``) at every state of ``lattice``.

        One vectorised ``flow.snapshot_velocity`` call per sampled snapshot, over all states.

        Raises:
            CavityDataError: the flow is not finite at some state in some snapshot.
        """
        indices = sample_indices(len(flow.times), sample_fraction)
        x, y, z = lattice.state_positions()
        u, v = sample_snapshots(flow, x, y, z, indices, progress=progress)
        return cls(u=u, v=v, snapshot_index=indices,
                   snapshot_time=np.asarray(flow.times, dtype=np.float64)[indices],
                   state_x=x, state_y=y, state_z=z, sample_fraction=float(sample_fraction),
                   input_hash=input_hash)

    def pooled(self, lattice: Lattice, radius: int) -> FlowStatistics:
        """Each state's samples together with those of the states within ``radius`` lattice
        strides on its level: a square stencil of (2r+1)² nodes in a fixed order, where a node
        that is not a state lends the state's own samples, so every state keeps (2r+1)² × the
        samples. The empirical distribution then covers the flow around a state, not only at
        it (``PlannerConfig.pool_radius_strides``). ``radius`` 0 returns these statistics."""
        self.check_matches(lattice)
        if radius == 0:
            return self
        ny, nx = lattice.y.size, lattice.x.size
        level = lattice.state_level
        j, i = np.divmod(lattice.state_column, nx)
        own = np.arange(lattice.n_states)
        sources = []
        for dj in range(-radius, radius + 1):
            for di in range(-radius, radius + 1):
                jj, ii = j + dj, i + di
                inside = (jj >= 0) & (jj < ny) & (ii >= 0) & (ii < nx)
                neighbour = np.full(own.size, -1, dtype=np.int64)
                neighbour[inside] = lattice.state_index[level[inside], jj[inside], ii[inside]]
                sources.append(np.where(neighbour >= 0, neighbour, own))
        count = len(sources)
        return FlowStatistics(
            u=np.concatenate([self.u[s] for s in sources], axis=1),
            v=np.concatenate([self.v[s] for s in sources], axis=1),
            snapshot_index=np.tile(self.snapshot_index, count),
            snapshot_time=np.tile(self.snapshot_time, count),
            state_x=self.state_x, state_y=self.state_y, state_z=self.state_z,
            sample_fraction=self.sample_fraction, input_hash=self.input_hash,
            sample_weight=np.tile(self.sample_weight, count) / count)

    def spread(self, factor: float) -> FlowStatistics:
        """Each state's samples spread about their weighted mean ū by ``factor`` κ:
        u' = ū + κ (u − ū), likewise v (``PlannerConfig.flow_spread_factor``). The mean flow is
        kept and the spread scaled by κ, so κ > 1 plans for currents more variable than the
        model's, κ = 0 for the mean flow alone. ``factor`` 1 returns these statistics."""
        if factor == 1.0:
            return self
        w = self.sample_weight[None, :]

        def scaled(a: np.ndarray) -> np.ndarray:
            mean = (a.astype(np.float64) * w).sum(axis=1, keepdims=True)
            return (mean + factor * (a - mean)).astype(np.float32)

        return FlowStatistics(
            u=scaled(self.u), v=scaled(self.v), snapshot_index=self.snapshot_index,
            snapshot_time=self.snapshot_time, state_x=self.state_x, state_y=self.state_y,
            state_z=self.state_z, sample_fraction=self.sample_fraction,
            input_hash=self.input_hash, sample_weight=self.sample_weight)

    def as_planned(self, lattice: Lattice, planner) -> FlowStatistics:
        """The samples the MDP plans with (a ``PlannerConfig``'s): pooled over
        ``planner.pool_radius_strides``, then spread by ``planner.flow_spread_factor``."""
        return self.pooled(lattice, planner.pool_radius_strides).spread(
            planner.flow_spread_factor)

    @classmethod
    def combine(cls, parts: list[tuple[FlowStatistics, float]]) -> FlowStatistics:
        """Pool the samples of several records (ensemble members, years, windows) taken at the
        same states: each part's samples share its weight (parts' weights are normalised to
        sum to 1), so a record of many snapshots does not outweigh one of few. A single part
        is returned as it is."""
        if len(parts) == 1:
            return parts[0][0]
        first = parts[0][0]
        for stats, weight in parts:
            if stats.positions_digest != first.positions_digest:
                raise ValueError("FlowStatistics.combine: the parts were sampled at different "
                                 "states")
            if not weight > 0:
                raise ValueError(f"FlowStatistics.combine: weights must be positive, got "
                                 f"{weight!r}")
        total = sum(weight for _, weight in parts)
        return cls(
            u=np.concatenate([s.u for s, _ in parts], axis=1),
            v=np.concatenate([s.v for s, _ in parts], axis=1),
            snapshot_index=np.concatenate([s.snapshot_index for s, _ in parts]),
            snapshot_time=np.concatenate([s.snapshot_time for s, _ in parts]),
            state_x=first.state_x, state_y=first.state_y, state_z=first.state_z,
            sample_fraction=first.sample_fraction,
            input_hash="+".join(s.input_hash for s, _ in parts),
            sample_weight=np.concatenate([s.sample_weight * (w / total) for s, w in parts]))

    def check_matches(self, lattice: Lattice) -> None:
        """Raise ``ValueError`` unless these samples were taken at ``lattice``'s states."""
        x, y, z = lattice.state_positions()
        if x.size != self.n_states or _positions_digest(x, y, z) != self.positions_digest:
            raise ValueError(
                f"flow statistics were sampled at {self.n_states} positions that are not the "
                f"{x.size} states of this lattice: recompute them for this lattice (stride, "
                "depth rating and end regions must be the same)")

    # ---------------------------------------------------------------- persistence
    def save(self, path: str | Path) -> Path:
        """Write to NetCDF (a temporary name in the same folder, then renamed)."""
        path = Path(path)
        ds = xr.Dataset(
            {
                "u": (("state", "sample"), self.u, {"units": "m s-1",
                                                      "description": "dx/dt, local projected"}),
                "v": (("state", "sample"), self.v, {"units": "m s-1", "description": "dy/dt"}),
                "snapshot_index": (("sample",), self.snapshot_index),
                "snapshot_time": (("sample",), self.snapshot_time, {"units": "s"}),
                **({} if self.equally_weighted else {
                    "sample_weight": (("sample",), self.sample_weight)}),
                "state_x": (("state",), self.state_x, {"units": "m"}),
                "state_y": (("state",), self.state_y, {"units": "m"}),
                "state_z": (("state",), self.state_z, {"units": "m", "positive": "up"}),
            },
            attrs={"format": FORMAT, "sample_fraction": self.sample_fraction,
                   "input_hash": self.input_hash, "positions_digest": self.positions_digest},
        )
        return write_netcdf(ds, Path(path))

    @classmethod
    def load(cls, path: str | Path) -> FlowStatistics:
        """Read flow statistics written by :meth:`save`."""
        ds = read_netcdf(Path(path), FORMAT, "flow-statistics")
        return cls(u=ds["u"].values, v=ds["v"].values,
                   snapshot_index=ds["snapshot_index"].values,
                   snapshot_time=ds["snapshot_time"].values, state_x=ds["state_x"].values,
                   state_y=ds["state_y"].values, state_z=ds["state_z"].values,
                   sample_fraction=float(ds.attrs["sample_fraction"]),
                   input_hash=str(ds.attrs.get("input_hash", "")),
                   sample_weight=ds["sample_weight"].values if "sample_weight" in ds else None)
