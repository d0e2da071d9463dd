"""A particle filter on the cavity flow model: a vehicle's belief about its own position.

The vehicle never knows where it is; it knows the planning model's flow statistics (the
"cavity flow model": each lattice state's empirical distribution of (u, v), ``FlowStatistics``)
and what its sensors tell it. Between decisions each particle moves as the MDP's transition
model moves a vehicle (paper eqs. 2–3): from the lattice state nearest the particle a flow
sample k is drawn with its probability, and

    x' = x + u_k δ + σ_p ξx,   y' = y + v_k δ + σ_p ξy,   z' = the commanded depth

(σ_p: ``process_sigma_m``, a random walk for what the samples leave out; ξ standard normals).
At a decision the particle weights are multiplied by the likelihood of every reading present
(``Readings``; NaN means "none this time"):

- a horizontal position fix (x̂, ŷ) with standard deviation σ_f per axis: N(x̂ − x; 0, σ_f²)·
  N(ŷ − y; 0, σ_f²);
- acoustic ranges r_j to sources at (x_j, y_j) with standard deviation σ_j: N(r_j − ‖(x, y) −
  (x_j, y_j)‖; 0, σ_j²), each source on its own (a dropped-out source is NaN);
- a pressure depth ẑ with σ_z: N(ẑ − z; 0, σ_z²);
- a contact with the ice base (+1) or the sea bed (−1) at the pressure depth: the particle's
  column must have its ceiling (floor) there, N(ẑ − ceiling(x, y); 0, σ_c²) with σ_c =
  ``contact_sigma_m`` (how well the model knows its draft and bed);

and a particle outside navigable water weighs nothing (the vehicle is under way). An exact
reading (σ = 0) puts all of a vehicle's particles on it, so with exact sensors the estimate is
the truth. When the effective sample size 1/Σw² falls below ``resample_fraction`` of the
particles, they are resampled systematically. When the readings contradict the whole belief
(no particle in navigable water, or even the best one further than ``GATE_SIGMAS`` standard
deviations per reading from them) the filter restarts from its initial spread around the newest
fix, or keeps its particles with equal weights when there is none; ``restarts`` counts these
events.

Everything is vectorised over vehicles × particles; random numbers come from each vehicle's
own counter-based stream (``Stream.PARTICLES``), so a vehicle's belief does not depend on the
batch it flies in.
"""

from __future__ import annotations

import numpy as np

from icenav.guidance.base import Readings
from icenav.ocean.geometry import Geometry
from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import StateLocator
from icenav.streams import Stream, VehicleStreams

#: A vehicle is lost to its filter when even its best particle misses its readings by more
#: than this many standard deviations each (on average): the filter then restarts.
GATE_SIGMAS = 5.0


