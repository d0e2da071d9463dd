"""The grounding-line rule (``geometry.grounding_line_columns``) on small hand-built cavities:
a thin but shallow-draft embayment wall is not grounding line, the deep wall where the water
column pinches out is; a cavity closed by vertical walls falls back to its deep, thinnest wall."""

from __future__ import annotations

import numpy as np
import pytest

from icenav.ocean.analytic import make_dataset
from icenav.ocean.geometry import GROUNDING_LINE_THIN_FRACTION, Geometry
from icenav.ocean.grid import CGrid
from icenav.ocean.regions import grounding_zone

DZ = 10.0  # m, level thickness
NZ = 40  # levels: sea bed at 400 m


def cavity(ceiling_m: np.ndarray, floor_m: np.ndarray) -> Geometry:
    """A Geometry on 1 km x 10 m whole cells from (ny, nx) ceiling/floor depths (m, positive
    down; ceiling == floor: a dry column)."""
    depth_top = np.arange(NZ)[:, None, None] * DZ
    wet = (depth_top >= ceiling_m[None]) & (depth_top + DZ <= floor_m[None])
    ny, nx = ceiling_m.shape
    ds = make_dataset(shape=(NZ, ny, nx), spacing=(DZ, 1000.0, 1000.0),
                      hfac_c=wet.astype(np.float64))
    return Geometry(CGrid.from_dataset(ds), ice_draft=np.where(ceiling_m < floor_m,
                                                               -ceiling_m, 0.0))


def shelf_with_embayment() -> tuple[Geometry, np.ndarray, np.ndarray]:
    """Open water at i = 0-1, an ice shelf at i = 2-11 whose draft deepens from 100 to 280 m
    over a 400 m bed that rises at i = 11 to leave a 20 m water column, grounded (dry) beyond;
    the main cavity is rows j = 0-5, land to the north at j = 6-8 except a side embayment at
    i = 3-5, j = 6-7 under shallow ice (draft 120 m) over a shallow bed (150 m): a 30 m water
    column next to rock, as thin as the real grounding line's but under shallow ice.

    Returns (geometry, the true grounding-line columns, the embayment's wall columns)."""
    ny, nx = 9, 14
    ceiling = np.zeros((ny, nx))
    floor = np.full((ny, nx), 400.0)
    ceiling[:, 2:12] = 100.0 + 20.0 * np.arange(10)
    floor[:, 11] = 300.0
    ceiling[:, 12:] = floor[:, 12:] = 0.0  # grounded ice / land
    ceiling[6:, :] = floor[6:, :] = 0.0  # land north of the main cavity ...
    ceiling[6:8, 3:6] = 120.0  # ... but for the embayment
    floor[6:8, 3:6] = 150.0
    geometry = cavity(ceiling, floor)
    truth = np.zeros((ny, nx), dtype=bool)
    truth[0:6, 11] = True
    embayment = np.zeros((ny, nx), dtype=bool)
    embayment[6:8, 3:6] = True
    return geometry, truth, embayment & geometry.ice_wall


def test_thin_shallow_embayment_wall_is_not_grounding_line():
    geometry, truth, embayment_wall = shelf_with_embayment()
    assert embayment_wall.sum() == 5  # all but the one in the middle of the mouth touch rock
    # the trap: the old rule (every ice-wall column at most a quarter of the thickest) takes
    # the embayment for grounding line, since its water column is as thin as the real one's
    thickest = geometry.thickness[geometry.ice].max()
    assert thickest == pytest.approx(300.0)
    old_rule = geometry.ice_wall & (geometry.thickness <= GROUNDING_LINE_THIN_FRACTION * thickest)
    assert old_rule[embayment_wall].all()
    # the rule: only the deep wall where the water column pinches out
    np.testing.assert_array_equal(geometry.grounding_line, truth)
    assert geometry.grounding_line_thins
    zone = grounding_zone(geometry, 1.5, 10.0)
    inside = geometry.wet & (zone.column_distance_m <= zone.max_distance_m)
    assert not inside[6:].any(), "the grounding zone reaches into the embayment"
    np.testing.assert_array_equal(np.nonzero(inside.any(axis=0))[0], [10, 11])
    assert "thins out" in zone.description


def test_vertical_walls_fall_back_to_the_deep_thinnest_wall():
    """A closed box under ice over a flat bed (no water column thins to a quarter of the
    thickest): the deep wall columns with the thinnest water column stand in."""
    ny, nx = 6, 8
    ceiling = np.zeros((ny, nx))
    floor = np.full((ny, nx), 400.0)
    ceiling[1:, 1:] = (300.0 - 40.0 * np.arange(ny - 1))[:, None]  # deepest at the south
    ceiling[0, :] = floor[0, :] = 0.0  # rock to the south
    ceiling[:, 0] = floor[:, 0] = 0.0  # and to the west
    geometry = cavity(ceiling, floor)
    assert geometry.thickness[geometry.ice].min() > (
        GROUNDING_LINE_THIN_FRACTION * geometry.thickness[geometry.ice].max())
    truth = np.zeros((ny, nx), dtype=bool)
    truth[1, 1:] = True  # the southern row: draft 300 m, water column 100 m
    np.testing.assert_array_equal(geometry.grounding_line, truth)
    assert not geometry.grounding_line_thins
    assert "no sloping grounding line" in grounding_zone(geometry, 1.0, 10.0).description


def test_no_ice_wall_no_grounding_zone():
    ceiling = np.full((4, 5), 100.0)
    geometry = cavity(ceiling, np.full((4, 5), 400.0))
    assert not geometry.ice_wall.any() and not geometry.grounding_line.any()
    with pytest.raises(ValueError, match="cannot place a grounding zone"):
        grounding_zone(geometry, 1.0, 10.0)
