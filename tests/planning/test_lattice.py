"""The planning lattice: placement, node kinds, end regions, inverse-distance weights."""

from __future__ import annotations

import numpy as np
import pytest

from icenav.ocean.analytic import make_dataset
from icenav.ocean.geometry import Geometry
from icenav.ocean.grid import CGrid
from icenav.ocean.regions import Region
from icenav.planning.lattice import Lattice, NodeKind, StateLocator, inverse_distance_weights


def shelf_geometry() -> Geometry:
    """8 x 6 columns of 1 km, 6 levels of 10 m; an ice shelf thinning westward, one dry column,
    a sea bed rising in the east (partial cells at ice base and sea bed)."""
    nz, ny, nx = 6, 6, 8
    hfac = np.ones((nz, ny, nx))
    hfac[0, :, 3:] = 0.0          # ice occupies the top level east of column 3
    hfac[1, :, 3:] = 0.5          # ... and half of the next level
    hfac[5, :, 6:] = 0.4          # sea bed cuts the bottom level in the east
    hfac[:, 2, 1] = 0.0           # a dry column (rock)
    ds = make_dataset(shape=(nz, ny, nx), spacing=(10.0, 1000.0, 1000.0), hfac_c=hfac)
    return Geometry(CGrid.from_dataset(ds))


def test_lattice_is_aligned_to_the_navigable_domain_and_covers_it():
    geometry = shelf_geometry()
    g = geometry.grid
    lat = Lattice.build(geometry, [], stride_xy_m=840.0, stride_z_m=7.0, depth_rating_m=2000.0)
    assert lat.x[0] == g.xc[0] and lat.y[0] == g.yc[0]
    assert np.allclose(np.diff(lat.x), 840.0) and np.allclose(np.diff(lat.y), 840.0)
    # covers the outer cell centres by at most one stride
    assert lat.x[-1] >= g.xc[-1] > lat.x[-2] and lat.y[-1] >= g.yc[-1] > lat.y[-2]
    # top level at the highest ceiling (open water in the west: 0 m), down to the deepest floor
    assert lat.z[0] == pytest.approx(geometry.ceiling[geometry.wet].max())
    assert lat.z[-1] >= geometry.floor[geometry.wet].min() > lat.z[-1] - 7.0
    assert np.allclose(np.diff(lat.z), -7.0)


def test_node_kinds_match_navigability_depth_rating_and_regions():
    geometry = shelf_geometry()
    rating = 40.0
    first = Region("east", 50.0, box=(5200.0, 1e9, -1e9, 1e9))
    second = Region("deep_east", 80.0, box=(4000.0, 1e9, -1e9, 1e9), zmax=-30.0)
    lat = Lattice.build(geometry, [first, second], stride_xy_m=700.0, stride_z_m=7.0,
                        depth_rating_m=rating)
    for k, z in enumerate(lat.z):
        for j, y in enumerate(lat.y):
            for i, x in enumerate(lat.x):
                usable = bool(geometry.navigable(x, y, z)) and z >= -rating
                in_first = usable and bool(first.contains(geometry, x, y, z))
                in_second = usable and bool(second.contains(geometry, x, y, z)) and not in_first
                expected = (NodeKind.END if (in_first or in_second) else
                            NodeKind.STATE if usable else NodeKind.OUTSIDE)
                assert lat.kind[k, j, i] == expected, (k, j, i)
                assert lat.region[k, j, i] == (0 if in_first else 1 if in_second else -1)
    # the rating cuts the lattice short of the sea bed: no level below -rating
    assert lat.z[-1] >= -rating > lat.z[-1] - 7.0
    deeper = Lattice.build(geometry, [], 700.0, 7.0, depth_rating_m=2000.0)
    assert (deeper.state_positions()[2] < -rating).any()


def test_states_are_numbered_column_by_column_top_first():
    lat = Lattice.build(shelf_geometry(), [], 700.0, 7.0, 2000.0)
    nx = lat.x.size
    keys = lat.state_column * lat.n_levels + lat.state_level
    assert np.all(np.diff(keys) > 0)
    k, j, i = lat.state_level, lat.state_column // nx, lat.state_column % nx
    assert np.array_equal(lat.state_index[k, j, i], np.arange(lat.n_states))
    assert np.all(lat.kind[k, j, i] == NodeKind.STATE)
    assert (lat.state_index >= 0).sum() == lat.n_states


def test_terminal_values_give_penalty_reward_and_nan_at_states():
    lat = Lattice.build(shelf_geometry(), [Region("a", 5.0, box=(0, 2000, -1e9, 1e9)),
                                           Region("b", 9.0, box=(6000, 1e9, -1e9, 1e9))],
                        700.0, 7.0, 2000.0)
    values = lat.terminal_values(-42.0)
    kinds = lat.column_kinds()
    regions = lat.region.transpose(1, 2, 0).reshape(lat.n_columns, lat.n_levels)
    assert np.all(values[kinds == NodeKind.OUTSIDE] == -42.0)
    assert np.all(np.isnan(values[kinds == NodeKind.STATE]))
    assert np.all(values[regions == 0] == 5.0) and np.all(values[regions == 1] == 9.0)


