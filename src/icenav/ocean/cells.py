"""Compiled per-point helpers for fields on cell centres (local m), shared by the point queries
of the geometry (ceiling, floor) and the grid (metric factors) inside numba kernels."""

from __future__ import annotations

from numba import njit


@njit(cache=True, error_model="numpy")
def search_right(nodes, q):
    """``np.searchsorted(nodes, q, side="right")`` for increasing ``nodes``: the number of nodes
    <= q (NaN sorts last). The first guess takes the nodes as evenly spaced, so on a uniform
    axis it costs two comparisons; a binary search over what remains finds the rest."""
    n = nodes.shape[0]
    if q != q:
        return n
    if q < nodes[0]:
        return 0
    if q >= nodes[n - 1]:
        return n
    # nodes[0] <= q < nodes[n - 1]: the answer lies in 1..n-1
    guess = min(1 + int((q - nodes[0]) / (nodes[n - 1] - nodes[0]) * (n - 1)), n - 1)
    if nodes[guess - 1] <= q:
        if q < nodes[guess]:
            return guess
        lo, hi = guess + 1, n - 1
    else:
        lo, hi = 1, guess - 1
    while lo < hi:  # the answer is the first index in lo..hi whose node exceeds q
        mid = (lo + hi) >> 1
        if nodes[mid] <= q:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, inline="always")
def locate_point(centres, value):
    """(index, fraction, inside) of ``value`` among increasing ``centres``: the index of the
    centre below it (0..n−2), the fraction from there to the next (clipped to 0..1), and
    whether it lies within the outer centres."""
    n = centres.shape[0]
    index = min(max(search_right(centres, value) - 1, 0), n - 2)
    fraction = (value - centres[index]) / (centres[index + 1] - centres[index])
    inside = centres[0] <= value <= centres[n - 1]
    return index, min(max(fraction, 0.0), 1.0), inside


@njit(cache=True, inline="always")
def bilinear(field, i, j, fx, fy):
    """``field`` (ny, nx) interpolated between centres (j, i) and (j + 1, i + 1)."""
    return (field[j, i] * (1 - fx) * (1 - fy) + field[j, i + 1] * fx * (1 - fy)
            + field[j + 1, i] * (1 - fx) * fy + field[j + 1, i + 1] * fx * fy)
