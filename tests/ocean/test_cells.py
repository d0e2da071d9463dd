"""The compiled per-point helpers for fields on cell centres (``ocean.cells``)."""

from __future__ import annotations

import numpy as np
import pytest

from icenav.ocean.cells import search_right


@pytest.mark.parametrize("nodes", [
    np.arange(40) * 1000.0 + 500.0,                        # uniform: the first guess is right
    -np.cumsum(np.geomspace(10.0, 400.0, 37))[::-1],       # stretched levels
    np.array([0.0, 1.0, 1.5, 1000.0, 1000.5, 2000.0]),     # very uneven
    np.array([3.0, 7.0]),
    np.array([5.0]),
])
def test_search_right_is_numpys_searchsorted_right(nodes):
    """Every query, on the nodes, between them, outside them and NaN, gives numpy's index."""
    rng = np.random.default_rng(0)
    span = nodes[-1] - nodes[0] + 1.0
    queries = np.concatenate([nodes, np.nextafter(nodes, -np.inf), np.nextafter(nodes, np.inf),
                              rng.uniform(nodes[0] - 0.2 * span, nodes[-1] + 0.2 * span, 2000),
                              [np.nan, -np.inf, np.inf]])
    got = np.array([search_right(nodes, q) for q in queries])
    np.testing.assert_array_equal(got, np.searchsorted(nodes, queries, side="right"))
