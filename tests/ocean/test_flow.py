"""FlowField: C-grid interpolation in (x, y, z, t) against known answers."""

from __future__ import annotations

import dask.array as dask_array
import numpy as np
import pytest
import xarray as xr
from scipy.interpolate import RegularGridInterpolator

from icenav.errors import CavityDataError
from icenav.ocean import flow as flow_module
from icenav.ocean.analytic import make_dataset
from icenav.ocean.flow import (
    PARALLEL_MIN_POINTS,
    FlowField,
    FlowTimeError,
    _bracket,
    _bracket_from,
    _is_open,
    open_bits,
)
from icenav.ocean.grid import CGrid

SHAPE = (6, 7, 8)
SPACING = (10.0, 100.0, 200.0)
TIMES = np.array([0.0, 100.0, 300.0, 600.0])


def linear(a0, ax, ay, az, at):
    def field(x, y, z, t):
        return a0 + ax * x + ay * y + az * z + at * t
    return field


U_LINEAR = linear(0.10, 1e-5, -2e-6, 3e-4, 1e-6)
V_LINEAR = linear(-0.05, -3e-6, 4e-6, -1e-4, 2e-6)
W_LINEAR = linear(0.002, 2e-7, 1e-7, 5e-6, -3e-9)


def flow_of(ds: xr.Dataset, **kwargs) -> FlowField:
    return FlowField(ds, CGrid.from_dataset(ds), **kwargs)


