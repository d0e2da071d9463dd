"""Known-answer checks of icenav on the real MITgcm output (``../shared/data``), each expected
value computed independently of icenav's own code path:

1. the spherical metric of isomip: icenav's local-metre grid (``CGrid`` from ``open_source``)
   turned back into physical lengths (projected width / metric factor) against the model's own
   spacings DXF/DYF, DXG/DYG, DXC/DYC and areas RAC, read with ``numpy.fromfile`` (dtype and
   byte order from the ``.meta`` headers) at every latitude;
2. the automatic start (``inflow.choose_start``) on piglike against the face with the strongest
   time-mean inflow recomputed from the raw U/V/hFac/rSurfC/rLowC files, its absence on isomip
   (no open water anywhere), and the default grounding zone (``regions.default_regions``) on
   both against the rule and the geography read from the raw Depth/rSurfC/hFacC files and the
   folders' READMEs (piglike: grounding line at x = 94 km; isomip: the southern wall);
3. a short lazy pipeline on a real record (flow statistics -> MDP policy -> rollouts) equals the
   same pipeline on the record loaded into memory, bit for bit;
4. (no real data) the Monte Carlo mean return of a solved policy, sampled from the MDP's own
   stochastic model as its module docstring defines it, agrees with the exact policy value
   from the sparse linear system within 4 standard errors.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from support import failure_worth, random_problem

from icenav.config import DataConfig, ExperimentConfig, PlannerConfig, VehicleConfig
from icenav.errors import MissionError
from icenav.guidance.mdp import MDPController
from icenav.ocean.cavity import Cavity
from icenav.ocean.inflow import choose_start
from icenav.ocean.mitgcm import open_mitgcm
from icenav.ocean.regions import Region, default_regions
from icenav.ocean.sources import open_source
from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import Lattice, NodeKind
from icenav.planning.solve import plan, solve
from icenav.simulation.montecarlo import simulate

ISOMIP_DELTA_T = 1800.0  # s, from the isomip README
PIGLIKE_DELTA_T = 300.0  # s, from the piglike README
#: MITgcm's default rSphere (the isomip run does not change it); recovered below from DYG.
MITGCM_RSPHERE_M = 6_370_000.0
#: icenav's earth radius, as docs/data-model.md states it.
ICENAV_RADIUS_M = 6_371_000.0


# ----------------------------------------------------------------------------- raw MDS reading
def read_raw(folder: Path, name: str) -> np.ndarray:
    """An MDS field with plain numpy: sizes and precision from ``name.meta``, big-endian data,
    reshaped to C order (k, j, i) and returned as float64."""
    meta = (folder / f"{name}.meta").read_text()
    dim_list = re.search(r"dimList\s*=\s*\[(.*?)\]", meta, re.S)
    precision = re.search(r"dataprec\s*=\s*\[\s*'(\w+)'", meta)
    assert dim_list and precision, f"{name}.meta: no dimList/dataprec"
    sizes = [int(row.split(",")[0]) for row in dim_list.group(1).strip().split("\n")]
    dtype = {"float32": ">f4", "float64": ">f8"}[precision.group(1)]
    values = np.fromfile(folder / f"{name}.data", dtype=dtype)
    return values.reshape(sizes[::-1]).astype(np.float64)


def snapshot_iterations(folder: Path, prefix: str) -> list[int]:
    return sorted(int(p.name.split(".")[1]) for p in folder.glob(f"{prefix}.??????????.data"))


def evenly_spaced(n: int, fraction: float) -> np.ndarray:
    """The planner's snapshot subsample as PlannerConfig.sample_fraction documents it:
    round(fraction * n) snapshots (at least one), k-th at floor(k * n / m)."""
    m = min(n, max(1, int(round(fraction * n))))
    return np.floor(np.arange(m) * (n / m)).astype(np.int64)


def neighbour_any(mask: np.ndarray) -> np.ndarray:
    """Columns with a 4-neighbour in ``mask`` (outside the arrays counts as not in it)."""
    padded = np.pad(mask, 1, constant_values=False)
    return padded[1:-1, :-2] | padded[1:-1, 2:] | padded[:-2, 1:-1] | padded[2:, 1:-1]


def zone_columns(region: Region, wet: np.ndarray) -> np.ndarray:
    """(ny, nx) water columns of a distance-limited region."""
    assert region.column_distance_m is not None
    return wet & (region.column_distance_m <= region.max_distance_m)


def quiet_open_source(folder: Path, delta_t: float) -> Cavity:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return open_source(DataConfig(path=str(folder), delta_t_s=delta_t))


@pytest.fixture(scope="module")
def isomip(isomip_dir: Path) -> Cavity:
    return quiet_open_source(isomip_dir, ISOMIP_DELTA_T)


@pytest.fixture(scope="module")
def piglike(piglike_dir: Path) -> Cavity:
    return quiet_open_source(piglike_dir, PIGLIKE_DELTA_T)


# ----------------------------------------------------------------------------- 1. the metric
def test_isomip_grid_files_are_the_ones_compared(isomip_dir: Path) -> None:
    """The spacing and area files exist, and DYG gives MITgcm's rSphere for the nominal
    0.1 degree latitude step of the README (so the radius ratio below is a known answer)."""
    for name in ("DXC", "DYC", "DXG", "DYG", "DXF", "DYF", "RAC"):
        assert (isomip_dir / f"{name}.data").is_file(), name
    dyg = read_raw(isomip_dir, "DYG")
    radius = dyg.mean() / np.radians(0.1)
    assert radius == pytest.approx(MITGCM_RSPHERE_M, rel=1e-6)


def test_isomip_metric_matches_the_model_spacings(isomip: Cavity, isomip_dir: Path) -> None:
    """Physical lengths from icenav's projected metres (x widths / metric factor at the
    latitude of the edge) equal MITgcm's DXF/DXG/DXC/DYF/DYG/DYC at every latitude, up to the
    two radii's ratio 6371/6370 and the float32 rounding of the degree coordinates."""
    g = isomip.grid
    assert g.spherical
    ratio = ICENAV_RADIUS_M / MITGCM_RSPHERE_M
    # float32 degrees: an ulp of 80 deg is 7.6e-6 deg, 7.6e-5 of a 0.1 deg step; 0.3 deg steps in
    # longitude (< 16 deg) lose only ~3e-6.
    rtol_x, rtol_y = 1.5e-5, 1.0e-4
    dxf, dxg, dxc = (read_raw(isomip_dir, n) for n in ("DXF", "DXG", "DXC"))
    dyf, dyg, dyc = (read_raw(isomip_dir, n) for n in ("DYF", "DYG", "DYC"))
    at_centres = g.metric_factors(0.0, g.yc)[0][:, None]
    at_south_faces = g.metric_factors(0.0, g.yg)[0][:, None]
    width = g.cell_dx[None, :]
    np.testing.assert_allclose(width / at_centres / ratio, dxf, rtol=rtol_x)
    np.testing.assert_allclose(width / at_south_faces / ratio, dxg, rtol=rtol_x)
    # centre-to-centre distances along the centre latitude (column 0's DXC spans the wrap)
    np.testing.assert_allclose(np.diff(g.xc)[None, :] / at_centres / ratio, dxc[:, 1:],
                               rtol=rtol_x)
    height = np.broadcast_to(g.cell_dy[:, None], dyf.shape)
    np.testing.assert_allclose(height / ratio, dyf, rtol=rtol_y)
    np.testing.assert_allclose(height / ratio, dyg, rtol=rtol_y)
    np.testing.assert_allclose(np.broadcast_to(np.diff(g.yc)[:, None], dyc[1:].shape) / ratio,
                               dyc[1:], rtol=rtol_y)
    # a few latitudes by hand: DXF = R cos(lat) * 0.3 deg (README: 5.79 km at 80 S, 11.35 at 70)
    for j in (1, 25, 50, 75, 99):
        lat = read_raw(isomip_dir, "YC")[j, 0]
        expected = MITGCM_RSPHERE_M * np.cos(np.radians(lat)) * np.radians(0.3)
        assert g.cell_dx[0] / g.metric_factors(0.0, g.yc[j])[0] / ratio == pytest.approx(expected,
                                                                                rel=rtol_x)


