"""The QMDP policy (Littman et al. 1995; paper eq. 7): the best belief-expected Q*.

At each decision the vehicle's sensing model gives it a position estimate (in the paper's model,
a noisy fix: ``simulation.sensing.GaussianFixSensor``), and it holds the Gaussian belief
N(estimate, diag(σx², σy², σz²)) (σ from ``LocalisationConfig``) represented by a tensor
Gauss–Hermite rule (``LocalisationConfig.quadrature_points`` per axis: 3 → 27 points). Belief
points outside navigable water (or deeper than the depth rating) carry no probability: the
weights of the others are renormalised. The action is

    a*(B) = argmax_{a ∈ A(B)} Σ_i p_i Q*(s̃_i, a),    A(B) = ∩_{i: p_i > 0} A(s̃_i),

with s̃_i the lattice state nearest to belief point i. When A(B) is empty (or no belief point is
navigable) the vehicle falls back on the MDP action of the estimate's nearest state, which is
feasible there; ``fallback_decisions`` counts these decisions.
"""

from __future__ import annotations

import numpy as np

from icenav.config import LocalisationConfig
from icenav.guidance.base import Observation, PolicyLookup
from icenav.guidance.belief import GaussHermiteBelief
from icenav.ocean.geometry import Geometry
from icenav.streams import VehicleStreams


class QMDPController:
    """QMDP over a Gaussian belief around the position estimate (see the module docstring).

    Attributes:
        policy: the solved policy (Q*, feasible actions, levels).
        geometry: the cavity geometry, to truncate the belief to navigable water.
        localisation: the belief's spread and quadrature.
        depth_rating_m: belief points deeper than this carry no probability, m.
        belief: the quadrature rule.
        decisions: decisions taken by running vehicles since ``reset``.
        fallback_decisions: of these, the ones where A(B) was empty.
        no_probability_decisions: of the fallbacks, those with no navigable belief point.
    """

    name = "qmdp"

    def __init__(self, policy: PolicyLookup, geometry: Geometry,
                 localisation: LocalisationConfig | None = None,
                 depth_rating_m: float = np.inf):
        self.policy = policy
        self.geometry = geometry
        self.localisation = localisation or LocalisationConfig()
        self.depth_rating_m = float(depth_rating_m)
        self.belief = GaussHermiteBelief.from_config(self.localisation)
        self.levels = np.asarray(policy.levels, dtype=np.float64)

    def reset(self, n: int, streams: VehicleStreams) -> None:
        if streams.n != n:
            raise ValueError(f"QMDP reset for {n} vehicles with streams for {streams.n}")
        self.decisions = 0
        self.fallback_decisions = 0
        self.no_probability_decisions = 0

    def diagnostics(self) -> dict[str, int | str]:
        """Counters since ``reset`` and the quadrature used."""
        nx, ny, nz = self.belief.points_per_axis
        return {
            "decisions": self.decisions,
            "fallback_decisions": self.fallback_decisions,
            "no_probability_decisions": self.no_probability_decisions,
            "belief_points": self.belief.size,
            "quadrature": f"Gauss-Hermite {nx} x {ny} x {nz}",
        }

    def command(self, observation: Observation) -> np.ndarray:
        target = np.full(observation.n, np.nan)
        live = observation.live
        if live.any():
            target[live] = self.select(observation.x[live], observation.y[live],
                                       observation.z[live])
        return target

    def select(self, ex: np.ndarray, ey: np.ndarray, ez: np.ndarray) -> np.ndarray:
        """QMDP actions (z, m) for beliefs centred on estimates ex, ey, ez (n,)."""
        n, m = ex.size, self.belief.size
        px, py, pz = self.belief.points(ex, ey, ez)
        navigable = self.geometry.navigable(px, py, pz) & (pz >= -self.depth_rating_m)
        prob = np.where(navigable, self.belief.weights[None, :], 0.0)
        total = prob.sum(axis=1)
        has_mass = total > 0
        prob = prob / np.where(has_mass, total, 1.0)[:, None]

        q, feasible = self.policy.q_at(px.ravel(), py.ravel(), pz.ravel())
        n_levels = self.levels.size
        q = np.asarray(q, dtype=np.float64).reshape(n, m, n_levels)
        feasible = np.asarray(feasible, dtype=bool).reshape(n, m, n_levels)
        counted = (prob > 0)[:, :, None]
        feasible_all = np.all(feasible | ~counted, axis=1) & has_mass[:, None]
        q = np.where(counted & feasible, q, 0.0)  # −inf of infeasible actions never counts
        expected = (prob[:, :, None] * q).sum(axis=1)
        score = np.where(feasible_all, expected, -np.inf)
        best = np.argmax(score, axis=1)
        chosen = feasible_all.any(axis=1)
        action = np.where(chosen, self.levels[best], np.nan)

        fallback = ~chosen
        self.decisions += n
        self.fallback_decisions += int(fallback.sum())
        self.no_probability_decisions += int((~has_mass).sum())
        if fallback.any():
            action[fallback] = self.policy.target_depth(ex[fallback], ey[fallback], ez[fallback])
        return action
