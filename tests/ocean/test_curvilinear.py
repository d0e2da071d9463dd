"""Curvilinear grids in their index frame (``icenav.ocean.curvilinear``): a rotated copy of an
analytic cavity flies as the original (drift and MDP: the same outcomes and arrival times), a
current along a rotated grid carries vehicles along the turned axis on the earth, a
spherical-polar grid written as a curvilinear one advects as the spherical one, the lon/lat
mapping inverts itself on a strongly curved grid, real MITgcm output with a rotated or
curvilinear grid reads as the original in its frame, and bad curvilinear data are named."""

from __future__ import annotations

import numpy as np
import pytest
from support import copy_run, read_field, rk4_step, split_into_tiles, write_field

from icenav.app import run
from icenav.config import (
    DataConfig,
    EndRegionConfig,
    ExperimentConfig,
    Mission,
    PlannerConfig,
    StartConfig,
)
from icenav.errors import CavityDataError
from icenav.ocean.analytic import make_dataset, rotated_curvilinear
from icenav.ocean.cavity import Cavity
from icenav.ocean.files import save_dataset
from icenav.ocean.grid import CURVILINEAR_VARIABLES
from icenav.ocean.mitgcm import read_mitgcm_dataset
from icenav.ocean.projection import METRES_PER_DEGREE, from_plane, to_plane
from icenav.ocean.summary import describe

DAY = 86400.0
ANGLE = 30.0  # degrees counter-clockwise from east


def two_layer_channel(**u_overrides):
    """A 40 km x 5 km x 100 m channel under ice (level 0 dry), 1 km cells, 4 days 6-hourly:
    eastward 5 cm/s above 60 m, 1 cm/s below, and a cross-channel current of 2 mm/s
    that changes sign every 10 km (the vehicles wander across the channel too)."""
    hfac = np.ones((5, 5, 40))
    hfac[0] = 0.0

    def u(x, y, z, t):
        return np.where(z > -60.0, 0.05, 0.01) + 0 * x + 0 * y + 0 * t

    def v(x, y, z, t):
        return 0.002 * np.sin(2 * np.pi * x / 20000.0) + 0 * y + 0 * z + 0 * t

    return make_dataset(shape=(5, 5, 40), spacing=(25.0, 1000.0, 1000.0),
                        times=np.arange(17) * 6 * 3600.0, u=u_overrides.get("u", u),
                        v=u_overrides.get("v", v), hfac_c=hfac, attrs={"icenav_cyclic": 1})


def channel_mission(path, start, region: EndRegionConfig) -> Mission:
    return Mission(
        data=DataConfig(path=str(path)),
        planner=PlannerConfig(stride_xy_m=1000.0, stride_z_m=25.0, decision_period_s=6 * 3600.0),
        end_regions=(region,), start=StartConfig(position=start),
        experiment=ExperimentConfig(rollouts=8, horizon_days=40.0,
                                    policies=("uncontrolled", "mdp")))