def test_isomip_navigable_volume_matches_rac(isomip: Cavity, isomip_dir: Path) -> None:
    """icenav's wet volume (local areas / metric factor) equals sum(hFacC * drF * RAC) of the
    model, up to the radius ratio squared (README: 2.92e14 m^3)."""
    hfac, drf, rac = (read_raw(isomip_dir, n) for n in ("hFacC", "DRF", "RAC"))
    model_volume = np.einsum("kji,k,ji->", hfac, drf.ravel(), rac)
    assert model_volume == pytest.approx(2.92e14, rel=5e-3)
    ratio = ICENAV_RADIUS_M / MITGCM_RSPHERE_M
    assert isomip.geometry.navigable_volume() / ratio**2 == pytest.approx(model_volume,
                                                                         rel=5e-5)


# ----------------------------------------------------------------------------- 2. start, zones
def raw_strongest_inflow(folder: Path, sample_fraction: float
                         ) -> list[tuple[float, float, float, float]]:
    """Every ice-front face and open level, (inflow m/s, x, y, z), strongest first, from the
    raw files: faces between an ice-covered water column (rSurfC < 0) and an open-water column
    (rSurfC = 0), velocity toward the ice averaged over the planner's snapshot subsample."""
    hfac_c, hfac_w, hfac_s = (read_raw(folder, n) for n in ("hFacC", "hFacW", "hFacS"))
    r_surf = read_raw(folder, "rSurfC")
    xc, xg = read_raw(folder, "XC")[0], read_raw(folder, "XG")[0]
    yc, yg = read_raw(folder, "YC")[:, 0], read_raw(folder, "YG")[:, 0]
    zc = read_raw(folder, "RC").ravel()
    wet = (hfac_c > 0).any(axis=0)
    ice = wet & (r_surf < 0)
    sea = wet & ~ice
    iterations = snapshot_iterations(folder, "U")
    assert iterations == snapshot_iterations(folder, "V")
    chosen = [iterations[k] for k in evenly_spaced(len(iterations), sample_fraction)]
    u = np.mean([read_raw(folder, f"U.{it:010d}") for it in chosen], axis=0)
    v = np.mean([read_raw(folder, f"V.{it:010d}") for it in chosen], axis=0)
    ny, nx = wet.shape
    rows = []
    for j, i in np.argwhere(ice & neighbour_any(sea)):
        faces = []
        if i > 0 and sea[j, i - 1]:
            faces.append((u[:, j, i], hfac_w[:, j, i], xg[i], yc[j]))
        if i + 1 < nx and sea[j, i + 1]:
            faces.append((-u[:, j, i + 1], hfac_w[:, j, i + 1], xg[i + 1], yc[j]))
        if j > 0 and sea[j - 1, i]:
            faces.append((v[:, j, i], hfac_s[:, j, i], xc[i], yg[j]))
        if j + 1 < ny and sea[j + 1, i]:
            faces.append((-v[:, j + 1, i], hfac_s[:, j + 1, i], xc[i], yg[j + 1]))
        for inflow, hfac, x, y in faces:
            rows += [(float(inflow[k]), float(x), float(y), float(zc[k]))
                     for k in np.flatnonzero(hfac > 0)]
    return sorted(rows, key=lambda r: -r[0])


