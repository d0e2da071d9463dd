"""Belief lookahead: one step of belief-space planning past QMDP, over the particle belief.

QMDP (``guidance.qmdp``) scores an action as if every uncertainty vanished after it. The
lookahead plans one decision further in belief space: after action a the vehicle's particles
move on (b → b'_a), its next readings o arrive and its belief becomes the posterior b'_{a,o},
on which it must choose its next action without knowing where it is. With QMDP as the value
of that next belief (the leaf),

    Q_LA(b, a) = r(b, a) + γ E_o[V_Q(b'_{a,o})],   V_Q(b') = max_a' Σ_j b'(j) Q*(s̃'_j, a').

Because E_o[Σ_j b'_{a,o}(j) V*(s̃'_j)] is the prior expectation of V* after the move, this is
QMDP less the expected value of not knowing the next state,

    Q_LA(b, a) = Q_QMDP(b, a) − γ E_o[G_a(o) | under way],
    G_a(o) = Σ_j b'_{a,o}(j) max_a' Q*(s̃'_j, a') − max_a' Σ_j b'_{a,o}(j) Q*(s̃'_j, a') ≥ 0:

the loss of choosing one depth for the whole next belief instead of each particle's own best.
It is zero when the next readings pin the state down or when every particle would choose
alike, and large where the belief straddles states whose best actions differ (the two sides of
an inflow core, a wall). An action is worth more when what follows it is better known: this is
how the lookahead values information.

Computed here:

- Q_QMDP(b, a) exactly, as ``qmdp_scores`` over the belief points (every flow sample, through
  Q*); the candidates are its actions feasible for the whole belief;
- the correction by sampling: each belief point moves one decision period at its own flow
  sample and random walk (``ParticleFilter.flow_step``, the filter's own motion model). The
  horizontal move does not depend on the action (the MDP's transition takes the flow at the
  current depth), so neither do the next readings' likelihoods; the next depth is the action's
  level. Particle j is then at the lattice node nearest (x'_j, y'_j) on level a, s̃'_j; it is
  still under way there when that node is a state and (x'_j, y'_j, z_a) is navigable in the
  planning geometry, and otherwise ended (arrived or lost): ended particles take no further
  decision and drop out of G (the vehicle knows it is still under way);
- the expectation is over the hypotheses that go on (below): where the vehicle ends is the
  business of QMDP's term, from the MDP's own transitions; weighing G by the sampled chance
  of going on would make an action that loses more particles look less uncertain;
- E_o by ``hypotheses`` of the moved belief points taken as the truth in turn (evenly spaced
  in the belief's systematic draw): each yields readings from the vehicle's own sensing model
  (``NextReadings``: the fix with its σ, or the acoustic ranges of the sources in range, each
  heard unless it drops out), drawn with noise; b'_{a,o} weighs every particle by their
  likelihood (``ParticleFilter.log_likelihood``). A hypothesis that has ended is left out.
  Pressure depth carries no information here (every particle is at z_a) and contacts are not
  predicted;
- at the next decision an action infeasible at a particle's state is worth the failure value
  there (committing to it loses the vehicle).

So with exact readings the lookahead is QMDP (every G is 0) and with an exact belief it is the
MDP. Random numbers come from the vehicle's ``Stream.LOOKAHEAD`` stream, draws 4d … 4d + 3 at
its d-th decision. Cost per decision and vehicle: belief points × candidate actions ×
hypotheses × levels multiply-adds (``benchmarks/bench_belief.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from icenav.config import LocalisationConfig
from icenav.guidance.base import Readings
from icenav.guidance.particles import ParticleFilter
from icenav.guidance.qmdp import ParticleQMDPController, best_levels, qmdp_scores
from icenav.ocean.geometry import Geometry
from icenav.planning.store import PolicyStore
from icenav.streams import Stream, VehicleStreams

#: Standard deviation (m) a predicted reading is given when its sensor is exact (σ = 0), so its
#: likelihood singles out the particles where it was taken.
EXACT_READING_SIGMA_M = 1e-3


@dataclass(frozen=True)
class NextReadings:
    """What the vehicle expects its sensors to tell it at the next decision.

    Attributes:
        fix_sigma_m: σ per axis of a horizontal position fix at every decision, m; None: no fix
            (the acoustic model gives one only at release).
        sources_xy: (k, 2) acoustic sources, local m of the planning model (k = 0: none).
        range_sigma_m: σ_0 of a range, m.
        range_sigma_per_m: κ, the part of a range's σ per metre of range.
        max_range_m: sources farther than this are not heard, m.
        dropout_probability: chance that a source in range is not heard.
    """

    fix_sigma_m: float | None = None
    sources_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    range_sigma_m: float = 0.0
    range_sigma_per_m: float = 0.0
    max_range_m: float = np.inf
    dropout_probability: float = 0.0

    @property
    def normals_per_reading(self) -> int:
        """Standard normals one predicted set of readings takes."""
        return 2 + self.sources_xy.shape[0]

    def draw(self, x: np.ndarray, y: np.ndarray, normals: np.ndarray, uniforms: np.ndarray
             ) -> Readings:
        """Readings taken at the true positions (x, y) (n,), local m, with ``normals`` (n,
        ``normals_per_reading``) for their errors and ``uniforms`` (n, k) for the drop-outs."""
        n, k = x.size, self.sources_xy.shape[0]
        readings = Readings.none(n, k)
        if self.fix_sigma_m is not None:
            sigma = max(self.fix_sigma_m, EXACT_READING_SIGMA_M)
            readings.fix_x[:] = x + sigma * normals[:, 0]
            readings.fix_y[:] = y + sigma * normals[:, 1]
            readings.fix_sigma_m[:] = sigma
        if k:
            distance = np.hypot(x[:, None] - self.sources_xy[None, :, 0],
                                y[:, None] - self.sources_xy[None, :, 1])
            heard = (distance <= self.max_range_m) & (uniforms >= self.dropout_probability)
            sigma = np.maximum(self.range_sigma_m + self.range_sigma_per_m * distance,
                               EXACT_READING_SIGMA_M)
            readings.ranges_m[:] = np.where(heard, distance + sigma * normals[:, 2:], np.nan)
            readings.range_sigma_m[:] = np.where(heard, sigma, np.nan)
        return readings


def next_readings(localisation: LocalisationConfig, decision_period_s: float,
                  sources_xy: np.ndarray | None) -> NextReadings:
    """The readings a vehicle sensing as ``localisation.sensing`` says expects at its next
    decision: the Gaussian fix (σ ``sigma_x_m``; a correlated error is taken as fresh), or the
    acoustic ranges to ``sources_xy`` (k, 2), local m, when a fix falls due within one decision
    period ``decision_period_s`` (s) and none otherwise."""
    if localisation.sensing == "gaussian_fix":
        return NextReadings(fix_sigma_m=localisation.sigma_x_m)
    acoustic = localisation.acoustic
    if sources_xy is None or acoustic.fix_period_s > decision_period_s * (1 + 1e-9):
        return NextReadings()
    return NextReadings(sources_xy=np.asarray(sources_xy, dtype=np.float64).reshape(-1, 2),
                        range_sigma_m=acoustic.range_sigma_m,
                        range_sigma_per_m=acoustic.range_sigma_per_km / 1000.0,
                        max_range_m=acoustic.max_range_km * 1000.0,
                        dropout_probability=acoustic.dropout_probability)


class BeliefLookaheadController(ParticleQMDPController):
    """The belief lookahead (module docstring) over the vehicle's particle belief: the
    particle filter, belief points, start and fallback of ``ParticleQMDPController``, with the
    action chosen by Q_LA instead of QMDP.

    Attributes:
        next_readings: the vehicle's sensing model, for the readings it expects next.
        hypotheses: belief points taken in turn as the truth for E_o.
    """

    name = "lookahead_pf"

    def __init__(self, policy: PolicyStore, geometry: Geometry, particle_filter: ParticleFilter,
                 next_readings: NextReadings, *, hypotheses: int = 8,
                 start_sigma_m: tuple[float, float, float] = (100.0, 100.0, 3.0),
                 depth_rating_m: float = np.inf, belief_points: int = 64):
        super().__init__(policy, geometry, particle_filter, start_sigma_m=start_sigma_m,
                         depth_rating_m=depth_rating_m, belief_points=belief_points)
        if hypotheses < 1:
            raise ValueError(f"lookahead hypotheses must be at least 1, got {hypotheses}")
        self.next_readings = next_readings
        self.hypotheses = min(int(hypotheses), self.belief_points)
        self._q = np.ascontiguousarray(policy.q, dtype=np.float64)
        self._node_state = np.ascontiguousarray(policy.node_state)
        self._level_z = np.asarray(policy.levels, dtype=np.float64)

    def reset(self, n: int, streams: VehicleStreams) -> None:
        super().reset(n, streams)
        self.changed_decisions = 0

    def diagnostics(self) -> dict[str, int | float | str]:
        """``ParticleQMDPController``'s, the hypotheses, and the decisions where the lookahead
        chose otherwise than QMDP on the same belief points would have."""
        return {**super().diagnostics(), "lookahead_hypotheses": self.hypotheses,
                "changed_decisions": self.changed_decisions}

    def _choose(self, rows: np.ndarray, px: np.ndarray, py: np.ndarray, pz: np.ndarray
                ) -> np.ndarray:
        """Q_LA's action (z, m; NaN where QMDP has no action feasible for the belief)."""
        prob = np.full(px.shape, 1.0 / self.belief_points)
        score, _ = qmdp_scores(self.policy, self.geometry, self.depth_rating_m, px, py, pz, prob)
        candidates = np.isfinite(score)
        penalty = self.next_step_loss(rows, px, py, pz, candidates)
        levels = self.policy.levels
        action = best_levels(levels, np.where(candidates, score - self.policy.discount * penalty,
                                              -np.inf))
        qmdp = best_levels(levels, score)
        self.changed_decisions += int(np.count_nonzero((action != qmdp) & np.isfinite(action)))
        return action

    def next_step_loss(self, rows: np.ndarray, px: np.ndarray, py: np.ndarray, pz: np.ndarray,
                       candidates: np.ndarray) -> np.ndarray:
        """E_o[G_a(o) | under way] (len(rows), n_levels), reward units, of vehicles ``rows``
        with belief points (px, py, pz) (len(rows), m), for the ``candidates`` actions (0
        elsewhere)."""
        n, m = px.shape
        streams = self._streams.subset(rows)
        step = 4 * self.filter.decision
        x_next, y_next = self.filter.flow_step(
            px, py, pz, streams.uniform(Stream.LOOKAHEAD, step, m),
            streams.normal(Stream.LOOKAHEAD, step + 1, 2 * m))
        wet, ceiling, floor = self.geometry.bounds_at(x_next, y_next)
        ceiling = np.where(wet, ceiling, -np.inf)
        lattice = self.policy.lattice
        i = np.rint((x_next - lattice.x[0]) / lattice.stride_xy)
        j = np.rint((y_next - lattice.y[0]) / lattice.stride_xy)
        inside = (i >= 0) & (i < lattice.x.size) & (j >= 0) & (j < lattice.y.size)
        column = np.where(inside, j * lattice.x.size + i, -1).astype(np.int64)

        h = self.hypotheses
        truth = (np.arange(h) * m) // h
        model = self.next_readings
        k = model.sources_xy.shape[0]
        readings = model.draw(
            x_next[:, truth].ravel(), y_next[:, truth].ravel(),
            streams.normal(Stream.LOOKAHEAD, step + 2, h * model.normals_per_reading
                           ).reshape(n * h, -1),
            streams.uniform(Stream.LOOKAHEAD, step + 3, max(h * k, 1))[:, :h * k]
            .reshape(n * h, k))
        log_like, _ = self.filter.log_likelihood(
            np.repeat(x_next, h, axis=0), np.repeat(y_next, h, axis=0),
            np.zeros((n * h, m)), readings)
        log_like -= log_like.max(axis=1, keepdims=True)
        weights = np.exp(log_like).reshape(n, h, m)
        return next_step_loss(candidates, column, ceiling, floor, self._level_z,
                              self._node_state, self._q, float(self.policy.failure_penalty),
                              truth.astype(np.int64), weights)