def test_a_rotated_channel_flies_as_the_original(tmp_path):
    """Released at 90 m depth in the slow lower layer, drifting vehicles take 28.27 km / 1 cm/s
    ≈ 33 days to the east end; the MDP rises into the fast upper layer. Turned by 30° and given
    its start and end region in longitude/latitude, the channel gives the same outcomes and
    arrival times."""
    flat = two_layer_channel()
    turned = rotated_curvilinear(flat, ANGLE)
    grid = Cavity(turned).grid
    start = (4730.0, 2500.0, -90.0)  # no arrival exactly at the end of an integration step
    lon, lat = (float(v) for v in grid.to_native(start[0], start[1]))
    corners = np.array([(33000.0, 0.0), (40000.0, 0.0), (40000.0, 5000.0), (33000.0, 5000.0)])
    region_lon, region_lat = grid.to_native(corners[:, 0], corners[:, 1])
    original = run(channel_mission(save_dataset(flat, tmp_path / "flat.nc"), start,
                                   EndRegionConfig(name="east", box=(33000.0, 40000.0, 0.0,
                                                                     5000.0))),
                   tmp_path / "flat", progress=False).results
    rotated = run(channel_mission(save_dataset(turned, tmp_path / "turned.nc"),
                                  (lon, lat, start[2]),
                                  EndRegionConfig(name="east", polygon=tuple(
                                      zip(region_lon.tolist(), region_lat.tolist(),
                                          strict=True)))),
                  tmp_path / "turned", progress=False).results
    drift_h, mdp_h = (original["policies"][name]["median_time_h"]
                      for name in ("uncontrolled", "mdp"))
    assert drift_h == pytest.approx(28270.0 / 0.01 / 3600.0, rel=0.01)
    assert mdp_h < drift_h / 3
    assert all(p["reached_fraction"] == 1.0 for p in original["policies"].values())
    for name, expected in original["policies"].items():
        got = rotated["policies"][name]
        for key, value in expected.items():
            if key == "diagnostics":
                continue
            if isinstance(value, float):
                assert got[key] == pytest.approx(value, rel=1e-6, abs=1e-9), (name, key)
            else:
                assert got[key] == value, (name, key)


def drift(cavity: Cavity, x, y, z, days: float, step_s: float = 1800.0):
    """Positions (local m) after ``days`` of passive drift at fixed depth ``z``, by RK4."""
    state = (np.asarray(x, dtype=float), np.asarray(y, dtype=float))

    def rates(t, px, py):
        u, v, _ = cavity.flow.rates(px, py, np.full_like(px, z), t)
        return u, v

    for k in range(int(days * DAY / step_s)):
        state = rk4_step(rates, np.full(state[0].shape, k * step_s), state, step_s)
    return state


def test_a_current_along_a_rotated_grid_moves_vehicles_along_the_turned_axis():
    """U = 5 cm/s along +i: on the earth the vehicles move 30° north of east, 4.32 km a day."""
    flat = two_layer_channel(u=lambda x, y, z, t: 0.05 + 0 * x, v=lambda x, y, z, t: 0 * x)
    cavity = Cavity(rotated_curvilinear(flat, ANGLE))
    x0, y0 = np.array([5000.0, 12000.0]), np.array([1500.0, 3500.0])
    x1, y1 = drift(cavity, x0, y0, -50.0, days=2.0)
    (e0, e1), (n0, n1) = zip(*(to_plane(*cavity.grid.to_native(x, y), -100.0, -75.0)
                               for x, y in ((x0, y0), (x1, y1))), strict=True)
    east, north = e1 - e0, n1 - n0  # on the tangent plane the grid was placed on
    assert np.degrees(np.arctan2(north, east)) == pytest.approx([ANGLE, ANGLE], abs=1e-6)
    assert np.hypot(east, north) == pytest.approx(0.05 * 2 * DAY, rel=1e-6)


def spherical_and_curvilinear(lat0: float = -75.0):
    """A 0.1° spherical-polar grid (12 x 8 cells) with 5 cm/s east and 3 cm/s north, and the
    same grid written as a curvilinear one (DXF = R cos φ Δλ, DYF = R Δφ)."""
    ds = make_dataset(shape=(4, 8, 12), spacing=(25.0, 0.1, 0.1), origin=(-100.0, lat0),
                      times=np.array([0.0, 3 * DAY]), u=lambda x, y, z, t: 0.05 + 0 * x,
                      v=lambda x, y, z, t: 0.03 + 0 * x,
                      attrs={"icenav_geometry": "sphericalpolar"})
    lon, lat = np.meshgrid(ds["XC"].values, ds["YC"].values)
    curved = ds.assign_coords(XC=np.arange(12) + 0.5, XG=np.arange(12.0),
                              YC=np.arange(8) + 0.5, YG=np.arange(8.0))
    fields = {"lonC": lon, "latC": lat,
              "DXF": METRES_PER_DEGREE * 0.1 * np.cos(np.radians(lat)),
              "DYF": np.full(lat.shape, METRES_PER_DEGREE * 0.1)}
    for name, values in fields.items():
        curved[name] = (("YC", "XC"), values)
    curved.attrs["icenav_geometry"] = "curvilinear"
    return Cavity(ds), Cavity(curved)


