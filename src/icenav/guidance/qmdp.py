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

import copy

import numpy as np

from icenav.config import LocalisationConfig
from icenav.guidance.base import Observation, PolicyLookup
from icenav.guidance.belief import GaussHermiteBelief
from icenav.guidance.particles import ParticleFilter, systematic_indices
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
        px, py, pz = self.belief.points(ex, ey, ez)
        prob = np.broadcast_to(self.belief.weights[None, :], px.shape)
        action, has_mass = qmdp_actions(self.policy, self.geometry, self.depth_rating_m,
                                        px, py, pz, prob)
        fallback = np.isnan(action)
        self.decisions += ex.size
        self.fallback_decisions += int(fallback.sum())
        self.no_probability_decisions += int((~has_mass).sum())
        if fallback.any():
            action[fallback] = self.policy.target_depth(ex[fallback], ey[fallback], ez[fallback])
        return action


def qmdp_actions(policy: PolicyLookup, geometry: Geometry, depth_rating_m: float,
                 px: np.ndarray, py: np.ndarray, pz: np.ndarray, prob: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The QMDP action (z, m) of n beliefs of m weighted points each (px, py, pz, prob: (n, m)):
    a* = argmax over A(B) of ``qmdp_scores``. Returns (action, NaN where A(B) is empty or no
    point has probability; whether each belief has any)."""
    score, has_mass = qmdp_scores(policy, geometry, depth_rating_m, px, py, pz, prob)
    return best_levels(policy.levels, score), has_mass


def best_levels(levels: np.ndarray, score: np.ndarray) -> np.ndarray:
    """z (m) of the level of best ``score`` (n, n_levels) per row; NaN where every score is
    −inf (no feasible action)."""
    best = np.argmax(score, axis=1)
    return np.where(np.isfinite(score).any(axis=1),
                    np.asarray(levels, dtype=np.float64)[best], np.nan)


def qmdp_scores(policy: PolicyLookup, geometry: Geometry, depth_rating_m: float,
                px: np.ndarray, py: np.ndarray, pz: np.ndarray, prob: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """QMDP's score of every level for n beliefs of m weighted points each (px, py, pz, prob:
    (n, m)): points outside navigable water or below the depth rating carry no probability
    (the others renormalised); Σ_i p_i Q*(s̃_i, a) over A(B) = ∩ A(s̃_i), −inf elsewhere.
    Returns (scores (n, n_levels), whether each belief has any probability)."""
    n, m = px.shape
    navigable = geometry.navigable(px, py, pz) & (pz >= -depth_rating_m)
    prob = np.where(navigable, prob, 0.0)
    total = prob.sum(axis=1)
    has_mass = total > 0
    prob = prob / np.where(has_mass, total, 1.0)[:, None]

    levels = np.asarray(policy.levels, dtype=np.float64)
    q, feasible = policy.q_at(px.ravel(), py.ravel(), pz.ravel())
    q = np.asarray(q, dtype=np.float64).reshape(n, m, levels.size)
    feasible = np.asarray(feasible, dtype=bool).reshape(n, m, levels.size)
    counted = (prob > 0)[:, :, None]
    feasible_all = np.all(feasible | ~counted, axis=1) & has_mass[:, None]
    q = np.where(counted & feasible, q, 0.0)  # −inf of infeasible actions never counts
    expected = (prob[:, :, None] * q).sum(axis=1)
    return np.where(feasible_all, expected, -np.inf), has_mass


class ParticleQMDPController:
    """QMDP over the vehicle's own particle belief (``guidance.particles``) instead of a
    Gaussian around a fix: the vehicle keeps its belief from its raw readings and the planning
    flow model, and acts on it.

    At its first decision each vehicle's particles start as N(first fix, diag(σ_start²)) (the
    release point, known from the ship: the sensors give a fix then); at every later decision
    they are weighed by the readings. The action is the QMDP action (``qmdp_actions``) over
    ``belief_points`` particles drawn from the belief by systematic resampling at fixed offsets
    (equal weights), falling back on the MDP action at the belief's mean when no action is
    feasible for all of them; the particles then move through the decision period at the
    commanded depth.

    Attributes:
        policy: the solved policy.
        geometry: the planning model's geometry.
        filter: the particle filter (its flow statistics, noise and sources).
        start_sigma_m: (σx, σy, σz) of the belief at release, m.
        depth_rating_m: belief points deeper than this carry no probability, m.
        belief_points: particles the QMDP expectation is taken over, per vehicle.
        last_estimate: (n, 3) the belief's mean at the latest decision, m (NaN for vehicles
            no longer under way).
    """

    name = "qmdp_pf"

    def __init__(self, policy: PolicyLookup, geometry: Geometry, particle_filter: ParticleFilter,
                 *, start_sigma_m: tuple[float, float, float] = (100.0, 100.0, 3.0),
                 depth_rating_m: float = np.inf, belief_points: int = 64):
        self.policy = policy
        self.geometry = geometry
        self.filter = particle_filter
        self.start_sigma_m = tuple(float(s) for s in start_sigma_m)
        self.depth_rating_m = float(depth_rating_m)
        self.belief_points = int(belief_points)

    def __copy__(self) -> ParticleQMDPController:
        """Another batch's controller: its own particle filter state, the same policy,
        geometry and flow model."""
        other = object.__new__(type(self))
        other.__dict__.update(self.__dict__)
        other.filter = copy.copy(self.filter)
        return other

    def reset(self, n: int, streams: VehicleStreams) -> None:
        if streams.n != n:
            raise ValueError(f"QMDP (particles) reset for {n} vehicles with streams for "
                             f"{streams.n}")
        self._streams = streams
        self._started = False
        self.decisions = 0
        self.fallback_decisions = 0

    def diagnostics(self) -> dict[str, int | float | str]:
        """Counters since ``reset`` and the belief's size."""
        return {"decisions": self.decisions, "fallback_decisions": self.fallback_decisions,
                "filter_restarts": self.filter.restarts, "particles": self.filter.n_particles,
                "belief_points": self.belief_points}

    def command(self, observation: Observation) -> np.ndarray:
        readings = observation.readings
        if readings is None:
            raise ValueError("QMDP over particles needs the sensors' raw readings; this sensor "
                             "gives only estimates")
        live = observation.live
        if not self._started:
            if not np.all(np.isfinite(readings.fix_x[live]) & np.isfinite(readings.depth_z[live])):
                raise ValueError("QMDP over particles needs a fix and a depth at release")
            self.filter.reset(self._streams, np.where(live, readings.fix_x, 0.0),
                              np.where(live, readings.fix_y, 0.0),
                              np.where(live, readings.depth_z, 0.0), self.start_sigma_m)
            self._started = True
        else:
            self.filter.update(readings, active=live)
        target = np.full(observation.n, np.nan)
        mean = self.filter.mean()
        self.last_estimate = np.where(live[:, None], mean, np.nan)
        rows = np.flatnonzero(live)
        if rows.size:
            action = self._choose(rows, *self._belief_points(rows))
            fallback = np.isnan(action)
            if fallback.any():
                at = rows[fallback]
                action[fallback] = self.policy.target_depth(mean[at, 0], mean[at, 1],
                                                            mean[at, 2])
            target[rows] = action
            self.decisions += rows.size
            self.fallback_decisions += int(fallback.sum())
        self.filter.predict(target, active=live)
        return target

    def _choose(self, rows: np.ndarray, px: np.ndarray, py: np.ndarray, pz: np.ndarray
                ) -> np.ndarray:
        """The action (z, m; NaN: none feasible for the whole belief) of vehicles ``rows``
        from their belief points (len(rows), belief_points): QMDP's."""
        prob = np.full(px.shape, 1.0 / self.belief_points)
        return qmdp_actions(self.policy, self.geometry, self.depth_rating_m, px, py, pz,
                            prob)[0]

    def position_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """The belief's mean (x, y) at the latest decision, local m (NaN when not under way)."""
        return self.last_estimate[:, 0], self.last_estimate[:, 1]

    def _belief_points(self, rows: np.ndarray):
        """``belief_points`` particles of each vehicle ``rows``, drawn in proportion to their
        weights at the offsets (k + ½)/K (systematic resampling without randomness)."""
        k = self.belief_points
        points = np.broadcast_to((np.arange(k)[None, :] + 0.5) / k, (rows.size, k))
        pick = systematic_indices(self.filter.weights[rows], points)
        return tuple(a[rows[:, None], pick] for a in (self.filter.x, self.filter.y,
                                                      self.filter.z))
