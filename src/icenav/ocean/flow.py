"""Time-varying velocity of a cavity, interpolated on its Arakawa C-grid.

Each component is interpolated on its own staggered grid (``docs/data-model.md``), linearly in
each of x, y, z and linearly in time between snapshots:

- U at (XG, YC, Z), plus the east face of the last column (``grid.x_east``), where U = 0;
- V at (XC, YG, Z), plus the north face of the last row (``grid.y_north``), where V = 0;
- W at (XC, YC, Zl), plus the sea-bed face ``Zp1[-1]``, where W = 0; W is positive upward.

Wall treatment (no flow through a closed face, no artificial shear toward ice or bed):

- A closed face carries no flow: U counts only where ``hFacW > 0``, V only where ``hFacS > 0``;
  W counts only on a face between two wet cells (``hFacC > 0`` above and below), so W = 0 at the
  ice base, the sea bed, the sea surface (top face of the first level) and in solid ground.
- Horizontally the interpolation is linear across faces, a closed face contributing 0: the
  normal velocity falls linearly to 0 approaching a wall.
- Vertically U and V are free-slip: in each face column that brackets a point, when one of the
  two bracketing levels is closed the value of the open one is used, so a point between the
  uppermost open level and the ice base (or between the lowest and the bed) takes that level's
  value, with no artificial shear toward the ice or the bed; both levels closed gives 0 (the face
  is a wall at that depth). W is linear between faces, closed faces contributing 0.
- Outside the grid (horizontally and vertically) positions are clamped to each component's
  outermost nodes; consumers decide navigability themselves (``Geometry.navigable``).

Time: snapshots at ``times`` (s). A time outside the record raises :class:`FlowTimeError`,
unless the field is cyclic: then the record repeats with period = record span + one snapshot
interval (the median spacing), the last snapshot interpolating linearly to the first. A record
of one snapshot is steady (any time is allowed).

Positions are local metres (``CGrid``); on spherical grids ``velocity`` returns physical m/s and
``rates`` the projected rates (dx/dt = u · mx, dy/dt = v · my, dz/dt = w with
``grid.metric_factors(x, y)``: 1 on Cartesian grids, cos φ0 / cos φ for x on spherical ones). On
a curvilinear grid the positions are its index frame and U, V are grid-aligned (along +i, +j).

Storage: snapshots are kept in the dataset's float32/float64 and read lazily. Records that are
not dask-backed and fit ``cache_bytes`` are read whole on first use (no copy when they are numpy
already); otherwise only the snapshots a query needs are loaded, validated and kept in a cache
of snapshot slots bounded by ``cache_bytes``, evicting first the snapshots just behind those
needed (time moves forward: they are needed again last; ``_eviction_order``). Each loaded
snapshot is checked: NaN or Inf in a wet cell raises :class:`CavityDataError`. The open faces
are kept as one bit per face (``open_bits``).

The compiled kernel (numba, parallel over ranges of points) computes in float64; points with a
time each are evaluated in the order of their time brackets (``_interpolate_in_record_order``).
``point_velocity_at`` is the flow at one point for any compiled kernel (the simulator's step
included), on a ``FlowView`` of the resident snapshots (``FlowField.view``) at a time bracketed
once by ``view_time``. The per-point helpers are inlined into one call site of each range loop;
the binary search (``ocean.cells.search_right``) is called, not inlined: inlining it at its
seven sites doubled the compile time and ran no faster. ``point_velocity_at`` is itself the
point's code, with no wrapper around it: numba inlines a callee by copying its code (and its
whole scope once per block), so each level of wrapping cost 10-20 s more of a cold compile.
A real call instead of inlining halves the speed (the arrays' arguments), and so do the
helpers called from one site in a loop (the loops are not unrolled).
"""

from __future__ import annotations

from typing import NamedTuple

import dask
import numpy as np
import xarray as xr
from numba import njit, prange

from icenav.errors import CavityDataError
from icenav.ocean.cells import search_right
from icenav.ocean.grid import CGrid

#: Default byte budget of the snapshot cache (U, V and W of all cached snapshots together).
DEFAULT_CACHE_BYTES = 2 * 1024**3

#: Fewer points than this are evaluated on one thread (waking threads costs more than it saves).
PARALLEL_MIN_POINTS = 4096

#: Ranges the parallel kernel splits the points into (a few per thread balances the load).
KERNEL_CHUNKS = 64

#: Points per block of a query with a time per point, evaluated in record order (the copies
#: that order makes take 64 bytes a point).
RECORD_ORDER_BLOCK = 1 << 21

#: Most sort keys (snapshot × band of rows) of the record order of such a query.
RECORD_ORDER_KEYS = 1 << 16

#: Largest read from the dataset in one go (snapshots are read in batches of this many bytes).
READ_BATCH_BYTES = 256 * 1024**2

COMPONENTS = ("U", "V", "W")
COMPONENT_DIMS = {
    "U": ("time", "Z", "YC", "XG"),
    "V": ("time", "Z", "YG", "XC"),
    "W": ("time", "Zl", "YC", "XC"),
}


class FlowTimeError(CavityDataError):
    """A flow query at a time the (non-cyclic) velocity record does not cover."""