class ParticleFilter:
    """Particles (n vehicles × m) propagated with the flow model, weighed by readings.

    Attributes:
        statistics: the planning flow statistics the particles move with.
        geometry: the planning model's navigable water (and its ceilings and floors).
        decision_period_s: δ between decisions, s.
        n_particles: m, particles per vehicle.
        process_sigma_m: σ_p of the random walk added at each step, m.
        contact_sigma_m: σ_c of a contact's match with the model's ceiling or floor, m.
        sources_xy: (k, 2) positions of the acoustic sources, local m.
        resample_fraction: resample when the effective sample size falls below this × m.
        x, y, z: (n, m) particle positions after ``reset``.
        weights: (n, m) normalised particle weights.
        restarts: decisions at which a vehicle's readings contradicted all its particles.
    """

    def __init__(self, statistics: FlowStatistics, geometry: Geometry, decision_period_s: float,
                 n_particles: int = 500, *, process_sigma_m: float = 50.0,
                 contact_sigma_m: float = 10.0, sources_xy: np.ndarray | None = None,
                 resample_fraction: float = 0.5):
        if n_particles < 1:
            raise ValueError(f"n_particles must be at least 1, got {n_particles}")
        self.statistics = statistics
        self.geometry = geometry
        self.decision_period_s = float(decision_period_s)
        self.n_particles = int(n_particles)
        self.process_sigma_m = float(process_sigma_m)
        self.contact_sigma_m = float(contact_sigma_m)
        self.sources_xy = np.zeros((0, 2)) if sources_xy is None else np.asarray(
            sources_xy, dtype=np.float64).reshape(-1, 2)
        self.resample_fraction = float(resample_fraction)
        self._states = StateLocator(statistics.state_x, statistics.state_y, statistics.state_z)
        self._sample_cdf = np.cumsum(statistics.sample_weight)

    # ---------------------------------------------------------------- set-up
    def reset(self, streams: VehicleStreams, x0: np.ndarray, y0: np.ndarray, z0: np.ndarray,
              sigma_xyz: tuple[float, float, float]) -> None:
        """Start each vehicle's particles as N((x0, y0, z0), diag(σ²)) (m)."""
        self._streams = streams
        self._decision = 0
        self._initial_sigma = np.asarray(sigma_xyz, dtype=np.float64)
        n, m = streams.n, self.n_particles
        xi = streams.normal(Stream.PARTICLES, 0, 3 * m).reshape(n, 3, m)
        centre = np.stack([np.asarray(a, dtype=np.float64) for a in (x0, y0, z0)], axis=1)
        self.x, self.y, self.z = (centre[:, i, None] + self._initial_sigma[i] * xi[:, i]
                                  for i in range(3))
        self.weights = np.full((n, m), 1.0 / m)
        self.restarts = 0

    @property
    def decision(self) -> int:
        """Decision periods the particles have been moved through since ``reset``."""
        return self._decision

    # ---------------------------------------------------------------- steps
    # Draw k of decision d is step 4d + k of the vehicle's stream, whatever else happened in
    # its batch: 0 the start or the flow samples, 1 the walk, 2 a restart, 3 the resampling.
    def predict(self, commanded_z: np.ndarray, active: np.ndarray | None = None) -> None:
        """Move the particles through one decision period at their vehicle's commanded depth
        (n,) m (see the module docstring), for the vehicles ``active`` (n,) bool (default all;
        the others, no longer under way, keep theirs)."""
        self._decision += 1
        n, m = self.x.shape
        rows = np.arange(n) if active is None else np.flatnonzero(active)
        if rows.size == 0:
            return
        streams = self._streams if rows.size == n else self._streams.subset(rows)
        step = 4 * self._decision
        self.x[rows], self.y[rows] = self.flow_step(
            self.x[rows], self.y[rows], self.z[rows],
            streams.uniform(Stream.PARTICLES, step, m),
            streams.normal(Stream.PARTICLES, step + 1, 2 * m))
        self.z[rows] = np.asarray(commanded_z, dtype=np.float64)[rows, None]

    def flow_step(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, pick: np.ndarray,
                  normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x', y') (n, m) of points (x, y, z) (n, m), m, one decision period later: each
        takes the flow sample that ``pick`` (n, m) uniforms in [0, 1) select from its nearest
        state's distribution, and the random walk of ``normals`` (n, 2m) standard normals."""
        n, m = x.shape
        state = self._states.query(x, y, z)[0]
        sample = np.minimum(np.searchsorted(self._sample_cdf, pick), self._sample_cdf.size - 1)
        u = self.statistics.u[state.reshape(n, m), sample].astype(np.float64)
        v = self.statistics.v[state.reshape(n, m), sample].astype(np.float64)
        xi = normals.reshape(n, 2, m)
        return (x + u * self.decision_period_s + self.process_sigma_m * xi[:, 0],
                y + v * self.decision_period_s + self.process_sigma_m * xi[:, 1])

    def update(self, readings: Readings, active: np.ndarray | None = None) -> None:
        """Weigh the particles by ``readings`` (see the module docstring) and resample where
        the effective sample size is low, for the vehicles ``active`` (n,) bool (default all;
        the others, no longer under way, keep their belief). An exact reading (σ = 0) puts
        every particle of its vehicle on it."""
        n = self.x.shape[0]
        rows = np.arange(n) if active is None else np.flatnonzero(active)
        if rows.size == 0:
            return
        whole = rows.size == n
        streams = self._streams if whole else self._streams.subset(rows)
        mine = readings if whole else readings.subset(rows)
        x, y, z, w = (a[rows] for a in (self.x, self.y, self.z, self.weights))
        step = 4 * self._decision
        x, y, z, w, lost = self._weigh(x, y, z, w, mine, streams, step + 2)
        x, y, z, w = self._resample(x, y, z, w,
                                    streams.uniform(Stream.PARTICLES, step + 3, 1)[:, 0])
        self.x[rows], self.y[rows], self.z[rows], self.weights[rows] = x, y, z, w
        self.restarts += lost

    def _weigh(self, x, y, z, w, readings: Readings, streams: VehicleStreams, restart_step: int):
        """(x, y, z, weights, vehicles restarted) after weighing by ``readings``; a restart
        around a fix takes its normals from draw ``restart_step`` of the vehicle's stream."""
        for values, sigma, coordinate in ((readings.fix_x, readings.fix_sigma_m, x),
                                          (readings.fix_y, readings.fix_sigma_m, y),
                                          (readings.depth_z, readings.depth_sigma_m, z)):
            exact = np.isfinite(values) & (sigma == 0)
            coordinate[exact] = values[exact, None]
        m = x.shape[1]
        log_like, count = self.log_likelihood(x, y, z, readings)
        log_like = np.where(self.geometry.navigable(x, y, z), log_like, -np.inf)
        best = log_like.max(axis=1)
        lost = ~np.isfinite(best) | (best < -0.5 * GATE_SIGMAS**2 * np.maximum(count, 1.0))
        if lost.any():  # around the fix again where there is one; equal weights
            fixed = np.flatnonzero(lost & np.isfinite(readings.fix_x)
                                   & np.isfinite(readings.fix_y))
            if fixed.size:
                xi = streams.subset(fixed).normal(Stream.PARTICLES, restart_step,
                                                  2 * m).reshape(fixed.size, 2, m)
                x[fixed] = readings.fix_x[fixed, None] + self._initial_sigma[0] * xi[:, 0]
                y[fixed] = readings.fix_y[fixed, None] + self._initial_sigma[1] * xi[:, 1]
            w[lost] = 1.0 / m
            log_like[lost] = 0.0
        log_w = np.log(np.maximum(w, 1e-300)) + log_like
        log_w -= log_w.max(axis=1, keepdims=True)
        w = np.exp(log_w)
        return x, y, z, w / w.sum(axis=1, keepdims=True), int(lost.sum())

    def log_likelihood(self, x: np.ndarray, y: np.ndarray, z: np.ndarray, readings: Readings
                       ) -> tuple[np.ndarray, np.ndarray]:
        """(log-likelihood (n, m) of each row's ``readings`` at the points (x, y, z) (n, m),
        m, up to a constant per row; (n,) readings present per row), from every reading in
        the module docstring (not navigability)."""
        n = x.shape[0]
        log_like = np.zeros_like(x)
        count = np.zeros(n)  # readings per vehicle, for the gate
        terms = [(readings.fix_x[:, None] - x, readings.fix_sigma_m[:, None]),
                 (readings.fix_y[:, None] - y, readings.fix_sigma_m[:, None]),
                 (readings.depth_z[:, None] - z, readings.depth_sigma_m[:, None])]
        for j, (sx, sy) in enumerate(self.sources_xy):
            terms.append((readings.ranges_m[:, j, None] - np.hypot(x - sx, y - sy),
                          readings.range_sigma_m[:, j, None]))
        touching = readings.contact != 0
        if touching.any():
            _, ceiling, floor = self.geometry.bounds_at(x, y)
            surface = np.where(readings.contact[:, None] > 0, ceiling, floor)
            terms.append((np.where(touching[:, None], readings.depth_z[:, None] - surface,
                                   np.nan), np.full((n, 1), self.contact_sigma_m)))
        for residual, sigma in terms:
            term, present = _gaussian(residual, sigma)
            log_like += term
            count += present
        return log_like, count

    def _resample(self, x, y, z, w, offset: np.ndarray):
        """Systematic resampling (offsets (n,) in (0, 1)) of the vehicles whose effective
        sample size is low; returns (x, y, z, weights)."""
        m = self.n_particles
        effective = 1.0 / np.sum(w**2, axis=1)
        low = np.flatnonzero(effective < self.resample_fraction * m)
        if low.size == 0:
            return x, y, z, w
        pick = systematic_indices(w[low], (offset[low, None] + np.arange(m)[None, :]) / m)
        rows = low[:, None]
        x[low], y[low], z[low] = (a[rows, pick] for a in (x, y, z))
        w[low] = 1.0 / m
        return x, y, z, w

    # ---------------------------------------------------------------- the belief
    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean (n, 3), covariance (n, 3, 3)) of each vehicle's belief, m and m²."""
        mean = self.mean()
        d = np.stack([self.x, self.y, self.z], axis=2) - mean[:, None, :]
        return mean, np.einsum("nm,nmi,nmj->nij", self.weights, d, d)

    def mean(self) -> np.ndarray:
        """(n, 3) mean of each vehicle's belief, m (``estimate`` without the covariance)."""
        return np.einsum("nm,nmi->ni", self.weights, np.stack([self.x, self.y, self.z], axis=2))


def systematic_indices(weights: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(n, k) indices of the particles that the points (n, k) in [0, 1) select from each row of
    ``weights`` (n, m) by their cumulative weights (systematic resampling): one search for all
    rows, each shifted by its row number."""
    n, m = weights.shape
    shift = np.arange(n, dtype=np.float64)[:, None]
    cdf = np.cumsum(weights, axis=1)
    cdf[:, -1] = 1.0
    found = np.searchsorted((cdf + shift).ravel(), (points + shift).ravel())
    return np.minimum(found.reshape(points.shape) - m * np.arange(n)[:, None], m - 1)


def _gaussian(residual: np.ndarray, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(log N(residual; 0, σ²) up to a constant per vehicle, (n,) whether each vehicle has the
    reading): 0 where there is none (NaN residual or σ) or the reading is exact (σ = 0, applied
    by pinning in ``update``)."""
    sigma = np.broadcast_to(sigma, residual.shape)
    present = np.isfinite(residual) & np.isfinite(sigma) & (sigma > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.where(present, -0.5 * (residual / sigma) ** 2, 0.0),
                present.any(axis=1))