def raw_navigable(folder: Path, x: float, y: float, z: float) -> bool:
    """Navigable as geometry.py documents it, from the raw files: inside the outer cell centres,
    the four surrounding columns wet, z between the bilinear ice base (rSurfC) and sea bed
    (rLowC)."""
    xc, yc = read_raw(folder, "XC")[0], read_raw(folder, "YC")[:, 0]
    wet = (read_raw(folder, "hFacC") > 0).any(axis=0)
    if not (xc[0] <= x <= xc[-1] and yc[0] <= y <= yc[-1]):
        return False
    i = int(np.clip(np.searchsorted(xc, x, side="right") - 1, 0, xc.size - 2))
    j = int(np.clip(np.searchsorted(yc, y, side="right") - 1, 0, yc.size - 2))
    if not wet[j:j + 2, i:i + 2].all():
        return False
    fx = (x - xc[i]) / (xc[i + 1] - xc[i])
    fy = (y - yc[j]) / (yc[j + 1] - yc[j])
    weights = np.array([[(1 - fx) * (1 - fy), fx * (1 - fy)], [(1 - fx) * fy, fx * fy]])
    ceiling = float((weights * read_raw(folder, "rSurfC")[j:j + 2, i:i + 2]).sum())
    floor = float((weights * read_raw(folder, "rLowC")[j:j + 2, i:i + 2]).sum())
    return floor - 1e-3 <= z <= ceiling + 1e-3