class FlowCacheInfo(NamedTuple):
    """Counters of the snapshot cache.

    Attributes:
        loads: snapshots read from the dataset and validated (for a whole record: validated on
            first use).
        hits: snapshot requests served from memory without a read.
        evictions: snapshots dropped to stay within the byte budget.
        resident: snapshots held now.
        capacity: snapshots the cache can hold.
        resident_bytes: bytes of U, V, W held now.
        whole_record: whether the whole record is held (in-memory data, no per-snapshot copies).
    """

    loads: int
    hits: int
    evictions: int
    resident: int
    capacity: int
    resident_bytes: int
    whole_record: bool


# ----------------------------------------------------------------------------- compiled kernel
class FlowView(NamedTuple):
    """What a compiled kernel needs to evaluate the flow (``point_velocity_at``): the snapshot
    times (s), the cyclic period (s) and flag, each snapshot's slot in the blocks (−1: not
    resident), the U, V, W blocks (slots, nz, ny, nx) flattened (C order), the open faces of
    U, V, W as per-column bit masks (``open_bits``) flattened, the face and centre positions
    (local m) and the depths (−z, m) of centres and faces.

    The kernel indexes the flat arrays with unsigned offsets it computes once per column: an
    index into a 4-D array costs three multiplications and a negative-index check per axis
    (about a third of the instructions of a point)."""

    times: np.ndarray
    period: float
    cyclic: bool
    slot_map: np.ndarray
    u_values: np.ndarray
    v_values: np.ndarray
    w_values: np.ndarray
    open_u: np.ndarray
    open_v: np.ndarray
    open_w: np.ndarray
    x_u: np.ndarray
    x_c: np.ndarray
    y_c: np.ndarray
    y_v: np.ndarray
    depth_c: np.ndarray
    depth_f: np.ndarray


@njit(cache=True, inline="always")
def _bracket(nodes, q):
    """Index i and fraction f of q between increasing ``nodes[i]`` and ``nodes[i + 1]``.

    Clamped to the outer nodes (f in [0, 1]); a single node gives (0, 0).
    """
    n = nodes.shape[0]
    if n == 1 or q <= nodes[0]:
        return 0, 0.0
    if q >= nodes[n - 1]:
        return n - 2, 1.0
    lo = search_right(nodes, q) - 1
    return lo, (q - nodes[lo]) / (nodes[lo + 1] - nodes[lo])


@njit(cache=True, inline="always")
def _bracket_from(nodes, q, hints, axis):
    """``_bracket`` of q, trying the index ``hints[axis]`` (an earlier answer) first: when q
    lies in [nodes[hint], nodes[hint + 1]) that is the answer, found without a search (the
    same index and fraction as ``_bracket``'s). ``hints`` None: no guess (compiled apart)."""
    if hints is None:
        return _bracket(nodes, q)
    hint = hints[axis]
    if hint + 1 < nodes.shape[0] and nodes[hint] <= q < nodes[hint + 1]:
        return hint, (q - nodes[hint]) / (nodes[hint + 1] - nodes[hint])
    return _bracket(nodes, q)


#: Bracket hints before a vehicle's first query (``point_velocity_at``): every axis's first
#: cell.
NO_HINTS = (0, 0, 0, 0, 0, 0)


