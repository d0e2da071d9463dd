"""How a position ends a flight (``simulation.outcomes``): the compiled classification against
a numpy reference of its rules, and the end regions' boxes that pre-test it."""

from __future__ import annotations

import numpy as np
import pytest

from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.regions import Region
from icenav.simulation.outcomes import Domain, Outcome

DAY = 86400.0


@pytest.fixture(scope="module")
def geometry():
    """Ice over columns 0..14 (1 km cells), open water east of x = 15 km, a rock wall at
    x = 8..9 km in the south."""
    hfac = np.ones((10, 30, 30))
    hfac[0, :, :15] = 0.0
    hfac[:, :6, 8:10] = 0.0
    ds = make_dataset(shape=hfac.shape, spacing=(20.0, 1000.0, 1000.0),
                      times=np.array([0.0, DAY]), hfac_c=hfac)
    return Cavity(ds).geometry


def regions_of(geometry) -> list[Region]:
    distance = geometry.distance_to(geometry.wet & (np.arange(30) < 2)[None, :])
    edge = np.ones((30, 30))
    edge[:, -1] = 0.0  # the last column: points beyond the grid's east edge inherit it
    return [
        Region("box", 1.0, box=(3000.0, 7000.0, 20000.0, 26000.0), zmin=-120.0, zmax=-40.0),
        Region("polygon", 2.0, polygon=((10000.0, 10000.0), (14000.0, 12000.0),
                                        (11000.0, 18000.0))),
        Region("near the west", 3.0, column_distance_m=distance, max_distance_m=2500.0,
               zmin=-150.0),
        Region("east edge", 4.0, column_distance_m=edge, max_distance_m=0.5,
               box=(-np.inf, np.inf, 5000.0, 9000.0)),
        Region("nowhere", 5.0, column_distance_m=edge, max_distance_m=-1.0),
    ]


def random_points(n=20000, seed=4):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-3000.0, 33000.0, n)  # beyond the grid on both sides
    y = rng.uniform(-3000.0, 33000.0, n)
    z = rng.uniform(-200.0, 0.0, n)
    return x, y, z, rng.random(n) < 0.8


def test_each_region_box_holds_every_point_of_its_region(geometry):
    x, y, z, _ = random_points()
    for region in regions_of(geometry):
        xmin, xmax, ymin, ymax, zmin, zmax = region.bounds(geometry)
        held = region.holds(geometry, x, y, z)
        inside = (x >= xmin) & (x <= xmax) & (y >= ymin) & (y <= ymax) & (z >= zmin) & (
            z <= zmax)
        assert not (held & ~inside).any(), region.name
        if region.name != "nowhere":
            assert held.any()
            assert inside.mean() < 0.5 or region.name == "east edge", region.name  # a pre-test
    # the box is the box; the polygon its vertices' extent; columns their faces (x_east past the
    # last column: open, as beyond the grid the last column's distance holds)
    box, polygon, west, east, nowhere = (r.bounds(geometry) for r in regions_of(geometry))
    assert box == (3000.0, 7000.0, 20000.0, 26000.0, -120.0, -40.0)
    assert polygon == (10000.0, 14000.0, 10000.0, 18000.0, -np.inf, np.inf)
    assert west == (-np.inf, 4000.0, -np.inf, np.inf, -150.0, np.inf)  # columns 0..3
    assert east[:4] == (29000.0, np.inf, 5000.0, 9000.0)
    assert nowhere[0] > nowhere[1]  # empty: nothing passes


def reference_swept(geometry, domain: Domain, x, y):
    """In a sea column, or outside the wet columns' box next to open water."""
    xmin, xmax, ymin, ymax = domain.box
    outside = (x < xmin) | (x > xmax) | (y < ymin) | (y > ymax)
    j, i = geometry.column_of(x, y)
    edge_j, edge_i = geometry.column_of(np.clip(x, xmin, xmax), np.clip(y, ymin, ymax))
    return (outside & domain.open_water[edge_j, edge_i]) | domain.sea[j, i]


def reference_classify(geometry, domain: Domain, x, y, z, ok):
    """The rules in numpy: a region (the first holding a navigable point) wins, then the sea
    or the open boundary, then grounding where not navigable."""
    outcome = np.zeros(x.size, dtype=np.int8)
    index = np.full(x.size, -1)
    for r, region in enumerate(domain.regions):
        hit = (outcome == Outcome.RUNNING) & ok & region.holds(geometry, x, y, z)
        outcome[hit], index[hit] = Outcome.REACHED, r
    swept = reference_swept(geometry, domain, x, y)
    outcome[(outcome == Outcome.RUNNING) & swept] = Outcome.SWEPT
    outcome[(outcome == Outcome.RUNNING) & ~ok] = Outcome.GROUNDED
    return outcome, index


def test_the_compiled_classification_follows_the_rules(geometry):
    domain = Domain(geometry, 5.0, regions_of(geometry))
    assert domain.sea.any() and domain.open_water.any()
    x, y, z, ok = random_points()
    x[:3], y[:3] = np.nan, 5000.0  # NaN: not navigable, as the step kernel finds it
    ok[:3] = False
    got = domain.classify(x, y, z, ok)
    want = reference_classify(geometry, domain, x, y, z, ok)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    counts = np.bincount(got[0], minlength=4)
    assert (counts[:4] > 100).all()  # every outcome but the time-out occurs
    assert set(np.unique(got[1])) == {-1, 0, 1, 2, 3}
    np.testing.assert_array_equal(domain.swept(x, y), reference_swept(geometry, domain, x, y))