def test_piglike_automatic_start_is_the_strongest_raw_inflow(piglike: Cavity,
                                                            piglike_dir: Path) -> None:
    planner = PlannerConfig()
    regions = default_regions(piglike.geometry, planner)
    (x, y, z), text = choose_start(piglike, regions, planner.sample_fraction)
    ranked = raw_strongest_inflow(piglike_dir, planner.sample_fraction)
    expected = next(r for r in ranked if r[0] > 0 and raw_navigable(piglike_dir, *r[1:]))
    speed, ex, ey, ez = expected
    assert (x, y, z) == pytest.approx((ex, ey, ez), abs=1e-6)
    assert f"({speed * 100:.2f} cm/s" in text
    # the geography of the README: the ice front is x = 20 km, the inflow is at depth (lower
    # half of the water column there) and points into the cavity (+x)
    assert x == pytest.approx(20_000.0)
    r_low = read_raw(piglike_dir, "rLowC")
    r_surf = read_raw(piglike_dir, "rSurfC")
    j = int(np.argmin(np.abs(read_raw(piglike_dir, "YC")[:, 0] - y)))
    i = int(np.argmin(np.abs(read_raw(piglike_dir, "XC")[0] - (x + 1000.0))))  # the ice column
    assert z < 0.5 * (r_surf[j, i] + r_low[j, i])
    assert speed > 0.01  # m/s: a real inflow, not round-off


def test_isomip_has_no_automatic_start(isomip: Cavity, isomip_dir: Path) -> None:
    """Every isomip water column is under ice (README: no open ocean, no ice front), so there
    is no inflow face and choose_start must refuse, asking for a release point."""
    wet = (read_raw(isomip_dir, "hFacC") > 0).any(axis=0)
    assert (read_raw(isomip_dir, "rSurfC")[wet] < 0).all()
    assert raw_strongest_inflow(isomip_dir, 0.2) == []
    planner = PlannerConfig()
    with pytest.raises(MissionError, match="no ice front"):
        choose_start(isomip, default_regions(isomip.geometry, planner), planner.sample_fraction)


def raw_distance_km(xc: np.ndarray, yc: np.ndarray, feature: np.ndarray) -> np.ndarray:
    """(ny, nx) distance from every column centre to the nearest feature centre, km."""
    yy, xx = np.meshgrid(yc, xc, indexing="ij")
    fx, fy = xx[feature], yy[feature]
    d2 = (xx[..., None] - fx) ** 2 + (yy[..., None] - fy) ** 2
    return np.sqrt(d2.min(axis=-1)) / 1000.0


def test_piglike_grounding_zone_follows_its_documented_rule(piglike: Cavity,
                                                           piglike_dir: Path) -> None:
    """The zone is the water within grounding_zone_km of the ice-covered columns next to a dry
    column whose draft (-rSurfC) lies in the deepest quarter of the range of those columns'
    drafts and whose water column (Depth) is at most a quarter of the thickest under ice (or
    within one level of the thinnest of those deep columns), as geometry.py/regions.py
    promise, recomputed from the raw Depth, rSurfC, hFacC and DRF."""
    planner = PlannerConfig()
    (zone,) = default_regions(piglike.geometry, planner)
    hfac = read_raw(piglike_dir, "hFacC")
    depth, r_surf = read_raw(piglike_dir, "Depth"), read_raw(piglike_dir, "rSurfC")
    xc, yc = read_raw(piglike_dir, "XC")[0], read_raw(piglike_dir, "YC")[:, 0]
    wet = (hfac > 0).any(axis=0)
    ice = wet & (r_surf < 0)
    np.testing.assert_allclose(piglike.geometry.thickness, depth, atol=1e-3)
    wall = ice & neighbour_any(~wet)
    draft = -r_surf
    deep = wall & (draft >= draft[wall].max() - 0.25 * np.ptp(draft[wall]))
    limit = max(0.25 * depth[ice].max(), depth[deep].min() + read_raw(piglike_dir, "DRF").max())
    feature = deep & (depth <= limit)
    expected = wet & (raw_distance_km(xc, yc, feature) <= planner.grounding_zone_km)
    np.testing.assert_array_equal(zone_columns(zone, piglike.geometry.wet), expected)
    # every column at the grounding line itself (the last wet column, x = 93 km) is in it
    last = np.flatnonzero(xc == 93_000.0)
    assert expected[:, last][wet[:, last]].all()