def interior_points(grid: CGrid, n: int, seed: int):
    """Random points where every component is between open nodes of an all-wet grid."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(grid.xg[1], grid.xg[-1], n)
    y = rng.uniform(grid.yg[1], grid.yg[-1], n)
    z = rng.uniform(grid.zf[-2], grid.zf[1], n)
    return x, y, z


@pytest.fixture(scope="module")
def linear_dataset() -> xr.Dataset:
    return make_dataset(shape=SHAPE, spacing=SPACING, origin=(-500.0, 2000.0), times=TIMES,
                        u=U_LINEAR, v=V_LINEAR, w=W_LINEAR)


def test_exact_on_fields_linear_in_x_y_z_t(linear_dataset):
    flow = flow_of(linear_dataset)
    x, y, z = interior_points(flow.grid, 6000, seed=1)  # enough for the parallel kernel
    t = np.random.default_rng(2).uniform(TIMES[0], TIMES[-1], x.size)
    for u, v, w in (flow.velocity(x, y, z, t), flow.rates(x, y, z, t)):
        np.testing.assert_allclose(u, U_LINEAR(x, y, z, t), rtol=1e-10)
        np.testing.assert_allclose(v, V_LINEAR(x, y, z, t), rtol=1e-10)
        np.testing.assert_allclose(w, W_LINEAR(x, y, z, t), rtol=1e-10)
    u, v, w = flow.velocity(x, y, z, 250.0)  # one time for all points
    np.testing.assert_allclose(u, U_LINEAR(x, y, z, 250.0), rtol=1e-10)
    np.testing.assert_allclose(w, W_LINEAR(x, y, z, 250.0), rtol=1e-10)


def test_snapshot_velocity_is_the_snapshot_field(linear_dataset):
    flow = flow_of(linear_dataset)
    x, y, z = interior_points(flow.grid, 500, seed=3)
    for index, t in enumerate(TIMES):
        u, v, w = flow.snapshot_velocity(x, y, z, index)
        np.testing.assert_allclose(u, U_LINEAR(x, y, z, t), rtol=1e-10)
        np.testing.assert_allclose(v, V_LINEAR(x, y, z, t), rtol=1e-10)
        np.testing.assert_allclose(w, W_LINEAR(x, y, z, t), rtol=1e-10)
    with pytest.raises(CavityDataError, match="snapshot index 4"):
        flow.snapshot_velocity(x, y, z, 4)


def test_broadcasting_and_shapes(linear_dataset):
    flow = flow_of(linear_dataset)
    x = np.linspace(0.0, 800.0, 6).reshape(2, 3)
    u, v, w = flow.velocity(x, 2300.0, -25.0, np.array([[50.0], [400.0]]))
    assert u.shape == v.shape == w.shape == (2, 3)
    np.testing.assert_allclose(
        u, U_LINEAR(x, 2300.0, -25.0, np.array([[50.0], [400.0]])), rtol=1e-10)
    empty = flow.velocity(np.array([]), np.array([]), np.array([]), 10.0)
    assert all(c.shape == (0,) for c in empty)


def test_c_grid_reproduces_kinked_flow_where_a_grid_does_not():
    """u = |x|, v = -y sign(x) (non-divergent), with a U face on x = 0.

    Between faces u is linear, so the C-grid interpolation is exact everywhere, including the
    two cells beside x = 0; averaging U to cell centres first (an A-grid) loses the kink and is
    off by up to dx/2 there.
    """
    nz, ny, nx = 3, 8, 10
    dz, dy, dx = 10.0, 100.0, 100.0
    ds = make_dataset(shape=(nz, ny, nx), spacing=(dz, dy, dx), origin=(-nx / 2 * dx, 0.0),
                      times=np.array([0.0]),
                      u=lambda x, y, z, t: np.abs(x) + 0 * y,
                      v=lambda x, y, z, t: -y * np.sign(x))
    flow = flow_of(ds)
    grid = flow.grid
    assert np.any(grid.xg == 0.0)
    rng = np.random.default_rng(4)
    n = 400
    x = rng.uniform(-dx, dx, n)  # the two cells beside the face x = 0
    y = rng.uniform(grid.yc[0], grid.yc[-1], n)
    z = np.full(n, grid.zc[1])
    u, v, _ = flow.velocity(x, y, z, 0.0)
    np.testing.assert_allclose(u, np.abs(x), rtol=0, atol=1e-12)

    # v is exact between centres on one side of x = 0 (it jumps at x = 0 itself).
    xs = rng.uniform(grid.xc[0], -dx / 2, n)
    ys = rng.uniform(grid.yg[1], grid.yg[-1], n)
    _, vs, _ = flow.velocity(xs, ys, z, 0.0)
    np.testing.assert_allclose(vs, ys, rtol=1e-12)

    # A-grid reference: average U to cell centres, interpolate bilinearly between centres.
    u_faces = ds["U"].values[0, 1]
    u_east = np.concatenate([u_faces[:, 1:], np.zeros((ny, 1))], axis=1)
    u_centres = 0.5 * (u_faces + u_east)
    a_grid = RegularGridInterpolator((grid.yc, grid.xc), u_centres)
    x_in = np.clip(x, grid.xc[0], grid.xc[-1])
    u_a = a_grid(np.column_stack([y, x_in]))
    assert np.max(np.abs(u_a - np.abs(x))) > 0.4 * dx  # A-grid misses |x| near 0 by ~dx/2
    np.testing.assert_allclose(u_a[np.abs(x) < dx / 2], dx / 2, rtol=1e-12)


def test_closed_faces_carry_no_flow():
    """A solid column i = 4 (a meridional wall): U = 0 on its faces, linear to 0 approaching."""
    nz, ny, nx = 3, 6, 9
    hfac = np.ones((nz, ny, nx))
    hfac[:, :, 4] = 0.0
    hfac[:, 2, 7] = 0.0  # a solid cell: V = 0 on its south and north faces
    ds = make_dataset(shape=(nz, ny, nx), spacing=(10.0, 100.0, 100.0), times=np.array([0.0]),
                      u=lambda x, y, z, t: 1.0 + 0 * x, v=lambda x, y, z, t: 2.0 + 0 * x,
                      hfac_c=hfac)
    flow = flow_of(ds)
    grid = flow.grid
    dx = 100.0
    y = np.full(5, grid.yc[3])
    z = np.full(5, grid.zc[1])
    # U faces 4 (west of the wall) and 5 (east of it) are closed; faces 3 and 6 are open (1).
    x = np.array([grid.xg[3], grid.xg[3] + 0.25 * dx, grid.xg[4], grid.xc[4],
                  grid.xg[5] + 0.6 * dx])
    u, _, _ = flow.velocity(x, y, z, 0.0)
    np.testing.assert_allclose(u, [1.0, 0.75, 0.0, 0.0, 0.6], atol=1e-12)
    # V on the south face of cell (2, 7) and the face north of it are closed.
    xs = np.full(4, grid.xc[7])
    ys = np.array([grid.yg[1], grid.yg[1] + 40.0, grid.yg[2], grid.yc[2]])
    _, v, _ = flow.velocity(xs, ys, z[:4], 0.0)
    np.testing.assert_allclose(v, [2.0, 2.0 * 0.6, 0.0, 0.0], atol=1e-12)
    # The closed outer faces: U = 0 on the west face of column 0 and on the east edge.
    u_edge, _, _ = flow.velocity(np.array([grid.xg[0], grid.x_east, grid.x_east + 500.0]),
                                 y[:3], z[:3], 0.0)
    np.testing.assert_allclose(u_edge, 0.0, atol=1e-12)


def test_vertical_free_slip_at_ice_base_and_w_zero_on_ice_base_and_bed():
    """Ice fills levels 0-2 (ice base at zf[3]), level 3 is a partial cell, level 6 is rock."""
    nz, ny, nx = 7, 5, 6
    hfac = np.ones((nz, ny, nx))
    hfac[:3] = 0.0
    hfac[3] = 0.5
    hfac[6] = 0.0
    u_of_z = linear(0.1, 0.0, 0.0, 2e-3, 0.0)
    w_of_z = linear(1e-3, 0.0, 0.0, 0.0, 0.0)
    ds = make_dataset(shape=(nz, ny, nx), spacing=(10.0, 100.0, 100.0), times=np.array([0.0]),
                      u=u_of_z, v=u_of_z, w=w_of_z, hfac_c=hfac)
    flow = flow_of(ds)
    grid = flow.grid
    zc, zf = grid.zc, grid.zf
    z = np.array([zf[0] + 5.0, zc[1], zc[2], 0.5 * (zc[2] + zc[3]), zc[3], 0.5 * (zc[3] + zc[4]),
                  zc[5], 0.5 * (zc[5] + zc[6]), zf[-1] - 5.0])
    n = z.size
    x = np.full(n, grid.xg[3] + 30.0)
    y = np.full(n, grid.yg[2] + 30.0)
    u, v, w = flow.velocity(x, y, z, 0.0)
    # Between a closed and an open level: the open level's value (free slip), above the uppermost
    # open level and below the lowest alike; between two closed levels (inside the ice): 0.
    u3, u5 = u_of_z(0, 0, zc[3], 0), u_of_z(0, 0, zc[5], 0)
    expected = np.array([0.0, 0.0, u3, u3, u3, u_of_z(0, 0, z[5], 0), u5, u5, u5])
    np.testing.assert_allclose(u, expected, rtol=1e-12)
    np.testing.assert_allclose(v, expected, rtol=1e-12)
    # W: faces 0-3 (ice base at zf[3]) and 6-7 (top of the rock, sea bed) are closed.
    w_faces = np.array([0, 0, 0, 0, 1, 1, 0, 0]) * 1e-3
    expected_w = np.interp(-z, -zf, w_faces)
    np.testing.assert_allclose(w, expected_w, atol=1e-15)


def test_open_bits_hold_every_level_of_columns_deeper_than_one_word():
    faces = np.random.default_rng(5).random((130, 3, 4)) < 0.5  # three 64-bit words a column
    bits = open_bits(faces)
    assert bits.shape == (3, 4, 3) and bits.dtype == np.uint64
    flat = bits.reshape(-1)
    held = np.array([[[_is_open(flat, 3, j * 4 + i, k) for i in range(4)] for j in range(3)]
                     for k in range(130)])
    np.testing.assert_array_equal(held, faces)


def test_free_slip_under_ice_below_the_first_word_of_levels():
    """Ice fills levels 0-66 of 80: the ice base lies in the second word of the bit masks."""
    nz = 80
    hfac = np.ones((nz, 4, 5))
    hfac[:67] = 0.0
    u_of_z = linear(0.1, 0.0, 0.0, 2e-3, 0.0)
    ds = make_dataset(shape=(nz, 4, 5), spacing=(5.0, 100.0, 100.0), times=np.array([0.0]),
                      u=u_of_z, v=u_of_z, w=linear(1e-3, 0.0, 0.0, 0.0, 0.0), hfac_c=hfac)
    flow = flow_of(ds)
    zc, zf = flow.grid.zc, flow.grid.zf
    z = np.array([zc[60], zf[67], zc[67], zf[69]])  # in the ice, its base, below it
    u, _, w = flow.velocity(np.full(4, 230.0), np.full(4, 130.0), z, 0.0)
    u67 = u_of_z(0, 0, zc[67], 0)
    np.testing.assert_allclose(u, [0.0, u67, u67, u_of_z(0, 0, zf[69], 0)], rtol=1e-12)
    np.testing.assert_allclose(w, [0.0, 0.0, 0.5e-3, 1e-3], rtol=1e-12)  # W = 0 at the base


def test_a_bracket_from_a_hint_is_the_bracket_found_by_search():
    """Any hint, right or wrong, gives the index and fraction of the search itself, at nodes,
    between them, outside the axis and on an axis of one node."""
    rng = np.random.default_rng(9)
    for nodes in (np.cumsum(rng.uniform(0.5, 3.0, 12)), np.array([4.0])):
        queries = np.concatenate([nodes, rng.uniform(nodes[0] - 2.0, nodes[-1] + 2.0, 200)])
        for q in queries:
            for hint in range(max(1, nodes.size - 1)):
                assert _bracket_from(nodes, q, (hint,), 0) == _bracket(nodes, q)
            assert _bracket_from(nodes, q, None, 0) == _bracket(nodes, q)


@pytest.mark.parametrize("block", [None, PARALLEL_MIN_POINTS + 1])
def test_a_time_per_point_in_record_order_changes_no_bit(linear_dataset, monkeypatch, block):
    """Points with random times (evaluated in the order of their time brackets, in one block
    or several) give what the same points give in groups too small to be reordered, bit for
    bit."""
    if block is not None:
        monkeypatch.setattr(flow_module, "RECORD_ORDER_BLOCK", block)
    flow = flow_of(linear_dataset)
    n = 4 * PARALLEL_MIN_POINTS
    x, y, z = interior_points(flow.grid, n, seed=7)
    t = np.random.default_rng(8).uniform(TIMES[0], TIMES[-1], n)
    whole = flow.velocity(x, y, z, t)
    size = PARALLEL_MIN_POINTS // 2
    parts = [flow.velocity(x[k:k + size], y[k:k + size], z[k:k + size], t[k:k + size])
             for k in range(0, n, size)]
    for component, values in zip(whole, zip(*parts, strict=True), strict=True):
        np.testing.assert_array_equal(component, np.concatenate(values))


def test_time_outside_record_raises_naming_time_and_span(linear_dataset):
    flow = flow_of(linear_dataset, where="run/output.nc")
    assert (flow.t_start, flow.t_end) == (0.0, 600.0)
    x, y, z = interior_points(flow.grid, 3, seed=5)
    for t in (-1.0, 600.5, np.array([10.0, 700.0, 20.0])):
        with pytest.raises(FlowTimeError) as caught:
            flow.velocity(x, y, z, t)
        message = str(caught.value)
        assert message.startswith("run/output.nc: ")
        assert "[0, 600] s" in message and "cyclic=True" in message and "--cyclic" in message
    for cyclic in (False, True):
        flow.cyclic = cyclic
        with pytest.raises(FlowTimeError, match="t = nan s, which is not a finite time"):
            flow.velocity(x, y, z, np.nan)
    flow.cyclic = False
    with pytest.raises(FlowTimeError, match="t = 700 s"):
        flow.velocity(x, y, z, np.array([10.0, 700.0, 20.0]))
    assert issubclass(FlowTimeError, CavityDataError)
    u, _, _ = flow.velocity(x, y, z, 600.0)  # the ends of the record are inside it
    np.testing.assert_allclose(u, U_LINEAR(x, y, z, 600.0), rtol=1e-10)


def test_cyclic_record_wraps_from_last_to_first_snapshot(linear_dataset):
    flow = flow_of(linear_dataset, cyclic=True)
    # Snapshot spacings 100, 200, 300: median 200, period = 600 + 200.
    assert flow.period == 800.0 and flow.t_end == np.inf
    x, y, z = interior_points(flow.grid, 300, seed=6)
    t = np.random.default_rng(7).uniform(-2000.0, 5000.0, x.size)
    for a, b in zip(flow.velocity(x, y, z, t), flow.velocity(x, y, z, t + flow.period),
                    strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    last, first = TIMES[-1], TIMES[0]
    between = flow.velocity(x, y, z, last + 0.25 * 200.0)
    for value, component in zip(between, (U_LINEAR, V_LINEAR, W_LINEAR), strict=True):
        expected = 0.75 * component(x, y, z, last) + 0.25 * component(x, y, z, first)
        np.testing.assert_allclose(value, expected, rtol=1e-10)
    before = flow.velocity(x, y, z, first - 50.0)  # = 150 s after the last snapshot
    np.testing.assert_allclose(
        before[0], 0.25 * U_LINEAR(x, y, z, last) + 0.75 * U_LINEAR(x, y, z, first), rtol=1e-10)

    made_cyclic = flow_of(linear_dataset)
    made_cyclic.cyclic = True  # as the CLI's --cyclic does on a built cavity
    assert made_cyclic.t_end == np.inf
    np.testing.assert_array_equal(made_cyclic.velocity(x, y, z, t)[0], flow.velocity(x, y, z, t)[0])


def test_single_snapshot_is_steady():
    ds = make_dataset(shape=SHAPE, spacing=SPACING, times=np.array([50.0]), u=U_LINEAR)
    flow = flow_of(ds)
    assert flow.t_end == np.inf
    x, y, z = interior_points(flow.grid, 50, seed=8)
    for t in (-1e9, 50.0, 1e9):
        u, _, _ = flow.velocity(x, y, z, t)
        np.testing.assert_allclose(u, U_LINEAR(x, y, z, 50.0), rtol=1e-10)


def test_spherical_rates_are_velocity_times_metric_factor():
    lon0, lat0, dlon, dlat = 0.0, -80.0, 0.3, 0.1
    u_native = linear(0.05, 0.02, 0.03, 1e-4, 0.0)  # of (lon, lat, z, t)
    ds = make_dataset(shape=(4, 20, 10), spacing=(30.0, dlat, dlon), origin=(lon0, lat0),
                      times=np.array([0.0]), u=u_native, v=u_native)
    ds.attrs["icenav_geometry"] = "sphericalpolar"
    flow = flow_of(ds)
    grid = flow.grid
    rng = np.random.default_rng(9)
    lon = rng.uniform(lon0 + dlon, lon0 + 9 * dlon, 200)
    lat = rng.uniform(lat0 + dlat, lat0 + 19 * dlat, 200)
    z = rng.uniform(-90.0, -30.0, 200)
    x, y = grid.to_local(lon, lat)
    u, v, _ = flow.velocity(x, y, z, 0.0)
    np.testing.assert_allclose(u, u_native(lon, lat, z, 0.0), rtol=1e-10)
    np.testing.assert_allclose(v, u_native(lon, lat, z, 0.0), rtol=1e-10)
    dxdt, dydt, _ = flow.rates(x, y, z, 0.0)
    latc = grid.lat0
    metric = np.cos(np.radians(latc)) / np.cos(np.radians(lat))
    np.testing.assert_allclose(dxdt, u * metric, rtol=1e-12)
    np.testing.assert_allclose(dydt, v, rtol=1e-12)
    sx, _, _ = flow.snapshot_velocity(x, y, z, 0)
    np.testing.assert_allclose(sx, dxdt, rtol=1e-12)


class CountingSnapshots:
    """An array (time, z, y, x) that records which snapshots are read (for dask.from_array)."""

    def __init__(self, values: np.ndarray, reads: set):
        self.values, self.reads = values, reads
        self.shape, self.dtype, self.ndim = values.shape, values.dtype, values.ndim

    def __getitem__(self, key):
        self.reads.update(np.arange(self.shape[0])[key[0]].ravel().tolist())
        return self.values[key]


def lazy_copy(ds: xr.Dataset, reads: set) -> xr.Dataset:
    lazy = ds.copy()
    for name in ("U", "V", "W"):
        values = ds[name].values
        chunks = (1, *values.shape[1:])
        lazy[name] = (ds[name].dims, dask_array.from_array(
            CountingSnapshots(values, reads), chunks=chunks, asarray=True))
    return lazy


def test_dask_record_matches_numpy_and_loads_only_needed_snapshots(linear_dataset):
    reads: set = set()
    lazy = flow_of(lazy_copy(linear_dataset, reads))
    eager = flow_of(linear_dataset)
    assert not lazy.cache_info().whole_record and eager.cache_info().whole_record
    x, y, z = interior_points(eager.grid, 500, seed=10)
    t = np.random.default_rng(11).uniform(110.0, 290.0, x.size)  # snapshots 1 and 2 only
    for a, b in zip(lazy.velocity(x, y, z, t), eager.velocity(x, y, z, t), strict=True):
        np.testing.assert_array_equal(a, b)
    assert reads == {1, 2}
    info = lazy.cache_info()
    assert (info.loads, info.resident, info.hits) == (2, 2, 0)
    lazy.velocity(x, y, z, 200.0)
    assert lazy.cache_info().loads == 2 and lazy.cache_info().hits == 2
    lazy.velocity(x, y, z, 600.0)  # exactly on a snapshot: only that one is read
    assert reads == {1, 2, 3} and lazy.cache_info().loads == 3


def test_small_cache_evicts_and_still_answers_every_time(linear_dataset):
    snapshot_bytes = 3 * int(np.prod(SHAPE)) * 8
    reads: set = set()
    lazy = flow_of(lazy_copy(linear_dataset, reads), cache_bytes=2 * snapshot_bytes)
    assert lazy.cache_info().capacity == 2
    x, y, z = interior_points(lazy.grid, 800, seed=12)
    t = np.random.default_rng(13).uniform(0.0, 600.0, x.size)  # needs all 4 snapshots
    for a, component in zip(lazy.velocity(x, y, z, t), (U_LINEAR, V_LINEAR, W_LINEAR), strict=True):
        np.testing.assert_allclose(a, component(x, y, z, t), rtol=1e-10)
    info = lazy.cache_info()
    assert info.resident <= 2 and info.evictions >= 2 and reads == {0, 1, 2, 3}

    cyclic_lazy = flow_of(lazy_copy(linear_dataset, set()), cyclic=True,
                          cache_bytes=2 * snapshot_bytes)
    cyclic_eager = flow_of(linear_dataset, cyclic=True)
    t = np.random.default_rng(14).uniform(-800.0, 1600.0, x.size)  # across the wrap, too
    for a, b in zip(cyclic_lazy.velocity(x, y, z, t), cyclic_eager.velocity(x, y, z, t),
                    strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("cyclic", [False, True])
def test_vehicles_spread_over_a_small_cache_read_each_snapshot_once(cyclic):
    """Three vehicles 2.5 snapshot intervals apart move forward through a 40-snapshot record
    behind a 7-snapshot cache (their six brackets, with gaps between them, always fit): every
    snapshot is read once. Least-recently-used eviction dropped snapshots in the gaps,
    which the vehicles behind reach next, and read a quarter of them twice (50 reads)."""
    times = 100.0 * np.arange(40)
    ds = make_dataset(shape=SHAPE, spacing=SPACING, origin=(-500.0, 2000.0), times=times,
                      u=U_LINEAR, v=V_LINEAR, w=W_LINEAR)
    snapshot_bytes = 3 * int(np.prod(SHAPE)) * 8
    lazy = flow_of(lazy_copy(ds, set()), cyclic=cyclic, cache_bytes=7 * snapshot_bytes)
    eager = flow_of(ds, cyclic=cyclic)
    x, y, z = interior_points(lazy.grid, 3, seed=16)
    first = 1800.0 if cyclic else 0.0  # cyclic: from halfway round, once through the wrap
    for t in first + 25.0 * np.arange(int((times[-1] - 500.0) / 25.0)):
        at = t + np.array([0.0, 250.0, 500.0])
        for a, b in zip(lazy.velocity(x, y, z, at), eager.velocity(x, y, z, at), strict=True):
            np.testing.assert_array_equal(a, b)
    assert lazy.cache_info().capacity == 7
    assert lazy.cache_info().loads == times.size


def test_a_dask_record_graph_is_optimised_once_not_per_read(linear_dataset, monkeypatch):
    """Reading a snapshot slices a graph optimised once per component: re-optimising the whole
    record's graph for every snapshot read (dask culls and fuses every chunk's tasks) made
    reading a 720-snapshot Zarr record ~9x slower than the read itself."""
    import dask

    calls = []
    optimise = dask.optimize
    monkeypatch.setattr(dask, "optimize", lambda *a, **k: calls.append(1) or optimise(*a, **k))
    snapshot_bytes = 3 * int(np.prod(SHAPE)) * 8
    lazy = flow_of(lazy_copy(linear_dataset, set()), cache_bytes=2 * snapshot_bytes)
    x, y, z = interior_points(lazy.grid, 50, seed=15)
    for t in (50.0, 250.0, 450.0, 50.0, 550.0):  # reads, evictions and rereads
        lazy.velocity(x, y, z, t)
    assert lazy.cache_info().loads >= 5 and len(calls) == 3  # U, V and W, once each


def test_float32_record_is_kept_in_float32_and_interpolated_in_float64(linear_dataset):
    single = linear_dataset.copy()
    for name in ("U", "V", "W"):
        single[name] = single[name].astype(np.float32)
    flow = flow_of(single)
    x, y, z = interior_points(flow.grid, 200, seed=17)
    u, _, _ = flow.velocity(x, y, z, 150.0)
    assert u.dtype == np.float64
    np.testing.assert_allclose(u, U_LINEAR(x, y, z, 150.0), rtol=1e-6)
    assert flow.cache_info().resident_bytes == 4 * 3 * int(np.prod(SHAPE)) * TIMES.size


@pytest.mark.parametrize("name", ["U", "V", "W"])
def test_nan_in_wet_cell_raises_naming_variable_snapshot_and_cell(linear_dataset, name):
    bad = linear_dataset.copy(deep=True)
    bad[name].values[2, 3, 4, 5] = np.nan
    for dataset in (bad, bad.chunk({"time": 1})):
        flow = flow_of(dataset)
        x, y, z = interior_points(flow.grid, 10, seed=15)
        flow.velocity(x, y, z, 50.0)  # snapshots 0 and 1 are clean
        with pytest.raises(CavityDataError) as caught:
            flow.velocity(x, y, z, 200.0)
        message = str(caught.value)
        assert f"{name} holds NaN" in message and "snapshot 2" in message
        assert "t = 300 s" in message and "(k, j, i) = (3, 4, 5)" in message


def test_nan_in_dry_cell_is_ignored():
    hfac = np.ones(SHAPE)
    hfac[:, :, 3] = 0.0
    ds = make_dataset(shape=SHAPE, spacing=SPACING, times=TIMES, u=U_LINEAR, hfac_c=hfac)
    clean = flow_of(ds)
    dirty = ds.copy(deep=True)
    dirty["U"].values[:, :, :, 3:5] = np.nan  # closed faces either side of the dry column
    dirty["W"].values[:, :, :, 3] = np.nan
    x, y, z = interior_points(clean.grid, 300, seed=16)
    for a, b in zip(flow_of(dirty).velocity(x, y, z, 123.0), clean.velocity(x, y, z, 123.0),
                    strict=True):
        np.testing.assert_array_equal(a, b)
