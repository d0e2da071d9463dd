"""The vehicle's Gaussian belief about its position, around its estimate.

The belief is N(estimate, diag(σx², σy², σz²)); expectations over it use a tensor Gauss–Hermite
rule with ``quadrature_points`` nodes per axis (exact for polynomials of degree
2·q − 1 in each coordinate). An axis with σ = 0 gets a single node, so a point belief is one
point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icenav.config import LocalisationConfig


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
