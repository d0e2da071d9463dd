"""Localisation: the vehicle's noisy position fixes and its Gaussian belief around them.

Fix error (estimate − truth), per axis with standard deviation σ (``LocalisationConfig``):

- ``"independent"``: every decision draws a fresh error, e_k = σ ξ_k.
- ``"correlated"``: a first-order autoregression sampled at the decisions,
  e_k = ρ_k e_{k−1} + σ √(1 − ρ_k²) ξ_k with ρ_k = exp(−Δt_k / T_c), Δt_k the time since the
  vehicle's previous fix and T_c = ``correlation_time_s``; the first fix is e_0 = σ ξ_0, so the
  error is stationary with variance σ² at every fix (an Ornstein–Uhlenbeck error).

ξ_k are standard normals from the vehicle's ``Stream.FIX_ERROR`` stream at draw k (the k-th
decision of that vehicle), so the errors do not depend on how vehicles are batched.

The belief is N(estimate, diag(σx², σy², σz²)); expectations over it use a tensor Gauss–Hermite
rule with ``quadrature_points`` nodes per axis (exact for polynomials of degree
2·q − 1 in each coordinate). An axis with σ = 0 gets a single node, so a point belief is one
point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icenav.config import LocalisationConfig
from icenav.guidance.base import Stream, VehicleStreams


@dataclass(frozen=True)
class GaussHermiteBelief:
    """Quadrature of a Gaussian belief: offsets from the estimate and their weights.

    Attributes:
        offsets: (m, 3) offsets (dx, dy, dz) of the m belief points from the estimate, m.
        weights: (m,) probability weights, summing to 1.
        points_per_axis: (3,) nodes along x, y, z (1 on an axis with σ = 0).
    """

    offsets: np.ndarray
    weights: np.ndarray
    points_per_axis: tuple[int, int, int]

    @classmethod
    def from_config(cls, localisation: LocalisationConfig) -> GaussHermiteBelief:
        sigmas = (localisation.sigma_x_m, localisation.sigma_y_m, localisation.sigma_z_m)
        nodes, weights = [], []
        for sigma in sigmas:
            q = localisation.quadrature_points if sigma > 0 else 1
            xi, wi = np.polynomial.hermite.hermgauss(q)
            # ∫ e^{-ξ²} f(ξ) dξ / √π = E f(√2 ξ) for ξ ~ N(0, 1/2): points at √2 σ ξ_i.
            nodes.append(np.sqrt(2.0) * sigma * xi)
            weights.append(wi / np.sqrt(np.pi))
        grids = np.meshgrid(*nodes, indexing="ij")
        offsets = np.stack([g.ravel() for g in grids], axis=1)
        w = np.einsum("i,j,k->ijk", *weights).ravel()
        return cls(offsets=offsets, weights=w / w.sum(),
                   points_per_axis=tuple(int(n.size) for n in nodes))

    @property
    def size(self) -> int:
        """Number of belief points m."""
        return int(self.weights.size)

    def points(self, x, y, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Belief points (n, m) around estimates x, y, z (n,)."""
        return (np.asarray(x)[:, None] + self.offsets[None, :, 0],
                np.asarray(y)[:, None] + self.offsets[None, :, 1],
                np.asarray(z)[:, None] + self.offsets[None, :, 2])


class FixErrors:
    """Fix errors of a batch of vehicles under one noise model (see the module docstring)."""

    def __init__(self, localisation: LocalisationConfig):
        self.localisation = localisation
        self.sigma = np.array([localisation.sigma_x_m, localisation.sigma_y_m,
                               localisation.sigma_z_m])

    def reset(self, streams: VehicleStreams) -> None:
        """Start a batch: no fix taken yet."""
        self._streams = streams
        n = streams.n
        self._draws = np.zeros(n, dtype=np.int64)
        self._error = np.zeros((n, 3))
        self._last_time = np.full(n, np.nan)

    def next(self, index: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Errors (len(index), 3) of the next fix of vehicles ``index`` at times t (s), m."""
        index = np.asarray(index, dtype=np.int64)
        errors = np.empty((index.size, 3))
        draws = self._draws[index]
        # All vehicles of a batch decide together, so they share the draw counter; group anyway.
        for step in np.unique(draws):
            rows = draws == step
            sub = index[rows]
            xi = self._streams.subset(sub).normal(Stream.FIX_ERROR, int(step), 3)
            fresh = xi * self.sigma
            if self.localisation.noise_model == "correlated" and step > 0:
                dt = np.asarray(t, dtype=np.float64)[rows] - self._last_time[sub]
                rho = np.exp(-dt / self.localisation.correlation_time_s)[:, None]
                fresh = rho * self._error[sub] + np.sqrt(1.0 - rho**2) * fresh
            errors[rows] = fresh
        self._error[index] = errors
        self._last_time[index] = t
        self._draws[index] += 1
        return errors