def test_piglike_grounding_zone_lies_at_the_grounding_line(piglike: Cavity,
                                                          piglike_dir: Path) -> None:
    """README known answer: the grounding line is x = 94 km straight across (the water column
    thins to 60 m at the last wet column, x = 93 km, beyond is solid). The default zone (5 km)
    must hold the water within 5 km of it and nothing farther than 5 km plus two cells (the
    thin corner columns along the side wall next to it) from it."""
    planner = PlannerConfig()
    (zone,) = default_regions(piglike.geometry, planner)
    xc = read_raw(piglike_dir, "XC")[0]
    wet = (read_raw(piglike_dir, "hFacC") > 0).any(axis=0)
    depth = read_raw(piglike_dir, "Depth")
    last_wet_x = xc[wet.any(axis=0)].max()
    assert last_wet_x == 93_000.0
    last = xc == last_wet_x
    assert depth[:, last][wet[:, last]].max() == pytest.approx(60.0)
    grounding_line_x = last_wet_x + 1000.0  # the east face of the last wet column
    limit_m = planner.grounding_zone_km * 1000.0
    got = zone_columns(zone, piglike.geometry.wet)
    assert got[wet & (grounding_line_x - xc <= limit_m)[None, :]].all()
    farthest_m = grounding_line_x - xc[np.nonzero(got)[1]].min()
    assert farthest_m <= limit_m + 2 * 2000.0, f"zone reaches {farthest_m / 1000:g} km away"


def test_isomip_grounding_zone_is_the_deep_southern_wall(isomip: Cavity,
                                                        isomip_dir: Path) -> None:
    """isomip has no sloping grounding line (thinnest water column 218.75 m of 700 m); the
    fallback is the ice-covered wall columns whose draft is within one level (30 m) of the
    deepest, recomputed from the raw rSurfC. README: the southern wall at 79.9 S plays the
    grounding-line role, so the zone holds the whole first water row."""
    planner = PlannerConfig()
    (zone,) = default_regions(isomip.geometry, planner)
    assert "no sloping grounding line" in zone.description
    hfac, r_surf = read_raw(isomip_dir, "hFacC"), read_raw(isomip_dir, "rSurfC")
    depth = read_raw(isomip_dir, "Depth")
    wet = (hfac > 0).any(axis=0)
    ice = wet & (r_surf < 0)
    wall = ice & neighbour_any(~wet)
    assert not (wall & (depth <= 0.25 * depth[ice].max())).any()  # no thin wall column
    draft = np.where(wall, r_surf, np.inf)
    feature = wall & (draft <= draft.min() + read_raw(isomip_dir, "DRF").max())
    assert draft.min() == pytest.approx(-681.25)
    # distances in icenav's local metres (projected x), so compute them there: the columns of
    # the feature are one row of 11.1 km cells, so the 5 km zone is the feature itself
    g = isomip.grid
    yy, xx = np.meshgrid(g.yc, g.xc, indexing="ij")
    d2 = (xx[..., None] - xx[feature]) ** 2 + (yy[..., None] - yy[feature]) ** 2
    expected = wet & (np.sqrt(d2.min(axis=-1)) <= planner.grounding_zone_km * 1000.0)
    got = zone_columns(zone, isomip.geometry.wet)
    np.testing.assert_array_equal(got, expected)
    first_row = int(np.flatnonzero(wet.any(axis=1))[0])
    assert read_raw(isomip_dir, "YC")[first_row, 0] == pytest.approx(-79.85, abs=1e-4)
    assert got[first_row, wet[first_row]].all()
    assert not got[first_row + 3:].any()  # nothing farther north than 79.65 S


