"""A solved policy's outcome probabilities under the planning model, without Monte Carlo.

Fixing the policy a*(s) turns the guidance MDP into an absorbing Markov chain on its states
(``GuidanceMDP.policy_chain``): one decision period from state s ends at state s' with
probability P_π(s, s'), in end region r with probability e_r(s), or lost (failure) with
probability ℓ(s). The probabilities of the outcomes within H decisions follow from

    A_0 = 0,  A_{k+1} = e + P_π · A_k      (per end region; likewise L for failure),

exactly, by H sparse products; what is left after H decisions, 1 − Σ_r A_H,r − L_H, times out.
With T the decision at which a vehicle arrives, E[T | T ≤ H] = H − Σ_{k<H} A_k / A_H (any
region). Arrivals count at the end of a decision period, where the simulator counts the moment
a vehicle enters the region, so the chain's arrival times are late by up to one period.

This is the planning model as the MDP sees it: flow samples independent from one decision to
the next (the empirical distribution of the record), and the next position spread over its
lattice cell's vertices by the inverse-distance weights (paper eq. 6), which act as a
diffusion. Vehicles flown in the record (``simulation``) see the time-correlated flow in
continuous space; the difference between the two is the planning model's own error.

Release points: the states over open water (``release_candidates``) are where a ship can put a
vehicle in; ``rank_candidates`` orders them by their forecast.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from icenav.ocean.geometry import Geometry
from icenav.planning.lattice import Lattice
from icenav.planning.mdp import GuidanceMDP


@dataclass(frozen=True, eq=False)
class ReachForecast:
    """The outcome probabilities of a policy from every state, within a horizon.

    Attributes:
        reach: (n_states, n_regions) probability of reaching each end region within
            ``decisions`` decision periods.
        lost: (n_states,) probability of failure (leaving navigable water, swept out) within
            the horizon.
        mean_arrival_decisions: (n_states,) E[T | arrival within the horizon], decision periods
            (NaN where no arrival is possible).
        tracked_states: (m,) states whose arrival-time distribution is kept.
        arrival_cdf: (decisions + 1, m) probability of arrival (any region) within k
            decisions from each tracked state, k = 0..decisions.
        decisions: H, decision periods in the horizon.
        decision_period_s: δ, s.
        region_names: name of each end region.
    """

    reach: np.ndarray
    lost: np.ndarray
    mean_arrival_decisions: np.ndarray
    tracked_states: np.ndarray
    arrival_cdf: np.ndarray
    decisions: int
    decision_period_s: float
    region_names: tuple[str, ...]

    @property
    def reach_any(self) -> np.ndarray:
        """(n_states,) probability of reaching some end region within the horizon."""
        return self.reach.sum(axis=1)

    @property
    def timed_out(self) -> np.ndarray:
        """(n_states,) probability of being still under way at the end of the horizon."""
        return np.maximum(1.0 - self.reach_any - self.lost, 0.0)

    def median_arrival_h(self, state: int) -> float | None:
        """Median arrival time (h) from a tracked ``state`` among the vehicles that arrive
        within the horizon: the first k with A_k ≥ A_H / 2, times δ; None if none arrive."""
        where = np.flatnonzero(self.tracked_states == state)
        if where.size == 0:
            raise ValueError(f"state {state} is not tracked (tracked: "
                             f"{self.tracked_states.tolist()})")
        cdf = self.arrival_cdf[:, where[0]]
        if cdf[-1] <= 0.0:
            return None
        return float(np.argmax(cdf >= 0.5 * cdf[-1])) * self.decision_period_s / 3600.0

    def at(self, state: int) -> dict:
        """JSON-ready outcome probabilities from ``state`` (arrival times in h)."""
        mean = self.mean_arrival_decisions[state]
        result = {
            "reached": float(self.reach_any[state]),
            "reached_by_region": {name: float(p) for name, p in
                                  zip(self.region_names, self.reach[state], strict=True)},
            "lost": float(self.lost[state]),
            "timed_out": float(self.timed_out[state]),
            "mean_arrival_h": None if np.isnan(mean) else
            float(mean * self.decision_period_s / 3600.0),
            "horizon_decisions": self.decisions,
        }
        if state in self.tracked_states:
            result["median_arrival_h"] = self.median_arrival_h(state)
        return result


def forecast_reach(mdp: GuidanceMDP, action: np.ndarray, decisions: int,
                   tracked_states: Sequence[int] = ()) -> ReachForecast:
    """The outcome probabilities of the policy ``action`` (a level index per state) on ``mdp``
    within ``decisions`` decision periods, from every state (module docstring); the
    arrival-time distribution is kept for ``tracked_states``."""
    if isinstance(decisions, bool) or not isinstance(decisions, (int, np.integer)) \
            or decisions < 1:
        raise ValueError(f"decisions must be a positive number of decision periods, got "
                         f"{decisions!r}")
    tracked = np.asarray(tracked_states, dtype=np.int64).reshape(-1)
    if tracked.size and (tracked.min() < 0 or tracked.max() >= mdp.n_states):
        raise ValueError(f"tracked_states must be state indices below {mdp.n_states}, got "
                         f"{tracked.tolist()}")
    chain = mdp.policy_chain(action)
    # columns: the end regions, then failure
    step = np.column_stack([chain.arrival, chain.lost])
    outcome = np.zeros_like(step)
    arrived_sum = np.zeros(mdp.n_states)  # Σ_{k<H} A_k, any region
    cdf = np.zeros((decisions + 1, tracked.size))
    n_regions = chain.arrival.shape[1]
    for k in range(1, decisions + 1):
        arrived_sum += outcome[:, :n_regions].sum(axis=1)
        outcome = step + chain.transitions @ outcome
        cdf[k] = outcome[tracked, :n_regions].sum(axis=1)
    reach = np.minimum(outcome[:, :n_regions], 1.0)
    arrived = reach.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(arrived > 0.0, decisions - arrived_sum / arrived, np.nan)
    return ReachForecast(reach=reach, lost=np.minimum(outcome[:, n_regions], 1.0),
                         mean_arrival_decisions=mean, tracked_states=tracked, arrival_cdf=cdf,
                         decisions=int(decisions), decision_period_s=mdp.decision_period_s,
                         region_names=tuple(mdp.lattice.region_names))


def release_candidates(lattice: Lattice, geometry: Geometry) -> np.ndarray:
    """States (indices) over open water: their column is wet and not under the ice."""
    x, y, _ = lattice.state_positions()
    j, i = geometry.column_of(x, y)
    return np.flatnonzero(geometry.wet[j, i] & ~geometry.ice[j, i])


def rank_candidates(forecast: ReachForecast, candidates: np.ndarray) -> np.ndarray:
    """``candidates`` best first: highest reach probability, then shortest mean arrival."""
    mean = np.nan_to_num(forecast.mean_arrival_decisions[candidates], nan=np.inf)
    return candidates[np.lexsort((mean, -forecast.reach_any[candidates]))]