def test_a_spherical_grid_written_as_curvilinear_advects_as_the_spherical_one():
    """Different frames, the same motion on the earth: after two days (≈ 8.6 km east and
    5.2 km north) the positions agree to a metre, and the water volume to 1e-9."""
    spherical, curved = spherical_and_curvilinear()
    lon = np.array([-99.9, -99.8, -99.85])  # away from the closed first west and south faces
    lat = np.array([-74.9, -74.8, -74.5])
    ends = []
    for cavity in (spherical, curved):
        x, y = cavity.grid.to_local(lon, lat)
        ends.append(to_plane(*cavity.grid.to_native(*drift(cavity, x, y, -50.0, 2.0)),
                             -100.0, -75.0))
    (se, sn), (ce, cn) = ends
    assert np.hypot(se - ce, sn - cn).max() < 1.0
    assert (sn - to_plane(lon, lat, -100.0, -75.0)[1]) == pytest.approx(0.03 * 2 * DAY, rel=1e-6)
    assert curved.geometry.navigable_volume() == pytest.approx(
        spherical.geometry.navigable_volume(), rel=1e-9)
    assert curved.grid.curvilinear.metric_range()[1] > 1.0  # the frame is not isometric here


def annulus():
    """A quarter annulus of 12 x 10 cells: column i at bearing 10° + 6.25° i from east, row j
    at radius 20 km + 2 km j from (-100°, -75°); DXF = r Δθ, DYF = 2 km."""
    theta = np.radians(10.0 + 6.25 * (np.arange(12) + 0.5))
    radius = 20000.0 + 2000.0 * (np.arange(10) + 0.5)
    t, r = np.meshgrid(theta, radius)
    lon, lat = from_plane(r * np.cos(t), r * np.sin(t), -100.0, -75.0)
    ds = make_dataset(shape=(4, 10, 12), spacing=(25.0, 1.0, 1.0), times=np.array([0.0, DAY]),
                      v=lambda x, y, z, t: 0.04 + 0 * x)
    ds = ds.assign_coords(XC=np.arange(12) + 0.5, XG=np.arange(12.0),
                          YC=np.arange(10) + 0.5, YG=np.arange(10.0))
    for name, values in {"lonC": lon, "latC": lat, "DXF": r * np.radians(6.25),
                         "DYF": np.full(r.shape, 2000.0)}.items():
        ds[name] = (("YC", "XC"), values)
    ds.attrs["icenav_geometry"] = "curvilinear"
    return Cavity(ds)


def test_the_lonlat_mapping_inverts_itself_on_a_curved_grid():
    cavity = annulus()
    g = cavity.grid
    centres = g.to_native(*np.meshgrid(g.xc, g.yc))
    assert np.allclose(centres[0], g.curvilinear.lon, rtol=0, atol=1e-9)
    assert np.allclose(centres[1], g.curvilinear.lat, rtol=0, atol=1e-9)
    rng = np.random.default_rng(3)
    x = rng.uniform(g.xg[0] - 2000.0, g.x_east + 2000.0, 500)  # outside the grid too
    y = rng.uniform(g.yg[0] - 2000.0, g.y_north + 2000.0, 500)
    back = g.to_local(*g.to_native(x, y))
    assert np.abs(back[0] - x).max() < 1e-5 and np.abs(back[1] - y).max() < 1e-5