@njit(parallel=True, cache=True)
def next_step_loss(candidates, column, ceiling, floor, level_z, node_state, q, failure_value,
                   truth, weights):
    """E_o[G_a(o) | under way] (n, n_levels) of the module docstring, 0 where not a candidate
    or where every hypothesis has ended.

    Args:
        candidates: (n, n_levels) bool, the actions to evaluate per vehicle.
        column: (n, m) lattice column nearest each moved particle, −1 off the lattice.
        ceiling, floor: (n, m) the planning geometry's ceiling and floor there, m (ceiling
            −inf where the column is not navigable).
        level_z: (n_levels,) z of the levels, m.
        node_state: (n_columns, n_levels) state index of each node, −1 where it is no state.
        q: (n_states, n_levels) Q*, −inf where infeasible.
        failure_value: the value of being lost.
        truth: (h,) the particles taken in turn as the truth.
        weights: (n, h, m) each particle's likelihood of the readings of each hypothesis.
    """
    n, n_levels = candidates.shape
    m = column.shape[1]
    h = truth.size
    out = np.zeros((n, n_levels))
    for v in prange(n):
        state = np.empty(m, dtype=np.int64)
        own_best = np.empty(m)
        shared = np.empty(n_levels)
        for a in range(n_levels):
            if not candidates[v, a]:
                continue
            za = level_z[a]
            for p in range(m):
                s = -1
                c = column[v, p]
                if c >= 0 and floor[v, p] <= za <= ceiling[v, p]:
                    s = node_state[c, a]
                state[p] = s
                if s >= 0:
                    best = -np.inf
                    for b in range(n_levels):
                        best = max(best, q[s, b])
                    own_best[p] = best
            total = 0.0
            going_on = 0
            for o in range(h):
                if state[truth[o]] < 0:
                    continue  # that truth has ended: no next decision
                going_on += 1
                mass = 0.0
                expected_own = 0.0
                shared[:] = 0.0
                for p in range(m):
                    s = state[p]
                    w = weights[v, o, p]
                    if s < 0 or w == 0.0:
                        continue
                    mass += w
                    expected_own += w * own_best[p]
                    for b in range(n_levels):
                        value = q[s, b]
                        shared[b] += w * (value if value > -np.inf else failure_value)
                if mass > 0.0:
                    total += (expected_own - shared.max()) / mass
            if going_on:
                out[v, a] = total / going_on
    return out