# ----------------------------------------------------------------------------- 3. lazy == loaded
def pipeline(cavity: Cavity) -> tuple:
    """Flow statistics -> solved MDP policy -> 4 rollouts on a coarse lattice."""
    planner = PlannerConfig(stride_xy_m=4000.0, stride_z_m=60.0, sample_fraction=0.5,
                            tolerance=1e-3)
    vehicle = VehicleConfig()
    experiment = ExperimentConfig(rollouts=4, horizon_days=1.0, seed=11)
    regions = default_regions(cavity.geometry, planner)
    lattice = Lattice.for_planner(cavity.geometry, regions, planner, vehicle)
    start, _ = choose_start(cavity, regions, planner.sample_fraction)
    stats = FlowStatistics.compute(lattice, cavity.flow, planner.sample_fraction,
                                   progress=False)
    store = plan(cavity, lattice, planner, vehicle, flow_statistics=stats,
                 progress=False).store
    rollouts = simulate(cavity, MDPController(store), start_xyz=start, n=experiment.rollouts,
                        regions=regions, vehicle=vehicle, planner=planner,
                        experiment=experiment, progress=False)
    return start, stats, store, rollouts


@pytest.mark.slow
def test_lazy_record_pipeline_equals_loaded_record(piglike_dir: Path) -> None:
    iterations = snapshot_iterations(piglike_dir, "U")[:8]  # 42 hours, 6-hourly
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        lazy = open_mitgcm(piglike_dir, delta_t=PIGLIKE_DELTA_T, iters=iterations)
    assert all(lazy.dataset[n].chunks is not None for n in ("U", "V", "W"))
    loaded_ds = lazy.dataset.compute()  # a loaded copy; the lazy one stays lazy
    assert all(loaded_ds[n].chunks is None for n in ("U", "V", "W"))
    assert lazy.dataset["U"].chunks is not None
    loaded = Cavity(loaded_ds, cyclic=False)
    # the loaded record is the raw files, bit for bit
    np.testing.assert_array_equal(loaded_ds["U"].isel(time=3).values,
                                  read_raw(piglike_dir, f"U.{iterations[3]:010d}"))

    a, b = pipeline(lazy), pipeline(loaded)
    assert a[0] == b[0]
    for name in ("u", "v", "snapshot_index", "snapshot_time"):
        np.testing.assert_array_equal(getattr(a[1], name), getattr(b[1], name))
    assert a[1].n_samples == 4
    np.testing.assert_array_equal(a[2].value, b[2].value)
    np.testing.assert_array_equal(a[2].action, b[2].action)
    assert a[2].array_hash == b[2].array_hash
    ra, rb = a[3], b[3]
    for name in ("status", "start_time_s", "end_time_s", "arrival_time_s", "region_index",
                 "energy_j", "track_x", "track_y", "track_z", "track_target_z"):
        np.testing.assert_array_equal(getattr(ra, name), getattr(rb, name), err_msg=name)
    moved = np.nanmax(np.hypot(ra.track_x - ra.track_x[:, :1], ra.track_y - ra.track_y[:, :1]))
    assert moved > 100.0  # the vehicles went somewhere: the comparison is not vacuous