def test_a_current_along_j_on_a_curved_grid_moves_vehicles_outward_along_their_bearing():
    """V = 4 cm/s along +j, the annulus's radius: a vehicle at the centre of column i moves
    radially, at the column's bearing, 1.73 km in half a day."""
    cavity = annulus()
    g = cavity.grid
    i = np.array([0, 5, 11])
    x0, y0 = g.xc[i], np.full(3, g.yc[2])
    x1, y1 = drift(cavity, x0, y0, -50.0, days=0.5, step_s=600.0)
    assert x1 == pytest.approx(x0, abs=1e-9)
    start = to_plane(*g.to_native(x0, y0), -100.0, -75.0)
    end = to_plane(*g.to_native(x1, y1), -100.0, -75.0)
    bearing = np.degrees(np.arctan2(end[1] - start[1], end[0] - start[0]))
    assert bearing == pytest.approx(10.0 + 6.25 * (i + 0.5), abs=1e-6)
    assert np.hypot(end[0] - start[0], end[1] - start[1]) == pytest.approx(0.04 * DAY / 2,
                                                                           rel=1e-9)


@pytest.mark.parametrize("fault, message", [
    ("missing lonC", "a curvilinear grid needs variable 'lonC'"),
    ("negative DXF", "DXF must be positive cell widths in metres"),
    ("NaN in latC", "latC holds NaN or Inf"),
    ("latitude 95", r"latC must lie within \(-90, 90\) degrees"),
])
def test_bad_curvilinear_datasets_are_named(fault, message):
    ds = rotated_curvilinear(two_layer_channel(), ANGLE)
    if fault == "missing lonC":
        ds = ds.drop_vars("lonC")
    elif fault == "negative DXF":
        ds["DXF"][2, 3] = -1000.0
    elif fault == "NaN in latC":
        ds["latC"][0, 0] = np.nan
    else:
        ds["latC"][0, 0] = 95.0
    with pytest.raises(CavityDataError, match=message):
        Cavity(ds)
    assert set(CURVILINEAR_VARIABLES) == {"lonC", "latC", "DXF", "DYF"}


# ----------------------------------------------------------------------------- MITgcm output
ITERS = [77760, 77832]


def rotated_piglike(piglike_dir, target, angle_deg: float, tiles: tuple[int, int] | None = None):
    """A copy of piglike whose grid files place its 2 km cells, turned by ``angle_deg``, at
    (-100°, -75°): XC, YC, XG, YG in degrees, the metrics (DXF, DYF ...) unchanged, the data
    namelist saying usingCurvilinearGrid."""
    folder = copy_run(piglike_dir, target, ITERS, prefixes=("U", "V", "W"))
    turn = np.radians(angle_deg)
    for x_name, y_name in (("XC", "YC"), ("XG", "YG")):
        x, y = read_field(folder, x_name) - 50e3, read_field(folder, y_name) - 25e3
        lon, lat = from_plane(x * np.cos(turn) - y * np.sin(turn),
                              x * np.sin(turn) + y * np.cos(turn), -100.0, -75.0)
        write_field(folder, x_name, lon)
        write_field(folder, y_name, lat)
    text = (folder / "data").read_text() if (folder / "data").exists() else ""
    (folder / "data").write_text(text.replace("usingCartesianGrid", "usingCurvilinearGrid")
                                 if "usingCartesianGrid" in text
                                 else " &PARM04\n usingCurvilinearGrid=.TRUE.,\n &\n")
    if tiles is not None:
        split_into_tiles(folder, *tiles)
    return folder


