"""The solved guidance problem: lattice, V*, Q*, a*, parameters and provenance, with lookups.

Saved as one NetCDF file (written under a temporary name, then renamed); loading rebuilds
everything from the file without recomputation and checks the arrays against the stored hash.

Lookups at arbitrary points (local metres, z negative downward; 1-D arrays or scalars):

- :meth:`PolicyStore.action_at` — a*(x, y, z) of the *nearest state*: the state closest in
  Euclidean distance (metres; ``planning.lattice.StateLocator``), so a point whose nearest
  lattice node is not a state (ice, rock, an end region, outside the lattice) takes the policy
  of the nearest node that is one (paper: "a nearest-neighbor approach"); :meth:`nearest_state`
  also returns the distance, for callers that want to flag points far from any state.
- :meth:`PolicyStore.value_at` — V(x, y, z) by the inverse-distance rule over the vertices of the
  lattice cell holding the point (paper eq. 6) on the extended value field (V* at states, the
  region reward at end nodes, the failure penalty at other nodes). A point on a lattice level
  uses the 4 vertices of its horizontal cell on that level — the reading the MDP uses for
  s' = (x', y', z_a) — a point between levels the 8 vertices of its 3-D cell. Points outside the
  lattice are worth the failure penalty. The point's own navigability is not checked (the store
  holds no geometry): callers test ``Geometry.navigable`` where that matters.
- :meth:`PolicyStore.q_at` — Q*(nearest state, ·) as (n_points, n_levels) with the feasible-action
  mask, for QMDP; :attr:`PolicyStore.levels` gives the actions' target depths.
- :meth:`PolicyStore.interpolated_action` — the action of best Q* interpolated over the same
  cell vertices with the same weights (those that are states), among the actions feasible at
  the nearest state: the MDP policy's lookup with ``experiment.mdp_lookup = "interpolated"``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import xarray as xr

from icenav._version import __version__
from icenav.planning.flowstats import read_netcdf, write_netcdf
from icenav.planning.lattice import (
    VERTEX_SNAP_FRACTION,
    Lattice,
    StateLocator,
    inverse_distance_weights,
)

FORMAT = "icenav-policy-1"


def _array_hash(lattice: Lattice, value, q, action, failure_penalty, discount) -> str:
    h = hashlib.sha256()
    for a, dtype in ((lattice.x, np.float64), (lattice.y, np.float64), (lattice.z, np.float64),
                     (lattice.kind, np.int8), (lattice.region, np.int16),
                     (lattice.region_rewards, np.float64), (value, np.float64),
                     (q, np.float64), (action, np.int64),
                     (np.array([failure_penalty, discount]), np.float64)):
        h.update(np.ascontiguousarray(a, dtype=dtype).tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class PolicyStore:
    """A solved guidance MDP.

    Attributes:
        lattice: states, end nodes and failure nodes.
        value: (n_states,) V*, reward units.
        q: (n_states, n_levels) Q*(s, a), −inf where the action is infeasible.
        action: (n_states,) a*(s), a level index into ``levels``.
        failure_penalty: value of failure nodes.
        discount: γ.
        parameters: the configuration used (``{"planner": {...}, "vehicle": {...}}``).
        solver: how it was solved (method, iterations, final residual, error bound, ...).
        residuals: (iterations,) Bellman residual history ‖V_{k+1} − V_k‖∞.
        input_hash: provenance string given by the caller (hash of input data + configuration).
        array_hash: sha256 of the lattice and solution arrays (computed).
    """

    lattice: Lattice
    value: np.ndarray
    q: np.ndarray
    action: np.ndarray
    failure_penalty: float
    discount: float
    parameters: dict
    solver: dict
    residuals: np.ndarray
    input_hash: str = ""
    array_hash: str = field(init=False)

    def __post_init__(self):
        n, n_levels = self.lattice.n_states, self.lattice.n_levels
        value = np.asarray(self.value, dtype=np.float64)
        q = np.asarray(self.q, dtype=np.float64)
        action = np.asarray(self.action, dtype=np.int64)
        if value.shape != (n,) or q.shape != (n, n_levels) or action.shape != (n,):
            raise ValueError(f"PolicyStore: expected value ({n},), q ({n}, {n_levels}) and "
                             f"action ({n},); got {value.shape}, {q.shape}, {action.shape}")
        if n and (action.min() < 0 or action.max() >= n_levels
                  or not np.isfinite(q[np.arange(n), action]).all()):
            raise ValueError("PolicyStore: every a*(s) must be a feasible level index")
        for name, a in (("value", value), ("q", q), ("action", action),
                        ("residuals", np.asarray(self.residuals, dtype=np.float64))):
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "array_hash", _array_hash(
            self.lattice, value, q, action, self.failure_penalty, self.discount))

    @property
    def levels(self) -> np.ndarray:
        """z of every action's target level, m (index = action)."""
        return self.lattice.z

    @cached_property
    def feasible(self) -> np.ndarray:
        """(n_states, n_levels) feasible actions."""
        return np.isfinite(self.q)

    # ---------------------------------------------------------------- lookups
    @cached_property
    def _locator(self) -> StateLocator:
        return StateLocator(*self.lattice.state_positions())

    @cached_property
    def _extended_value(self) -> np.ndarray:
        lat = self.lattice
        field_ = lat.terminal_values(self.failure_penalty)
        field_[lat.state_column, lat.state_level] = self.value
        return field_

    @staticmethod
    def _points(x, y, z) -> np.ndarray:
        x, y, z = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, z)))
        return np.column_stack([x.ravel(), y.ravel(), z.ravel()])

    def nearest_state(self, x, y, z) -> tuple[np.ndarray, np.ndarray]:
        """(state index, distance in m) of the state nearest each point."""
        p = self._points(x, y, z)
        return self._locator.query(p[:, 0], p[:, 1], p[:, 2])

    def action_at(self, x, y, z) -> np.ndarray:
        """a*(nearest state) as a level index, per point."""
        return self.action[self.nearest_state(x, y, z)[0]]

    def target_depth(self, x, y, z) -> np.ndarray:
        """z of a*(nearest state), m, per point."""
        return self.levels[self.action_at(x, y, z)]

    def q_at(self, x, y, z) -> tuple[np.ndarray, np.ndarray]:
        """(Q*(nearest state, ·), feasible mask), each (n_points, n_levels)."""
        q = self.q[self.nearest_state(x, y, z)[0]]
        return q, np.isfinite(q)

    def value_at(self, x, y, z) -> np.ndarray:
        """V by inverse-distance weights over the point's lattice cell (module docstring)."""
        columns, levels, weights, inside = self._cell_vertices(x, y, z)
        result = np.einsum("ij,ij->i", weights, self._extended_value[columns, levels])
        return np.where(inside, result, self.failure_penalty)

    def interpolated_action(self, x, y, z) -> np.ndarray:
        """The action (level index) of best Q interpolated around each point: Q* over the
        vertices of the point's lattice cell that are states, with ``value_at``'s
        inverse-distance weights (an action infeasible at a vertex is worth the failure
        penalty there), among the actions feasible at the nearest state; the nearest state's
        a* where no vertex of the cell is a state. Vertices that are no state add the same to
        every action, so they are left out."""
        nearest = self.nearest_state(x, y, z)[0]
        columns, levels, weights, inside = self._cell_vertices(x, y, z)
        vertex_state = np.where(inside[:, None], self.node_state[columns, levels], -1)
        weights = np.where(vertex_state >= 0, weights, 0.0)
        q = self.q[np.maximum(vertex_state, 0)]
        q = np.where(np.isfinite(q), q, self.failure_penalty)
        score = np.einsum("ij,ijk->ik", weights, q)
        score = np.where(self.feasible[nearest], score, -np.inf)
        return np.where(weights.sum(axis=1) > 0, np.argmax(score, axis=1),
                        self.action[nearest])

    @cached_property
    def node_state(self) -> np.ndarray:
        """(n_columns, n_levels) state index of every lattice node, −1 where it is no state."""
        return self.lattice.column_states().astype(np.int64)

    def _cell_vertices(self, x, y, z):
        """(columns (n, 8), levels (n, 8), inverse-distance weights (n, 8), inside (n,)) of the
        vertices of each point's lattice cell: the 4 of its horizontal cell on the level above
        and on the level below (weight 0 on the level below for a point on a level), and
        whether the point lies inside the lattice."""
        lat = self.lattice
        p = self._points(x, y, z)
        cell = lat.locate(p[:, 0], p[:, 1])
        columns, _ = lat.horizontal_weights(cell)
        s = lat.stride_xy
        dx = (cell.fx[:, None] - np.array([0, 1, 0, 1])) * s
        dy = (cell.fy[:, None] - np.array([0, 0, 1, 1])) * s
        horizontal = np.hypot(dx, dy)
        sz = lat.stride_z_m
        position = (lat.z[0] - p[:, 2]) / sz
        nearest_level = np.rint(position)
        on_level = np.abs(position - nearest_level) <= VERTEX_SNAP_FRACTION
        upper = np.clip(np.floor(position), 0, max(lat.n_levels - 2, 0)).astype(np.int64)
        upper = np.where(on_level, np.clip(nearest_level, 0, lat.n_levels - 1), upper).astype(
            np.int64)
        lower = np.minimum(upper + 1, lat.n_levels - 1)
        fz = np.where(on_level, 0.0, position - upper)
        distance = np.concatenate([np.hypot(horizontal, (fz * sz)[:, None]),
                                   np.hypot(horizontal, ((1.0 - fz) * sz)[:, None])], axis=1)
        distance[on_level, 4:] = np.inf
        weights = inverse_distance_weights(distance, VERTEX_SNAP_FRACTION * s)
        levels = np.concatenate([np.broadcast_to(upper[:, None], (upper.size, 4)),
                                 np.broadcast_to(lower[:, None], (lower.size, 4))], axis=1)
        inside = cell.inside & (position >= -VERTEX_SNAP_FRACTION) & (
            position <= lat.n_levels - 1 + VERTEX_SNAP_FRACTION)
        return np.concatenate([columns, columns], axis=1), levels, weights, inside

    # ---------------------------------------------------------------- persistence
    def to_dataset(self) -> xr.Dataset:
        lat = self.lattice
        ds = lat.to_dataset()
        ds["value"] = (("state",), self.value, {"units": "reward", "long_name": "V*"})
        ds["q"] = (("state", "action"), self.q,
                   {"units": "reward", "long_name": "Q*(s, a), -inf where infeasible"})
        ds["action"] = (("state",), self.action.astype(np.int32),
                        {"long_name": "a*(s), index of the target level in lattice_z"})
        ds["state_column"] = (("state",), lat.state_column,
                              {"description": "lattice column j * nx + i"})
        ds["state_level"] = (("state",), lat.state_level.astype(np.int32))
        ds["residual"] = (("iteration",), self.residuals,
                          {"long_name": "Bellman residual ||V_k+1 - V_k||_inf per iteration"})
        ds.attrs.update({
            "format": FORMAT,
            "icenav_version": __version__,
            "failure_penalty": float(self.failure_penalty),
            "discount": float(self.discount),
            "parameters": json.dumps(self.parameters, sort_keys=True),
            "solver": json.dumps(self.solver, sort_keys=True),
            "input_hash": self.input_hash,
            "array_hash": self.array_hash,
        })
        return ds

    def save(self, path: str | Path) -> Path:
        """Write to NetCDF (temporary name in the same folder, then renamed)."""
        return write_netcdf(self.to_dataset(), Path(path))

    @classmethod
    def load(cls, path: str | Path) -> PolicyStore:
        """Read a policy written by :meth:`save`; the arrays must match the stored hash."""
        path = Path(path)
        ds = read_netcdf(path, FORMAT, "policy")
        lattice = Lattice.from_dataset(ds)
        if not (np.array_equal(ds["state_column"].values, lattice.state_column)
                and np.array_equal(ds["state_level"].values, lattice.state_level)):
            raise ValueError(f"{path}: the stored states do not match the stored lattice")
        store = cls(lattice=lattice, value=ds["value"].values, q=ds["q"].values,
                    action=ds["action"].values, failure_penalty=float(ds.attrs["failure_penalty"]),
                    discount=float(ds.attrs["discount"]),
                    parameters=json.loads(ds.attrs["parameters"]),
                    solver=json.loads(ds.attrs["solver"]), residuals=ds["residual"].values,
                    input_hash=str(ds.attrs.get("input_hash", "")))
        if store.array_hash != ds.attrs.get("array_hash"):
            raise ValueError(f"{path}: the arrays do not match the stored hash (file damaged "
                             "or edited)")
        return store