# ----------------------------------------------------------------------------- 4. MC vs exact
def sample_returns(problem, action: np.ndarray, starts: np.ndarray, n: int,
                   rng: np.random.Generator, max_steps: int = 400) -> np.ndarray:
    """(len(starts), n) discounted returns sampled from the MDP as planning/mdp.py defines it:
    from state s the vehicle takes level a = action[s] and pays r = -e_h - a_b max(z_a - z, 0);
    a flow sample k is drawn (each 1/K); s' = (x + u_k d, y + v_k d, z_a); outside the lattice
    or not navigable -> failure; else one of the 4 vertices of its lattice cell is drawn with
    the inverse-distance weights; a STATE vertex continues, an END vertex pays its reward and an
    OUTSIDE vertex the failure's worth, both discounted like a next-step value."""
    lat, geometry, stats = problem.lattice, problem.geometry, problem.statistics
    planner, vehicle = problem.planner, problem.vehicle
    delta, gamma = planner.decision_period_s, planner.discount
    hotel = vehicle.hotel_power_w * delta / 1000.0 * planner.energy_weight_per_kj
    alpha = vehicle.ascent_energy_j_per_m / 1000.0 * planner.energy_weight_per_kj
    xs, ys, zs = lat.state_positions()
    stride = lat.x[1] - lat.x[0]
    state = np.repeat(starts, n)
    total = np.zeros(state.size)
    factor = np.ones(state.size)
    alive = np.ones(state.size, dtype=bool)
    for _ in range(max_steps):
        live = np.flatnonzero(alive)
        if live.size == 0:
            break
        s = state[live]
        a = action[s]
        total[live] += factor[live] * (-hotel - alpha * np.maximum(lat.z[a] - zs[s], 0.0))
        factor[live] *= gamma
        k = rng.integers(stats.n_samples, size=live.size)
        x1 = xs[s] + stats.u[s, k].astype(np.float64) * delta
        y1 = ys[s] + stats.v[s, k].astype(np.float64) * delta
        inside = (x1 >= lat.x[0]) & (x1 <= lat.x[-1]) & (y1 >= lat.y[0]) & (y1 <= lat.y[-1])
        ok = inside & geometry.navigable(x1, y1, lat.z[a])
        i = np.clip(np.floor((x1 - lat.x[0]) / stride), 0, lat.x.size - 2).astype(int)
        j = np.clip(np.floor((y1 - lat.y[0]) / stride), 0, lat.y.size - 2).astype(int)
        vi = i[:, None] + np.array([0, 1, 0, 1])
        vj = j[:, None] + np.array([0, 0, 1, 1])
        dist = np.hypot(x1[:, None] - lat.x[vi], y1[:, None] - lat.y[vj])
        on_vertex = dist.min(axis=1) <= 1e-9 * stride
        inverse = 1.0 / np.where(on_vertex[:, None], 1.0, dist)
        weights = np.where(on_vertex[:, None], dist == dist.min(axis=1, keepdims=True),
                           inverse / inverse.sum(axis=1, keepdims=True))
        pick = (rng.random(live.size)[:, None] > np.cumsum(weights, axis=1)).sum(axis=1)
        pick = np.minimum(pick, 3)
        ti, tj = vi[np.arange(live.size), pick], vj[np.arange(live.size), pick]
        kind = np.where(ok, lat.kind[a, tj, ti], NodeKind.OUTSIDE)
        lump = np.where(kind == NodeKind.END,
                        lat.region_rewards[np.maximum(lat.region[a, tj, ti], 0)],
                        failure_worth(planner, vehicle))
        ends = kind != NodeKind.STATE
        total[live[ends]] += factor[live[ends]] * lump[ends]
        alive[live[ends]] = False
        going = live[~ends]
        state[going] = lat.state_index[a[~ends], tj[~ends], ti[~ends]]
    assert not alive.any() or gamma**max_steps < 1e-12
    return total.reshape(starts.size, n)


def test_monte_carlo_return_matches_the_exact_policy_value() -> None:
    problem = random_problem(31, discount=0.9)
    mdp = problem.mdp
    solution = solve(mdp, tolerance=1e-10, max_iterations=10_000)
    assert solution.converged
    p, c = mdp.policy_system(solution.action)
    rewards = mdp.rewards()[np.arange(mdp.n_states), solution.action]
    exact = spla.spsolve(sp.identity(mdp.n_states, format="csc") - mdp.discount * p.tocsc(),
                         rewards + mdp.discount * c)
    np.testing.assert_allclose(solution.value, exact, atol=1e-7)
    # start states with the most uncertain outcomes (values between failure and success)
    # six start states spread over the range of values (sure failures to likely successes)
    starts = np.argsort(exact)[np.linspace(0, mdp.n_states - 1, 6).astype(int)]
    returns = sample_returns(problem, solution.action, starts, 4000, np.random.default_rng(5))
    mean = returns.mean(axis=1)
    standard_error = returns.std(axis=1, ddof=1) / np.sqrt(returns.shape[1])
    assert (standard_error > 0).any()  # some start has a random outcome
    np.testing.assert_array_less(np.abs(mean - exact[starts]), 4 * standard_error + 1e-9)