def test_a_region_without_lattice_nodes_is_an_error_naming_it():
    with pytest.raises(ValueError, match="'tiny'.*holds no lattice node"):
        Lattice.build(shelf_geometry(), [Region("tiny", 1.0, box=(1001.0, 1002.0, 0, 1e9))],
                      700.0, 7.0, 2000.0)
    with pytest.raises(ValueError, match="strides must be positive"):
        Lattice.build(shelf_geometry(), [], 0.0, 7.0, 2000.0)


def _by_hand(fx, fy):
    d = np.array([np.hypot(fx, fy), np.hypot(1 - fx, fy), np.hypot(fx, 1 - fy),
                  np.hypot(1 - fx, 1 - fy)])
    return (1 / d) / (1 / d).sum()


@pytest.mark.parametrize(
    "fx, fy, expected",
    [
        (0.0, 0.0, [1, 0, 0, 0]),                      # on a vertex: all its weight
        (0.5, 0.5, [0.25, 0.25, 0.25, 0.25]),          # centre: equal
        (0.5, 0.0, _by_hand(0.5, 0.0)),                # on an edge: all four vertices share
        (0.3, 0.8, _by_hand(0.3, 0.8)),
    ],
)
def test_horizontal_inverse_distance_weights_by_hand(fx, fy, expected):
    lat = Lattice.build(shelf_geometry(), [], 700.0, 7.0, 2000.0)
    cell = lat.locate(np.array([lat.x[2] + fx * 700.0]), np.array([lat.y[1] + fy * 700.0]))
    columns, weights = lat.horizontal_weights(cell)
    nx = lat.x.size
    assert np.array_equal(columns[0], [nx + 2, nx + 3, 2 * nx + 2, 2 * nx + 3])
    assert np.allclose(weights[0], expected, rtol=1e-12, atol=1e-15)
    assert weights[0].sum() == pytest.approx(1.0, abs=1e-15)


def test_inverse_distance_weights_general_point_and_round_off_snap():
    d = np.array([[3.0, 4.0, 5.0, np.inf]])
    w = inverse_distance_weights(d, snap=1e-6)
    expected = np.array([1 / 3, 1 / 4, 1 / 5, 0.0])
    assert np.allclose(w, expected / expected.sum(), rtol=1e-14)
    w = inverse_distance_weights(np.array([[2e-7, 1.0, 1.0, 1.4]]), snap=1e-6)
    assert np.array_equal(w, [[1.0, 0.0, 0.0, 0.0]])


def test_locate_face_convention_and_outside():
    lat = Lattice.build(shelf_geometry(), [], 700.0, 7.0, 2000.0)
    cell = lat.locate(np.array([lat.x[3], lat.x[-1], lat.x[0] - 1.0]),
                      np.array([lat.y[1], lat.y[-1], lat.y[0]]))
    assert list(cell.i) == [3, lat.x.size - 2, 0] and list(cell.fx[:2]) == [0.0, 1.0]
    assert list(cell.inside) == [True, True, False]


def test_dataset_round_trip():
    lat = Lattice.build(shelf_geometry(), [Region("e", 3.0, box=(5000, 1e9, -1e9, 1e9),
                                                  description="east end")],
                        700.0, 7.0, 30.0)
    back = Lattice.from_dataset(lat.to_dataset())
    for name in ("x", "y", "z", "kind", "region", "region_rewards", "state_column",
                 "state_level"):
        assert np.array_equal(getattr(back, name), getattr(lat, name)), name
    assert back.region_names == ("e",) and back.region_descriptions == ("east end",)
    assert back.depth_rating_m == 30.0 and back.stride_z_m == 7.0


def test_the_state_locator_finds_the_nearest_state_exactly():
    """On the lattice's own states (arithmetic, with the k-d tree where the nearest node is no
    state) and on scattered states (the tree alone): the nearest state and its distance equal a
    brute-force search, for points on levels, between them, near walls and off the lattice."""
    region = Region("gz", 10.0, box=(6000.0, 1e9, -1e9, 1e9))
    lattice = Lattice.build(shelf_geometry(), [region], 1000.0, 10.0, depth_rating_m=2000.0)
    x, y, z = lattice.state_positions()
    rng = np.random.default_rng(2)
    n = 4000
    points = np.column_stack([rng.uniform(x.min() - 3000, x.max() + 3000, n),
                              rng.uniform(y.min() - 3000, y.max() + 3000, n),
                              rng.uniform(z.min() - 50, z.max() + 50, n)])
    points[::2, 2] = rng.choice(lattice.z, n // 2)
    for states in (np.column_stack([x, y, z]),
                   np.column_stack([x, y, z]) + rng.normal(0.0, 30.0, (x.size, 3))):
        locator = StateLocator(*states.T)
        index, distance = locator.query(*points.T)
        squared = ((points[:, None, :] - states[None, :, :]) ** 2).sum(axis=2)
        np.testing.assert_array_equal(index, np.argmin(squared, axis=1))
        np.testing.assert_allclose(distance, np.sqrt(squared.min(axis=1)), rtol=1e-12)