@pytest.mark.parametrize("tiles", [None, (2, 5)], ids=["global", "tiled"])
def test_rotated_piglike_reads_as_the_original_in_its_index_frame(piglike_dir, tmp_path, tiles):
    original = Cavity(read_mitgcm_dataset(piglike_dir, delta_t=300.0, iters=ITERS))
    folder = rotated_piglike(piglike_dir, tmp_path / "run", ANGLE, tiles)
    ds = read_mitgcm_dataset(folder, delta_t=300.0)
    assert ds.attrs["icenav_geometry"] == "curvilinear"
    turned = Cavity(ds)
    a, b = original.grid, turned.grid
    for name in ("xc", "yc", "xg", "yg"):  # 2 km cells: the frame is the original's metres
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    np.testing.assert_array_equal(b.hfac_c, a.hfac_c)
    assert turned.geometry.navigable_volume() == pytest.approx(
        original.geometry.navigable_volume(), rel=1e-6)  # float32 DXF, DYF
    np.testing.assert_array_equal(turned.geometry.grounding_line, original.geometry.grounding_line)
    rng = np.random.default_rng(5)
    x, y = rng.uniform(0, 98e3, 200), rng.uniform(0, 48e3, 200)
    z = rng.uniform(-1000.0, -300.0, 200)
    for got, expected in zip(turned.flow.rates(x, y, z, 23_340_000.0),
                             original.flow.rates(x, y, z, 23_340_000.0), strict=True):
        np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-9)
    # the grid's south-west corner sits where it was put on the earth
    lon, lat = b.to_native(0.0, 0.0)
    expected_lon, expected_lat = from_plane(-50e3 * np.cos(np.radians(ANGLE)) + 25e3 * np.sin(
        np.radians(ANGLE)), -50e3 * np.sin(np.radians(ANGLE)) - 25e3 * np.cos(np.radians(ANGLE)),
        -100.0, -75.0)
    assert (float(lon), float(lat)) == pytest.approx((expected_lon, expected_lat), abs=1e-5)


def test_a_curvilinear_run_without_dxf_is_named(piglike_dir, tmp_path):
    folder = rotated_piglike(piglike_dir, tmp_path / "run", ANGLE)
    for path in folder.glob("DXF.*"):
        path.unlink()
    with pytest.raises(CavityDataError, match=r"DXF\.data: missing; a curvilinear grid needs "
                                              r"DXF"):
        read_mitgcm_dataset(folder, delta_t=300.0)


def test_isomip_written_as_curvilinear_matches_its_spherical_reading(isomip_dir, tmp_path):
    """The same files, read as spherical-polar and (namelist flag flipped) as curvilinear:
    the water volume of the model's own metrics (its earth radius, 6370 km, is 1.6e-4 smaller
    than icenav's spherical frame's), the same grounding line at the same lon/lat."""
    folder = copy_run(isomip_dir, tmp_path / "iso", [35040], prefixes=("U", "V", "W"))
    spherical = Cavity(read_mitgcm_dataset(folder, delta_t=1800.0, geometry="sphericalpolar"))
    (folder / "data").write_text(" &PARM04\n usingCurvilinearGrid=.TRUE.,\n &\n")
    curved = Cavity(read_mitgcm_dataset(folder, delta_t=1800.0))
    assert curved.grid.geometry == "curvilinear"
    g = curved.grid
    cell_volumes = read_field(folder, "DXF") * read_field(folder, "DYF") * g.drf[:, None, None]
    assert curved.geometry.navigable_volume() == pytest.approx(
        float((g.hfac_c * cell_volumes).sum()), rel=1e-9)
    assert curved.geometry.navigable_volume() == pytest.approx(
        spherical.geometry.navigable_volume(), rel=4e-4)
    np.testing.assert_array_equal(curved.geometry.grounding_line, spherical.geometry.grounding_line)
    dxf = read_field(folder, "DXF")  # along x the frame's scale is the rows' mean width
    assert describe(curved)["metric_factors"] == pytest.approx(
        [(dxf.mean(axis=0) / dxf).min(), (dxf.mean(axis=0) / dxf).max()], rel=1e-6)
    assert describe(spherical)["metric_factors"] is None
    j, i = np.nonzero(curved.geometry.grounding_line)
    for cavity in (curved, spherical):
        g = cavity.grid
        lon, lat = g.to_native(g.xc[i], g.yc[j])
        np.testing.assert_allclose(lon, read_field(folder, "XC")[j, i], atol=1e-4)
        np.testing.assert_allclose(lat, read_field(folder, "YC")[j, i], atol=1e-4)