def open_bits(open_: np.ndarray) -> np.ndarray:
    """The open faces (nz, ny, nx) bool as per-column bit masks (ny, nx, ⌈nz/64⌉) uint64: level
    k of column (j, i) is bit k % 64 of word k // 64 (``_is_open``, on the masks flattened). A
    column's levels share one or two cache lines, where the boolean array spreads them over
    nz."""
    nz, ny, nx = open_.shape
    bits = np.zeros((ny, nx, (nz + 63) // 64), dtype=np.uint64)
    for k in range(nz):
        bits[:, :, k // 64] |= open_[k].astype(np.uint64) << np.uint64(k % 64)
    return bits


def _read_only(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (no copy)."""
    view = a.view()
    view.flags.writeable = False
    return view


#: Unsigned offsets index the flat arrays without numba's negative-index check.
_OFFSET = np.uint64


@njit(cache=True, inline="always")
def _is_open(bits, words, column, k):
    """Whether level k of column j·nx + i is open in the flattened masks of ``open_bits``
    (``words`` = ⌈nz/64⌉ per column)."""
    return (bits[_OFFSET(column * words + (k >> 6))] >> _OFFSET(k & 63)) & _OFFSET(1) != 0


@njit(cache=True, inline="always")
def _free_slip_column(values, open_, words, plane, oa, ob, ft, k0, k1, fz, column):
    """U or V of face column j·nx + i (``plane`` = ny·nx) between levels k0, k1,
    time-interpolated between the snapshots at flat offsets ``oa`` and ``ob``; free slip."""
    open0 = _is_open(open_, words, column, k0)
    open1 = _is_open(open_, words, column, k1)
    at0 = k0 * plane + column
    at1 = k1 * plane + column
    if open0 and open1:
        va = (1.0 - fz) * values[_OFFSET(oa + at0)] + fz * values[_OFFSET(oa + at1)]
        vb = (1.0 - fz) * values[_OFFSET(ob + at0)] + fz * values[_OFFSET(ob + at1)]
    elif open0:
        va = 1.0 * values[_OFFSET(oa + at0)]
        vb = 1.0 * values[_OFFSET(ob + at0)]
    elif open1:
        va = 1.0 * values[_OFFSET(oa + at1)]
        vb = 1.0 * values[_OFFSET(ob + at1)]
    else:
        return 0.0
    return (1.0 - ft) * va + ft * vb


@njit(cache=True, inline="always")
def _w_column(values, open_, words, plane, nz, oa, ob, ft, k0, k1, fz, column):
    """W of column j·nx + i between faces k0, k1 (k = nz is the sea bed, closed),
    time-interpolated between the snapshots at flat offsets ``oa`` and ``ob``. Branch-free:
    both faces' values are loaded and a closed face's replaced by 0 (a select, so NaN or junk
    in closed cells never enters)."""
    k1c = min(k1, nz - 1)
    open0 = _is_open(open_, words, column, k0)
    open1 = (k1 < nz) & _is_open(open_, words, column, k1c)
    at0 = k0 * plane + column
    at1 = k1c * plane + column
    a0 = values[_OFFSET(oa + at0)]
    a1 = values[_OFFSET(oa + at1)]
    b0 = values[_OFFSET(ob + at0)]
    b1 = values[_OFFSET(ob + at1)]
    a0 = a0 if open0 else 0.0
    b0 = b0 if open0 else 0.0
    a1 = a1 if open1 else 0.0
    b1 = b1 if open1 else 0.0
    return (1.0 - ft) * ((1.0 - fz) * a0 + fz * a1) + ft * ((1.0 - fz) * b0 + fz * b1)


@njit(cache=True, inline="always")
def point_velocity_at(view, x, y, z, when, hints):
    """(u, v, w, hints): physical m/s at one point (local m) of a ``FlowView`` at a time
    bracketed by ``view_time`` (slot a, slot b, weight of b), and the point's cell indices, the
    ``hints`` of the next query (a vehicle's next stage is mostly in the same cell: it is found
    without a search; ``_bracket_from``). ``hints`` None: no guess (compiled apart)."""
    sa, sb, ft = when
    u_values, v_values, w_values = view.u_values, view.v_values, view.w_values
    open_u, open_v, open_w = view.open_u, view.open_v, view.open_w
    x_u, x_c, y_c, y_v = view.x_u, view.x_c, view.y_c, view.y_v
    depth_c, depth_f = view.depth_c, view.depth_f
    nz, ny, nx = depth_c.shape[0], y_c.shape[0], x_c.shape[0]
    plane = ny * nx
    words = (nz + 63) >> 6
    oa = sa * (nz * plane)
    ob = sb * (nz * plane)
    ig, fg = _bracket_from(x_u, x, hints, 0)
    ic, fc = _bracket_from(x_c, x, hints, 1)
    jc, gc = _bracket_from(y_c, y, hints, 2)
    jg, gg = _bracket_from(y_v, y, hints, 3)
    kc, hc = _bracket_from(depth_c, -z, hints, 4)
    kf, hf = _bracket_from(depth_f, -z, hints, 5)
    ig1 = ig + 1
    ic1 = min(ic + 1, nx - 1)
    jc1 = min(jc + 1, ny - 1)
    jg1 = jg + 1
    kc1 = min(kc + 1, nz - 1)
    kf1 = kf + 1

    # U on (x_u, y_c, z_c); the face at index nx (east edge) is closed.
    u00 = _free_slip_column(u_values, open_u, words, plane, oa, ob, ft, kc, kc1, hc,
                            jc * nx + ig)
    u01 = _free_slip_column(u_values, open_u, words, plane, oa, ob, ft, kc, kc1, hc,
                            jc1 * nx + ig)
    u10 = 0.0
    u11 = 0.0
    if ig1 < nx:
        u10 = _free_slip_column(u_values, open_u, words, plane, oa, ob, ft, kc, kc1, hc,
                                jc * nx + ig1)
        u11 = _free_slip_column(u_values, open_u, words, plane, oa, ob, ft, kc, kc1, hc,
                                jc1 * nx + ig1)
    u = (1.0 - gc) * ((1.0 - fg) * u00 + fg * u10) + gc * ((1.0 - fg) * u01 + fg * u11)

    # V on (x_c, y_v, z_c); the face at index ny (north edge) is closed.
    v00 = _free_slip_column(v_values, open_v, words, plane, oa, ob, ft, kc, kc1, hc,
                            jg * nx + ic)
    v10 = _free_slip_column(v_values, open_v, words, plane, oa, ob, ft, kc, kc1, hc,
                            jg * nx + ic1)
    v01 = 0.0
    v11 = 0.0
    if jg1 < ny:
        v01 = _free_slip_column(v_values, open_v, words, plane, oa, ob, ft, kc, kc1, hc,
                                jg1 * nx + ic)
        v11 = _free_slip_column(v_values, open_v, words, plane, oa, ob, ft, kc, kc1, hc,
                                jg1 * nx + ic1)
    v = (1.0 - gg) * ((1.0 - fc) * v00 + fc * v10) + gg * ((1.0 - fc) * v01 + fc * v11)

    # W on (x_c, y_c, z_f); the face at index nz (sea bed) is closed.
    w00 = _w_column(w_values, open_w, words, plane, nz, oa, ob, ft, kf, kf1, hf, jc * nx + ic)
    w10 = _w_column(w_values, open_w, words, plane, nz, oa, ob, ft, kf, kf1, hf, jc * nx + ic1)
    w01 = _w_column(w_values, open_w, words, plane, nz, oa, ob, ft, kf, kf1, hf, jc1 * nx + ic)
    w11 = _w_column(w_values, open_w, words, plane, nz, oa, ob, ft, kf, kf1, hf,
                    jc1 * nx + ic1)
    w = (1.0 - gc) * ((1.0 - fc) * w00 + fc * w10) + gc * ((1.0 - fc) * w01 + fc * w11)
    return u, v, w, (ig, ic, jc, jg, kc, kf)


@njit(cache=True, inline="always")
def time_bracket(times, period, cyclic, t):
    """Snapshot pair (i0, i1) and weight of i1 at time ``t`` (s) inside the record (or any
    time when ``cyclic``, the record repeating every ``period`` s; one snapshot: steady)."""
    nt = times.shape[0]
    if nt == 1:
        return 0, 0, 0.0
    tau = t
    if cyclic:
        offset = t - times[0]
        if not 0.0 <= offset < period:  # the float modulo only where it changes the offset
            offset = offset % period
        tau = times[0] + offset
    i0 = min(max(search_right(times, tau) - 1, 0), nt - 1)
    after = i0 + 1
    t_next = times[after] if after < nt else times[0] + period
    weight = (tau - times[i0]) / (t_next - times[i0])
    i1 = after if after < nt else 0
    if weight >= 1.0:
        i0 = i1
        weight = 0.0
    if weight == 0.0:
        i1 = i0
    return i0, i1, weight


@njit(cache=True, error_model="numpy")
def _time_brackets_of(times, period, cyclic, t):
    """``time_bracket`` of every time of ``t`` (1-D)."""
    n = t.shape[0]
    i0 = np.empty(n, dtype=np.int64)
    i1 = np.empty(n, dtype=np.int64)
    weight = np.empty(n)
    for p in range(n):
        i0[p], i1[p], weight[p] = time_bracket(times, period, cyclic, t[p])
    return i0, i1, weight


@njit(cache=True, inline="always")
def view_time(view, t):
    """(slot a, slot b, weight of b) of a ``FlowView`` at time ``t`` (s), for
    ``point_velocity_at``: one bracket serves every point at that time."""
    i0, i1, ft = time_bracket(view.times, view.period, view.cyclic, t)
    return view.slot_map[i0], view.slot_map[i1], ft


@njit(cache=True, error_model="numpy")
def _interpolate_range(lo, hi, view, x, y, z, t, out):
    """Points lo..hi-1 into ``out``; see ``_interpolate_parallel``."""
    shared = t.shape[0] == 1  # one time for all points: its bracket found once
    i0, i1, ft = time_bracket(view.times, view.period, view.cyclic, t[0])
    for p in range(lo, hi):  # no hints: the points of a query need not lie near each other
        if not shared:
            i0, i1, ft = time_bracket(view.times, view.period, view.cyclic, t[p])
        out[0, p], out[1, p], out[2, p], _ = point_velocity_at(
            view, x[p], y[p], z[p], (view.slot_map[i0], view.slot_map[i1], ft), None)


@njit(parallel=True, cache=True, error_model="numpy")
def _interpolate_parallel(view, x, y, z, t):
    """u, v, w (float64, (3, N)) at N points (local m) and times ``t`` (s; length N, or 1 for
    one time shared by all points) of a ``FlowView``. The points are split in
    ``KERNEL_CHUNKS`` ranges run in parallel."""
    n = x.shape[0]
    out = np.empty((3, n))
    size = (n + KERNEL_CHUNKS - 1) // KERNEL_CHUNKS
    for chunk in prange(KERNEL_CHUNKS):
        _interpolate_range(chunk * size, min(n, (chunk + 1) * size), view, x, y, z, t, out)
    return out


@njit(cache=True, error_model="numpy")
def _interpolate_serial(view, x, y, z, t):
    """As ``_interpolate_parallel``, on one thread (for few points)."""
    out = np.empty((3, x.shape[0]))
    _interpolate_range(0, x.shape[0], view, x, y, z, t, out)
    return out


@njit(parallel=True, cache=True, error_model="numpy")
def _record_keys(view, y, t):
    """(keys, count): the sort key of each point at ``y`` (local m) and time ``t`` (s), the
    first snapshot of its time bracket then its band of rows of cell centres (``count`` keys,
    ``RECORD_ORDER_KEYS`` at most), found in parallel."""
    n = t.shape[0]
    nt, ny = view.times.shape[0], view.y_c.shape[0]
    bands = max(1, min(ny, RECORD_ORDER_KEYS // nt))
    y0, y1 = view.y_c[0], view.y_c[ny - 1]
    per_metre = bands / (y1 - y0) if y1 > y0 else 0.0
    keys = np.empty(n, dtype=np.int64)
    for p in prange(n):
        band = min(max(int((y[p] - y0) * per_metre), 0), bands - 1)
        keys[p] = time_bracket(view.times, view.period, view.cyclic, t[p])[0] * bands + band
    return keys, nt * bands


@njit(cache=True, error_model="numpy")
def _counting_order(keys, count):
    """(order, already): the indices of ``keys`` (0..count−1) in increasing key order (a
    stable counting sort), and whether they were in that order already."""
    n = keys.shape[0]
    start = np.zeros(count + 1, dtype=np.int64)
    already = True
    for p in range(n):
        start[keys[p] + 1] += 1
        already = already and (p == 0 or keys[p] >= keys[p - 1])
    for k in range(1, count + 1):
        start[k] += start[k - 1]
    order = np.empty(n, dtype=np.int64)
    for p in range(n):
        order[start[keys[p]]] = p
        start[keys[p]] += 1
    return order, already


@njit(parallel=True, cache=True, error_model="numpy")
def _gather(order, x, y, z, t):
    """(4, N) x, y, z, t taken in ``order``."""
    out = np.empty((4, order.shape[0]))
    for q in prange(order.shape[0]):
        p = order[q]
        out[0, q], out[1, q], out[2, q], out[3, q] = x[p], y[p], z[p], t[p]
    return out


@njit(parallel=True, cache=True, error_model="numpy")
def _scatter(order, values):
    """(3, N) ``values`` (3, N) put back from ``order`` to the points' own order."""
    out = np.empty_like(values)
    for q in prange(order.shape[0]):
        p = order[q]
        out[0, p], out[1, p], out[2, p] = values[0, q], values[1, q], values[2, q]
    return out


def _interpolate_in_record_order(view: FlowView, x, y, z, t) -> np.ndarray:
    """``_interpolate_parallel`` at points with a time each, taken in the order of their time
    brackets and, within one, of their rows (``_record_keys``): the points between the same
    two snapshots are evaluated together, so each snapshot pair is read from memory about once
    rather than once per point (random times over a record larger than the processor's cache:
    1.3–2.2× faster in ``benchmarks/bench_interpolation.py``), and the points of a band of
    rows together, so their cells stay in the processor's cache (1.45× more, in one process).
    The values are the same to the bit."""
    order, already = _counting_order(*_record_keys(view, y, t))
    if already:
        return _interpolate_parallel(view, x, y, z, t)
    gathered = _gather(order, x, y, z, t)
    return _scatter(order, _interpolate_parallel(view, *gathered))


# ----------------------------------------------------------------------------- the field
class FlowField:
    """Velocity of a cavity dataset at arbitrary points and times (see the module docstring).

    Attributes:
        grid: the C-grid, local metres.
        times: snapshot times (nt,), s.
        cyclic: whether the record repeats.
        t_start: first snapshot time, s (earlier times are allowed only if cyclic or steady).
        t_end: last snapshot time, s, or +inf when cyclic or steady.
        period: cyclic period, s: record span + one snapshot interval (median); inf for a
            single snapshot (steady).
        where: source named in error messages.
    """

    def __init__(self, dataset: xr.Dataset, grid: CGrid, cyclic: bool = False,
                 where: str = "cavity dataset", cache_bytes: int = DEFAULT_CACHE_BYTES):
        """Wrap the velocities of a cavity dataset (``docs/data-model.md``).

        Args:
            dataset: cavity dataset; U, V, W may be numpy- or dask-backed.
            grid: its C-grid (``CGrid.from_dataset``).
            cyclic: treat the record as periodic in time.
            where: source named in error messages (file or folder).
            cache_bytes: byte budget of the snapshot cache (U, V, W together); at least two
                snapshots are held whatever the budget.
        """
        self.grid = grid
        self.where = where
        self._variables = {name: self._checked_variable(dataset, name) for name in COMPONENTS}
        self.times = self._checked_times(dataset)
        nt = self.times.size
        self.t_start = float(self.times[0])
        self.period = float("inf") if nt == 1 else float(
            self.times[-1] - self.times[0] + np.median(np.diff(self.times)))
        self.cyclic = cyclic

        self._x_u = np.append(grid.xg, grid.x_east)
        self._x_c = np.ascontiguousarray(grid.xc)
        self._y_c = np.ascontiguousarray(grid.yc)
        self._y_v = np.append(grid.yg, grid.y_north)
        self._depth_c = np.ascontiguousarray(-grid.zc)
        self._depth_f = np.ascontiguousarray(-grid.zf)
        wet = grid.hfac_c > 0
        open_w = np.zeros_like(wet)
        open_w[1:] = wet[1:] & wet[:-1]
        self._wet_points = {"U": grid.hfac_w > 0, "V": grid.hfac_s > 0, "W": wet}
        self._open_u, self._open_v, self._open_w = (
            open_bits(faces).reshape(-1)
            for faces in (self._wet_points["U"], self._wet_points["V"], open_w))

        dtype = np.result_type(*(var.dtype for var in self._variables.values()))
        self._dtype = dtype if dtype in (np.float32, np.float64) else np.dtype(np.float64)
        snapshot_bytes = 3 * int(np.prod(grid.shape)) * self._dtype.itemsize
        self._snapshot_bytes = snapshot_bytes
        dask_backed = any(var.chunks is not None for var in self._variables.values())
        self._whole_record = not dask_backed and nt * snapshot_bytes <= cache_bytes
        self._capacity = nt if self._whole_record else min(nt, max(2, cache_bytes //
                                                                   snapshot_bytes))
        self._blocks: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._slot_of: dict[int, int] = {}
        self._free_slots = list(range(self._capacity))
        self._validated = np.zeros(nt, dtype=bool)
        self._identity_map = np.arange(nt, dtype=np.int64)
        self._loads = self._hits = self._evictions = 0
        self._optimised: dict[str, object] = {}

    @property
    def cyclic(self) -> bool:
        """Whether the record repeats; setting it updates ``t_end``."""
        return self._cyclic

    @cyclic.setter
    def cyclic(self, value: bool) -> None:
        self._cyclic = bool(value)
        steady = self.times.size == 1
        self.t_end = float("inf") if self._cyclic or steady else float(self.times[-1])

    def horizon_problem(self, horizon_s: float) -> str | None:
        """Why rollouts of ``horizon_s`` seconds do not fit in the record (a non-cyclic record
        with several snapshots, shorter than the horizon), or None when they do. The one check
        of record length against the horizon."""
        span = float(self.times[-1] - self.times[0])
        if self.cyclic or self.times.size == 1 or span >= horizon_s:
            return None
        return (f"the record spans {span / 86400.0:.4g} days ({self.times.size} snapshots), "
                "shorter than the horizon")

    # ------------------------------------------------------------------ validation
    def _checked_variable(self, dataset: xr.Dataset, name: str) -> xr.DataArray:
        dims = COMPONENT_DIMS[name]
        if name not in dataset.data_vars:
            raise CavityDataError(f"{self.where}: velocity variable {name!r} is missing")
        var = dataset[name]
        if tuple(var.dims) != dims:
            raise CavityDataError(
                f"{self.where}: {name} has dims {tuple(var.dims)}, expected {dims}")
        if tuple(var.shape[1:]) != tuple(self.grid.shape):
            raise CavityDataError(
                f"{self.where}: {name} has (z, y, x) shape {tuple(var.shape[1:])}, the grid is "
                f"{tuple(self.grid.shape)}")
        if not np.issubdtype(var.dtype, np.floating):
            raise CavityDataError(
                f"{self.where}: {name} must hold floating-point m/s, got dtype {var.dtype}")
        return var

    def _checked_times(self, dataset: xr.Dataset) -> np.ndarray:
        if "time" not in dataset.variables:
            raise CavityDataError(f"{self.where}: coordinate 'time' is missing")
        raw = np.asarray(dataset["time"].values)
        if not np.issubdtype(raw.dtype, np.number):
            raise CavityDataError(
                f"{self.where}: time must be model time in seconds (numeric), got {raw.dtype}")
        times = raw.astype(np.float64).ravel()
        if times.size < 1:
            raise CavityDataError(f"{self.where}: the velocity record holds no snapshot")
        if not np.all(np.isfinite(times)) or not np.all(np.diff(times) > 0):
            raise CavityDataError(f"{self.where}: time must be finite and strictly increasing")
        if times.size != self._variables["U"].shape[0]:
            raise CavityDataError(f"{self.where}: time has {times.size} values, U has "
                                  f"{self._variables['U'].shape[0]} snapshots")
        return times

    def _validate_snapshot(self, name: str, values: np.ndarray, index: int) -> None:
        bad = ~np.isfinite(values) & self._wet_points[name]
        if bad.any():
            k, j, i = np.unravel_index(int(np.argmax(bad)), bad.shape)
            kind = "NaN" if np.isnan(values[k, j, i]) else "Inf"
            raise CavityDataError(
                f"{self.where}: {name} holds {kind} in a wet cell at snapshot {index} "
                f"(t = {self.times[index]:.10g} s), first at (k, j, i) = ({k}, {j}, {i})")

    # ------------------------------------------------------------------ snapshot cache
    def cache_info(self) -> FlowCacheInfo:
        """Counters of the snapshot cache."""
        if self._whole_record:
            resident = 0 if self._blocks is None else self.times.size
        else:
            resident = len(self._slot_of)
        return FlowCacheInfo(self._loads, self._hits, self._evictions, resident, self._capacity,
                             resident * self._snapshot_bytes, self._whole_record)

    def _resident(self, needed: np.ndarray) -> np.ndarray:
        """Make snapshots ``needed`` (at most ``capacity``) resident; map snapshot -> slot."""
        if self._whole_record:
            if self._blocks is None:
                self._blocks = tuple(
                    np.ascontiguousarray(self._variables[name].values, dtype=self._dtype)
                    for name in COMPONENTS)
            fresh = needed[~self._validated[needed]]
            self._hits += needed.size - fresh.size
            for index in fresh:
                for name, block in zip(COMPONENTS, self._blocks, strict=True):
                    self._validate_snapshot(name, block[index], int(index))
                self._validated[index] = True
                self._loads += 1
            return self._identity_map
        if self._blocks is None:
            shape = (self._capacity, *self.grid.shape)
            self._blocks = tuple(np.empty(shape, dtype=self._dtype) for _ in COMPONENTS)
        needed_set = {int(i) for i in needed}
        missing = [i for i in sorted(needed_set) if i not in self._slot_of]
        self._hits += len(needed_set) - len(missing)
        batch = max(1, READ_BATCH_BYTES // self._snapshot_bytes)
        victims = self._eviction_order(needed_set) if missing else []
        for start in range(0, len(missing), batch):
            indices = missing[start:start + batch]
            for index, snapshot in zip(indices, self._read_snapshots(indices), strict=True):
                for name, values in zip(COMPONENTS, snapshot, strict=True):
                    self._validate_snapshot(name, values, index)
                if self._free_slots:
                    slot = self._free_slots.pop()
                else:
                    slot = self._slot_of.pop(victims.pop())
                    self._evictions += 1
                for block, values in zip(self._blocks, snapshot, strict=True):
                    block[slot] = values
                self._slot_of[index] = slot
                self._loads += 1
        slot_map = np.full(self.times.size, -1, dtype=np.int64)
        for index, slot in self._slot_of.items():
            slot_map[index] = slot
        return slot_map

    def _eviction_order(self, needed: set[int]) -> list[int]:
        """Resident snapshots not ``needed``, the next to evict last: those just behind the
        earliest needed snapshot first (time only moves forward, so they are needed again
        last), then those farthest ahead. Least-recently-used would evict the snapshots
        between vehicles spread over the record instead, which the vehicles behind them
        reach next. For a cyclic record "behind" wraps round the period."""
        nt = self.times.size
        ordered = np.sort(np.fromiter(needed, dtype=np.int64, count=len(needed)))
        earliest = int(ordered[0])
        if self.cyclic and ordered.size > 1:  # the needed snapshots start after the widest gap
            gaps = np.diff(np.append(ordered, ordered[0] + nt))
            earliest = int(ordered[(int(np.argmax(gaps)) + 1) % ordered.size])
        spare = [i for i in self._slot_of if i not in needed]
        return sorted(spare, key=lambda i: (i - earliest) % nt)

    def _lazy_record(self, name: str):
        """The dask array of component ``name`` with its graph optimised once (materialised and
        fused): slicing one snapshot out of the raw graph makes dask cull and fuse every
        snapshot's tasks again, which cost ~9x the read itself on a 720-snapshot Zarr record."""
        if name not in self._optimised:
            self._optimised[name] = dask.optimize(self._variables[name].data)[0]
        return self._optimised[name]

    def _read_snapshots(self, indices: list[int]) -> list[list[np.ndarray]]:
        """U, V, W of snapshots ``indices`` from the dataset; dask parts in one compute."""
        parts = [(name, index) for index in indices for name in COMPONENTS]
        lazy = [k for k, (name, _) in enumerate(parts)
                if self._variables[name].chunks is not None]
        arrays = [None if self._variables[name].chunks is not None
                  else np.asarray(self._variables[name].variable[index].values)
                  for name, index in parts]
        # threads, never the distributed client of a worker task: the cache is half updated
        # until this returns, so no other task of this process may run meanwhile
        computed = dask.compute(*(self._lazy_record(parts[k][0])[parts[k][1]] for k in lazy),
                                scheduler="threads")
        for k, values in zip(lazy, computed, strict=True):
            arrays[k] = np.asarray(values)
        n = len(COMPONENTS)
        return [arrays[k:k + n] for k in range(0, len(arrays), n)]

    # ------------------------------------------------------------------ time
    def _time_brackets(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Snapshot pair (i0, i1) and weight of i1 for times ``t`` (1-D, checked)."""
        self._check_times(t)
        return _time_brackets_of(self.times, self.period, self.cyclic,
                                 np.ascontiguousarray(t, dtype=np.float64))

    def _check_times(self, t: np.ndarray) -> None:
        """A ``FlowTimeError`` naming the first time ``t`` (s) that the record does not cover
        (not finite, or outside a non-cyclic record of several snapshots)."""
        nt = self.times.size
        if nt == 1:
            return
        t0, t1 = self.times[0], self.times[-1]
        bad = ~np.isfinite(t) if self.cyclic else ~((t >= t0) & (t <= t1))
        if bad.any():
            t_bad = float(t[np.argmax(bad)])
            if not np.isfinite(t_bad):
                raise FlowTimeError(f"{self.where}: flow requested at t = {t_bad} s, which is "
                                    "not a finite time")
            raise FlowTimeError(
                f"{self.where}: flow requested at t = {t_bad:.10g} s, outside the velocity "
                f"record [{t0:.10g}, {t1:.10g}] s ({nt} snapshots, every "
                f"{np.median(np.diff(self.times)):.10g} s); if the record is periodic, use "
                "cyclic=True (CLI: --cyclic)")

    # ------------------------------------------------------------------ evaluation
    def _needed(self, t_first: float, t_last: float) -> np.ndarray:
        """Indices of the snapshots that times in [t_first, t_last] (s) interpolate between
        (a contiguous run, wrapping round a cyclic record)."""
        nt = self.times.size
        first, _, _ = self._time_brackets(np.array([t_first], dtype=np.float64))
        _, last, _ = self._time_brackets(np.array([t_last], dtype=np.float64))
        if t_last - t_first >= self.period:
            return np.arange(nt)
        return (int(first[0]) + np.arange((int(last[0]) - int(first[0])) % nt + 1)) % nt

    def view(self, t_first: float, t_last: float) -> FlowView:
        """The flow for compiled kernels at any time in [t_first, t_last] (s): the snapshots
        those times need made resident (validated), with their slots. A time outside a
        non-cyclic record is a ``FlowTimeError``; more snapshots than the cache holds, a
        ValueError."""
        needed = self._needed(t_first, t_last)
        if needed.size > self._capacity:
            raise ValueError(
                f"{self.where}: times [{t_first:.10g}, {t_last:.10g}] s need {needed.size} "
                f"snapshots, more than the cache's {self._capacity}")
        return self._view_of(needed)

    def _view_of(self, needed: np.ndarray) -> FlowView:
        """The ``FlowView`` with snapshots ``needed`` (at most the capacity) resident."""
        slot_map = self._resident(needed)
        return FlowView(self.times, self.period, self.cyclic, slot_map,
                        *(block.reshape(-1) for block in self._blocks),
                        self._open_u, self._open_v, self._open_w, self._x_u, self._x_c,
                        self._y_c, self._y_v, self._depth_c, self._depth_f)

    @staticmethod
    def _run_kernel(view: FlowView, x, y, z, t) -> tuple[np.ndarray, ...]:
        # read-only views whatever the caller's flags: numba compiles a kernel once per
        # combination of writable and read-only arguments (~20 s each, cold)
        x, y, z, t = (_read_only(a) for a in (x, y, z, t))
        if x.size < PARALLEL_MIN_POINTS:
            return tuple(_interpolate_serial(view, x, y, z, t))
        if t.size == 1:
            return tuple(_interpolate_parallel(view, x, y, z, t))
        if x.size <= RECORD_ORDER_BLOCK:
            return tuple(_interpolate_in_record_order(view, x, y, z, t))
        out = np.empty((3, x.size))
        for lo in range(0, x.size, RECORD_ORDER_BLOCK):
            part = slice(lo, lo + RECORD_ORDER_BLOCK)
            out[:, part] = _interpolate_in_record_order(view, x[part], y[part], z[part],
                                                        t[part])
        return tuple(out)

    def _evaluate(self, x, y, z, t) -> tuple[np.ndarray, ...]:
        """u, v, w at flat points x, y, z and times ``t`` (length 1 or N, s)."""
        t_first, t_last = float(t.min()), float(t.max())
        needed = self._needed(t_first, t_last)
        if needed.size <= self._capacity:
            return self._run_kernel(self._view_of(needed), x, y, z, t)
        # More snapshots than the cache holds: the points in groups of at most capacity − 1
        # snapshot intervals, in record order (times reduced to the record's first period).
        tau = t
        if self.cyclic:
            tau = self.times[0] + np.mod(t - self.times[0], self.period)
        first, _, _ = self._time_brackets(tau)
        group = first // (self._capacity - 1)
        out = tuple(np.empty(x.size) for _ in COMPONENTS)
        for g in np.unique(group):
            points = np.flatnonzero(group == g)
            times = tau[points]
            values = self._run_kernel(self.view(float(times.min()), float(times.max())),
                                      x[points], y[points], z[points], times)
            for target, value in zip(out, values, strict=True):
                target[points] = value
        return out

    @staticmethod
    def _flat_points(x, y, z, t=None):
        """Broadcast shape and flat float64 copies of x, y, z (and t, when given)."""
        arrays = [np.asarray(a, dtype=np.float64) for a in (x, y, z)]
        if t is not None:
            arrays.append(np.asarray(t, dtype=np.float64))
        shape = np.broadcast_shapes(*(a.shape for a in arrays))
        return shape, [np.ascontiguousarray(np.broadcast_to(a, shape)).ravel() for a in arrays]

    def velocity(self, x, y, z, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Physical velocity (u east, v north, w up; m/s) at points (local m, z < 0 down) and
        time(s) ``t`` (s; a scalar or an array broadcasting with the points)."""
        if np.ndim(t) == 0:
            shape, (xf, yf, zf) = self._flat_points(x, y, z)
            tf = np.array([t], dtype=np.float64)
        else:
            shape, (xf, yf, zf, tf) = self._flat_points(x, y, z, t)
        self._check_times(tf)
        u, v, w = self._evaluate(xf, yf, zf, tf)
        return u.reshape(shape), v.reshape(shape), w.reshape(shape)

    def rates(self, x, y, z, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(dx/dt, dy/dt, dz/dt) in local projected m/s: ``velocity`` with u and v scaled by
        ``grid.metric_factors(x, y)`` (1 on Cartesian grids)."""
        u, v, w = self.velocity(x, y, z, t)
        return self._projected(u, v, w, x, y)

    def snapshot_velocity(self, x, y, z, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rates (as ``rates``) at snapshot ``index`` exactly, without time interpolation."""
        nt = self.times.size
        if not (isinstance(index, (int, np.integer)) and 0 <= index < nt):
            raise CavityDataError(
                f"{self.where}: snapshot index {index!r} out of range 0..{nt - 1}")
        shape, (xf, yf, zf) = self._flat_points(x, y, z)
        t = self.times[index]
        view = self.view(t, t)._replace(cyclic=False)  # its own time, exactly: weight 0
        u, v, w = self._run_kernel(view, xf, yf, zf, np.array([t]))
        return self._projected(u.reshape(shape), v.reshape(shape), w.reshape(shape), x, y)

    def _projected(self, u, v, w, x, y):
        if self.grid.spherical:
            u = u * self.grid.metric_factors(x, np.broadcast_to(y, u.shape))[0]
        elif self.grid.curvilinear is not None:
            mx, my = self.grid.metric_factors(np.broadcast_to(x, u.shape),
                                              np.broadcast_to(y, u.shape))
            u, v = u * mx, v * my
        return u, v, w


def sample_indices(n_snapshots: int, fraction: float) -> np.ndarray:
    """Evenly spaced snapshot indices: round(fraction · n) of them, at least one, starting at 0.

    Index k of m is floor(k · n / m), so fraction 0.2 of 8760 takes every fifth snapshot.
    """
    if n_snapshots < 1:
        raise ValueError(f"need at least one snapshot, got n_snapshots={n_snapshots}")
    if not 0 < fraction <= 1:
        raise ValueError(f"sample_fraction must be in (0, 1], got {fraction}")
    m = min(n_snapshots, max(1, int(round(fraction * n_snapshots))))
    return np.floor(np.arange(m) * (n_snapshots / m)).astype(np.int64)
