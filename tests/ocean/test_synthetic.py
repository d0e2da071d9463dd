"""The synthetic Pine-Island-like cavity: every promised property measured from its arrays.

Most tests read the default dataset (generated once per module); the face arrays U, V, W,
hFacW/S/C are used directly, and the geometry comes from ``Geometry`` (ceiling/floor from hFacC
and rSurfC). Transports are in m^3/s, speeds m/s, z negative downward.
"""

from __future__ import annotations

import numpy as np
import pydantic
import pytest
import xarray as xr
from scipy import ndimage

from icenav.config import PlannerConfig, SyntheticConfig
from icenav.ocean.files import save_dataset
from icenav.ocean.geometry import GROUNDING_LINE_THIN_FRACTION, Geometry
from icenav.ocean.grid import CGrid
from icenav.ocean.synthetic import make_synthetic_dataset, synthetic_cavity

SV = 1e6
DAY = 86400.0
SHORT = SyntheticConfig(duration_days=2.0)


@pytest.fixture(scope="module")
def default():
    return make_synthetic_dataset()


@pytest.fixture(scope="module")
def geometry(default):
    return Geometry(CGrid.from_dataset(default), ice_draft=default["rSurfC"].values)


@pytest.fixture(scope="module")
def velocities(default):
    return tuple(default[name].values.astype(np.float64) for name in ("U", "V", "W"))


# ------------------------------------------------------------------------ helpers
def face_weights(hfac: np.ndarray, drf: np.ndarray) -> np.ndarray:
    """Open thickness hFac·drF of each face level, m."""
    return hfac * drf[:, None, None]


def upper_half(weights: np.ndarray) -> np.ndarray:
    """Levels whose wet part lies in the half of the face's water column nearer the ice."""
    depth = np.cumsum(weights, axis=0) - 0.5 * weights
    total = weights.sum(axis=0)
    return (weights > 0) & (depth < 0.5 * total)


def layer_mean(u_column: np.ndarray, weights: np.ndarray, levels: np.ndarray) -> float:
    """Thickness-weighted mean of a face's U over the chosen levels, m/s."""
    return float((u_column * weights)[levels].sum() / weights[levels].sum())


def depth_integrated(ds, u, v):
    """Face transports (..., ny, nx) of velocities U, V (..., nz, ny, nx), m^3/s."""
    drf, cell = ds["drF"].values, float(ds["XG"][1] - ds["XG"][0])
    fu = (u * face_weights(ds["hFacW"].values, drf)).sum(axis=-3) * cell
    fv = (v * face_weights(ds["hFacS"].values, drf)).sum(axis=-3) * cell
    return fu, fv


def centre_velocities(u, v):
    """U, V averaged from the faces to the cell centres (east/north face of the edge cells: 0)."""
    east = np.concatenate([u[..., 1:], np.zeros_like(u[..., :1])], axis=-1)
    north = np.concatenate([v[..., 1:, :], np.zeros_like(v[..., :1, :])], axis=-2)
    return 0.5 * (u + east), 0.5 * (v + north)


def mid_depth_series(ds, geometry, u, v):
    """(time, points) centre U, V at the level nearest mid-water-column of every ice column."""
    uc, vc = centre_velocities(u, v)
    middle = 0.5 * (geometry.ceiling + geometry.floor)
    level = np.argmin(np.abs(ds["Z"].values[:, None, None] - middle[None]), axis=0)
    j, i = np.nonzero(geometry.ice)
    return uc[:, level[j, i], j, i], vc[:, level[j, i], j, i]


def divergence_residual(ds, u, v, w):
    """Per cell (time, nz, ny, nx): net outflow through the six faces, and Σ |face flux|."""
    drf, cell = ds["drF"].values, float(ds["XG"][1] - ds["XG"][0])
    fx = u * face_weights(ds["hFacW"].values, drf) * cell
    fy = v * face_weights(ds["hFacS"].values, drf) * cell
    fz = w * cell * cell
    east = np.concatenate([fx[..., 1:], np.zeros_like(fx[..., :1])], axis=-1)
    north = np.concatenate([fy[..., 1:, :], np.zeros_like(fy[..., :1, :])], axis=-2)
    bottom = np.concatenate([fz[:, 1:], np.zeros_like(fz[:, :1])], axis=1)
    net = east - fx + north - fy + fz - bottom
    magnitude = np.abs(east) + np.abs(fx) + np.abs(north) + np.abs(fy) + np.abs(fz) + np.abs(bottom)
    return net, magnitude


def low_pass(series: np.ndarray, dt: float, cutoff_per_day: float) -> np.ndarray:
    spectrum = np.fft.rfft(series, axis=0)
    spectrum[np.fft.rfftfreq(series.shape[0], dt) * DAY > cutoff_per_day] = 0
    return np.fft.irfft(spectrum, n=series.shape[0], axis=0)


def cyclic_autocorrelation(series: np.ndarray, lag: int) -> np.ndarray:
    return (series * np.roll(series, -lag, axis=0)).mean(axis=0) / (series**2).mean(axis=0)


# ------------------------------------------------------------------------ dataset and size
def test_dataset_follows_the_data_model(default):
    cfg = SyntheticConfig()
    assert default.attrs["icenav_geometry"] == "cartesian"
    assert default.attrs["icenav_cyclic"] == 1
    assert default.attrs["icenav_source"] == "synthetic:seed=0"
    assert SyntheticConfig.model_validate_json(default.attrs["synthetic_config"]) == cfg
    assert default["U"].dims == ("time", "Z", "YC", "XG")
    assert default["V"].dims == ("time", "Z", "YG", "XC")
    assert default["W"].dims == ("time", "Zl", "YC", "XC")
    assert all(default[n].dtype == np.float32 for n in ("U", "V", "W"))
    times = default["time"].values
    assert times.dtype == np.float64 and times[0] == 0.0
    np.testing.assert_allclose(np.diff(times), cfg.snapshot_interval_s)
    assert times.size == 60 * 8 and np.diff(times).max() <= 3 * 3600
    assert default.attrs["synthetic_record_period_s"] == times.size * cfg.snapshot_interval_s
    grid = CGrid.from_dataset(default)
    assert grid.shape == (37, 24, 40)
    np.testing.assert_allclose(np.diff(grid.xc), 2000.0)
    assert grid.x_east - grid.xg[0] == 80_000.0 and grid.y_north - grid.yg[0] == 48_000.0
    for name in ("U", "V", "W", "hFacC", "hFacW", "hFacS", "rSurfC"):
        assert np.all(np.isfinite(default[name].values)), name
    # a few hundred MB at most: the default must stay cheap for the whole experiment
    assert default.nbytes < 300e6


# ------------------------------------------------------------------------ geometry
def test_open_shelf_in_front_of_the_ice(default, geometry):
    xc = default["XC"].values
    shelf = geometry.wet & ~geometry.ice
    main_rows = np.nonzero(geometry.ice.sum(axis=1) > 20)[0]
    front = np.argmax(geometry.ice[main_rows], axis=1)
    assert np.all(front == front[0]), "the ice front is straight across the main cavity"
    # open water from the west wall up to the ice front, deep enough to tell "swept to sea"
    assert shelf[main_rows, 1:front[0]].all()
    open_depth_m = xc[front[0]] - xc[1]
    assert open_depth_m >= 3 * PlannerConfig().sea_margin_km * 1000.0
    assert np.nonzero(shelf.any(axis=1))[0].size > main_rows.size
    # the shelf has a free surface and a 1000-1100 m deep sea bed
    assert np.all(geometry.ceiling[shelf] == 0.0)
    assert np.all((geometry.floor[shelf] <= -1000.0) & (geometry.floor[shelf] >= -1110.0))
    # dry walls on all four edges
    assert not (geometry.wet[0].any() or geometry.wet[-1].any()
                or geometry.wet[:, 0].any() or geometry.wet[:, -1].any())


def test_ice_draft_deepens_from_front_to_grounding_line(default, geometry):
    draft = -geometry.ceiling
    ice = geometry.ice
    first = np.argmax(ice, axis=1)
    last = ice.shape[1] - 1 - np.argmax(ice[:, ::-1], axis=1)
    main_rows = np.nonzero(ice.any(axis=1) & (last > first + 20))[0]
    jj = main_rows
    front_draft = draft[jj, first[jj]]
    grounding_draft = draft[jj, last[jj]]
    assert np.all((front_draft > 380) & (front_draft < 430))
    assert np.all((grounding_draft > 950) & (grounding_draft < 1050))
    # monotonic deepening along every row of the main cavity
    for j in jj:
        row = draft[j, first[j]:last[j] + 1]
        assert np.all(np.diff(row) > 0), j
    length_km = (default["XC"].values[last[jj]] - default["XC"].values[first[jj]]) / 1000.0
    assert np.all(length_km > 30)


def test_sea_bed_with_ridge_and_saddle(default, geometry):
    xc = default["XC"].values
    floor = -geometry.floor  # depth of the sea bed, m
    ice = geometry.ice
    first = np.argmax(ice, axis=1)
    main_rows = np.nonzero(ice.any(axis=1) & (ice.sum(axis=1) > 20))[0]
    crests, crest_x = [], []
    for j in main_rows:
        row = np.where(ice[j], floor[j], np.nan)
        outer = np.nanmax(row[first[j]:first[j] + 4])  # just inside the ice front
        k = int(np.nanargmin(row))  # shallowest point of the row's sea bed
        crests.append(row[k])
        crest_x.append(xc[k])
        # a transverse ridge: a crest a few hundred metres above the bed on both sides
        behind = np.nanmax(row[k:k + 6])
        assert outer - row[k] > 200 and behind - row[k] > 100, j
        assert 1000 <= outer <= 1110
    crests = np.array(crests)
    assert np.ptp(crest_x) <= 4000.0, "the ridge runs straight across the cavity"
    assert crests.min() < 760
    # the saddle: a gap in the crest at least ~100 m deeper than its shallowest part
    assert crests.max() - crests.min() > 90
    saddle_y = default["YC"].values[main_rows[np.argmax(crests)]]
    assert 10_000 < saddle_y < 32_000
    # the thickest water column under the ridge crest stays above the grounding-line threshold
    thickest = geometry.thickness[ice].max()
    assert (geometry.thickness[ice][floor[ice] < 800]).min() > (
        GROUNDING_LINE_THIN_FRACTION * thickest)


def test_partial_cells_at_ice_base_and_sea_bed(default, geometry):
    hfac = default["hFacC"].values
    wet = hfac > 0
    assert hfac[wet].min() >= SyntheticConfig().h_fac_min - 1e-12
    k_top = np.argmax(wet, axis=0)
    k_bot = wet.shape[0] - 1 - np.argmax(wet[::-1], axis=0)
    jj, ii = np.nonzero(geometry.ice)
    top_partial = hfac[k_top[jj, ii], jj, ii] < 1
    jj, ii = np.nonzero(geometry.wet)
    bottom_partial = hfac[k_bot[jj, ii], jj, ii] < 1
    assert top_partial.mean() > 0.5 and bottom_partial.mean() > 0.5
    # the face fractions are the smaller of their two cells (MITgcm)
    hfac_w, hfac_s = default["hFacW"].values, default["hFacS"].values
    np.testing.assert_array_equal(hfac_w[:, :, 1:], np.minimum(hfac[:, :, 1:], hfac[:, :, :-1]))
    np.testing.assert_array_equal(hfac_s[:, 1:], np.minimum(hfac[:, 1:], hfac[:, :-1]))
    assert not hfac_w[:, :, 0].any() and not hfac_s[:, 0].any()


def test_grounding_line_at_the_far_end(default, geometry):
    xc = default["XC"].values
    gl = geometry.grounding_line
    assert gl.any()
    j, i = np.nonzero(gl)
    last_wet = xc[geometry.wet.any(axis=0)].max()
    assert np.all(xc[i] >= last_wet - 6000.0), "grounding line only at the far end"
    # it runs across the whole main cavity, and the water column there is a few tens of m
    main_rows = np.nonzero(geometry.ice.sum(axis=1) > 20)[0]
    assert set(main_rows) <= set(j)
    last = geometry.wet.shape[1] - 1 - np.argmax(geometry.wet[main_rows, ::-1], axis=1)
    thin = geometry.thickness[main_rows, last]
    assert np.all((thin > 10) & (thin < 80))
    assert np.all(gl[main_rows, last])
    assert not geometry.wet[:, last.max() + 1:].any(), "solid beyond the grounding line"


def test_embayment_is_ice_covered_and_connected(default, geometry):
    cfg = SyntheticConfig()
    xc, yc = default["XC"].values, default["YC"].values
    box = ((xc[None, :] > cfg.embayment_west_x_m) & (xc[None, :] < cfg.embayment_east_x_m)
           & (yc[:, None] > cfg.cavity_north_y_m) & (yc[:, None] < cfg.width_m - cfg.cell_size_m))
    assert box.sum() >= 12
    assert geometry.ice[box].all(), "the embayment is wet and ice-covered"
    # land on both sides of it: it is a side cavity, not part of the open shelf
    north_strip = (yc[:, None] > cfg.cavity_north_y_m) & (xc[None, :] > cfg.ice_front_x_m)
    assert not geometry.wet[north_strip & ~box].any()
    _, count = ndimage.label(geometry.ice)
    assert count == 1, "embayment and main cavity form one ice-covered water body"
    assert geometry.thickness[box].min() > GROUNDING_LINE_THIN_FRACTION * (
        geometry.thickness[geometry.ice].max())


def test_embayment_has_closed_mean_streamlines(default, velocities):
    """A drifter in the depth-averaged mean flow can be trapped: a streamline inside the
    embayment carries a streamfunction value that no point of its mouth has."""
    cfg = SyntheticConfig()
    u, v, _ = velocities
    fu, fv = depth_integrated(default, u.mean(axis=0), v.mean(axis=0))
    ny, nx = fu.shape
    psi = np.zeros((ny + 1, nx + 1))
    psi[1:, :nx] = -np.cumsum(fu, axis=0)  # from ψ = 0 at the south wall
    # the reconstruction is consistent with V: the depth-integrated flow is non-divergent
    np.testing.assert_allclose(psi[:ny, 1:] - psi[:ny, :-1], fv, atol=1e-6 * np.abs(fv).max())
    cell = cfg.cell_size_m
    xg = cell * np.arange(nx + 1)[None, :]
    yg = cell * np.arange(ny + 1)[:, None]
    across = (xg > cfg.embayment_west_x_m) & (xg < cfg.embayment_east_x_m)
    inside = across & (yg > cfg.cavity_north_y_m + 1.0)
    mouth = across & (np.abs(yg - cfg.cavity_north_y_m) < 1.0)
    assert psi[inside].max() > psi[mouth].max() + 0.005 * SV


# ------------------------------------------------------------------------ C-grid consistency
def test_closed_faces_carry_no_flow(default, velocities):
    u, v, w = velocities
    assert not u[:, default["hFacW"].values == 0].any()
    assert not v[:, default["hFacS"].values == 0].any()
    wet = default["hFacC"].values > 0
    between_wet = np.zeros_like(wet)
    between_wet[1:] = wet[1:] & wet[:-1]
    assert not w[:, ~between_wet].any()
    assert np.abs(u).max() > 0 and np.abs(v).max() > 0 and np.abs(w).max() > 0


def test_w_vanishes_at_ice_base_and_sea_bed(default, velocities):
    _, _, w = velocities
    wet = default["hFacC"].values > 0
    nz = wet.shape[0]
    columns = wet.any(axis=0)
    jj, ii = np.nonzero(columns)
    k_top = np.argmax(wet, axis=0)[jj, ii]
    k_bot = nz - 1 - np.argmax(wet[::-1], axis=0)[jj, ii]
    assert np.all(w[:, k_top, jj, ii] == 0.0), "no flow through the ice base / sea surface"
    above_bed = k_bot + 1 < nz
    assert np.all(w[:, k_bot[above_bed] + 1, jj[above_bed], ii[above_bed]] == 0.0)
    # and W is genuinely non-zero inside the water column
    assert np.abs(w[:, k_top + 1, jj, ii]).max() > 1e-4


@pytest.mark.slow
def test_discrete_divergence_vanishes_in_every_cell(default, velocities):
    net, magnitude = divergence_residual(default, *velocities)
    assert magnitude.max() > 1e3
    # relative to each cell's own face fluxes (float32 storage: ~6e-8 per flux); cells whose
    # faces are all closed (a partial cell under a shallower ice base than its neighbours')
    # carry only rounding noise, measured against the largest flux
    tiny = 1e-9 * magnitude.max()
    assert np.all(np.abs(net) <= 1e-6 * magnitude + tiny)
    assert np.abs(net[magnitude > tiny]).max() < 1e-6 * magnitude.max()


@pytest.mark.parametrize("config", [
    SyntheticConfig(duration_days=2.0, dtype="float64"),
    SyntheticConfig(duration_days=1.5, dtype="float64", cell_size_m=1000.0, seed=7),
    SyntheticConfig(duration_days=1.0, dtype="float64", levels=45, level_thickness_m=25.0,
                    h_fac_min=0.1),
], ids=["2km", "1km", "25m-levels"])
def test_divergence_exact_to_rounding_in_float64(config):
    ds = make_synthetic_dataset(config)
    u, v, w = (ds[n].values for n in ("U", "V", "W"))
    assert u.dtype == np.float64
    net, magnitude = divergence_residual(ds, u, v, w)
    assert np.abs(net).max() < 1e-12 * magnitude.max()
    geometry = Geometry(CGrid.from_dataset(ds), ice_draft=ds["rSurfC"].values)
    assert geometry.grounding_line.any()
    assert (ds["hFacC"].values[ds["hFacC"].values > 0] >= config.h_fac_min - 1e-12).all()


# ------------------------------------------------------------------------ the flow's physics
def test_speeds_like_the_piglike_run(default, velocities):
    u, v, _ = velocities
    uc, vc = centre_velocities(u, v)
    speed = np.hypot(uc, vc)[:, default["hFacC"].values > 0]
    assert 0.015 < np.median(speed) < 0.06
    assert 0.10 < speed.max() < 0.45
    assert np.percentile(speed, 99) < 0.25


def test_overturning_toward_grounding_line_at_depth(default, velocities):
    u, _, _ = velocities
    mean_u = u.mean(axis=0)
    weights = face_weights(default["hFacW"].values, default["drF"].values)
    upper = upper_half(weights)
    cell = SyntheticConfig().cell_size_m
    xg = default["XG"].values
    for x_km in (24, 30, 40, 50, 60, 70, 72):
        i = int(np.argmin(np.abs(xg - 1000.0 * x_km)))
        flux = mean_u[:, :, i] * weights[:, :, i] * cell
        upper_sv = flux[upper[:, :, i]].sum() / SV
        lower_sv = flux[~upper[:, :, i] & (weights[:, :, i] > 0)].sum() / SV
        assert lower_sv > 0.001 and upper_sv < -0.001, (x_km, lower_sv, upper_sv)
        # a closed section: what goes in at depth comes out near the ice
        assert abs(lower_sv + upper_sv) < 0.1 * lower_sv
    # near the front the overturning is of the piglike order (0.03-0.06 Sv) to a few times it
    # (Pine Island's melt implies ~0.1-0.3 Sv)
    i = int(np.argmin(np.abs(xg - 30_000.0)))
    flux = mean_u[:, :, i] * weights[:, :, i] * cell
    assert 0.02 < flux[~upper[:, :, i] & (weights[:, :, i] > 0)].sum() / SV < 0.3


def test_deep_inflow_keeps_its_speed_into_the_grounding_zone(default, geometry, velocities):
    """The inflow's transport falls with the thinning water column, its speed does not: the
    thickness-weighted mean U of the lower half of each main-cavity section stays a good
    fraction of its outer-cavity value up to 4 km from the grounding line."""
    u, _, _ = velocities
    mean_u = u.mean(axis=0)
    weights = face_weights(default["hFacW"].values, default["drF"].values)
    lower = ~upper_half(weights) & (weights > 0)
    main = (default["YC"].values < SyntheticConfig().cavity_north_y_m)[None, :]
    xg, cell = default["XG"].values, SyntheticConfig().cell_size_m
    last_wet = default["XC"].values[geometry.wet.any(axis=0)].max()
    speed, transport = {}, {}
    for x_km in (30, 50, 70, 72):
        i = int(np.argmin(np.abs(xg - 1000.0 * x_km)))
        levels = lower[:, :, i] & main
        speed[x_km] = (mean_u[:, :, i] * weights[:, :, i])[levels].sum() / weights[:, :, i][
            levels].sum()
        transport[x_km] = (mean_u[:, :, i] * weights[:, :, i] * cell)[levels].sum() / SV
    assert last_wet - 72_000.0 <= 4000.0, "x = 72 km is inside the grounding zone"
    for x_km in (50, 70, 72):
        assert speed[x_km] > max(0.5 * speed[30], 0.005), (x_km, speed)
    assert transport[72] < 0.2 * transport[30], transport


def test_overturning_dominates_the_mean_flow_under_the_shelf(default, geometry, velocities):
    """Depth choice matters: over the ice-covered columns the time-mean flow of the lower half
    of the water column differs from that of the upper half by more than the depth-mean
    (barotropic) flow itself, in the median column."""
    u, v, _ = velocities
    uc, vc = centre_velocities(u.mean(axis=0), v.mean(axis=0))
    weights = face_weights(default["hFacC"].values, default["drF"].values)
    upper = upper_half(weights)
    lower = ~upper & (weights > 0)

    def layer(field, levels):
        w = weights * levels
        return (field * w).sum(axis=0) / np.where(levels.any(axis=0), w.sum(axis=0), 1.0)

    ice = geometry.ice
    shear = np.hypot(layer(uc, lower) - layer(uc, upper), layer(vc, lower) - layer(vc, upper))
    depth_mean = np.hypot(layer(uc, weights > 0), layer(vc, weights > 0))
    assert np.median(shear[ice]) > np.median(depth_mean[ice])
    assert np.median(shear[ice]) > 0.01


def test_outflow_hugs_the_wall_on_its_left(default, velocities):
    """Southern Hemisphere: the upper-layer outflow (toward −x) keeps the wall on its left,
    i.e. it runs along the southern (y = 0) wall; the inflow runs along the northern wall.
    Both boundary currents are layered: the water beneath the outflow and above the inflow
    moves at less than a third of their speed."""
    u, _, _ = velocities
    mean_u = u.mean(axis=0)
    weights = face_weights(default["hFacW"].values, default["drF"].values)
    upper = upper_half(weights)
    xg, yc = default["XG"].values, default["YC"].values
    cfg = SyntheticConfig()
    for x_km in (24, 30, 36):
        i = int(np.argmin(np.abs(xg - 1000.0 * x_km)))
        wet_rows = np.nonzero(weights[:, :, i].sum(axis=0) > 0)[0]
        south, north = wet_rows[0], wet_rows[-1]
        assert yc[north] < cfg.cavity_north_y_m
        south_upper = layer_mean(mean_u[:, south, i], weights[:, south, i], upper[:, south, i])
        lower = ~upper[:, north, i] & (weights[:, north, i] > 0)
        north_lower = layer_mean(mean_u[:, north, i], weights[:, north, i], lower)
        middle = wet_rows[wet_rows.size // 2]
        middle_speed = abs(layer_mean(mean_u[:, middle, i], weights[:, middle, i],
                                      weights[:, middle, i] > 0))
        assert south_upper < -0.03, "outflow along the southern wall"
        assert north_lower > 0.03, "inflow along the northern wall"
        assert min(-south_upper, north_lower) > 3 * middle_speed, "boundary currents"
        south_lower = layer_mean(mean_u[:, south, i], weights[:, south, i],
                                 ~upper[:, south, i] & (weights[:, south, i] > 0))
        north_upper = layer_mean(mean_u[:, north, i], weights[:, north, i], upper[:, north, i])
        assert abs(south_lower) < -south_upper / 3, "a nearly still deep layer under the outflow"
        assert abs(north_upper) < north_lower / 3, "a nearly still upper layer over the inflow"


def test_hemisphere_sets_the_sense_of_the_gyre():
    south = make_synthetic_dataset(SHORT)
    north = make_synthetic_dataset(SHORT.model_copy(update={"coriolis_parameter_s": 1.4e-4}))
    i = int(np.argmin(np.abs(south["XG"].values - 30_000.0)))
    for ds, sign in ((south, -1), (north, +1)):
        fu, _ = depth_integrated(ds, ds["U"].values.astype(float).mean(axis=0),
                                 ds["V"].values.astype(float).mean(axis=0))
        south_wall = np.nonzero(fu[:, i])[0][0]
        assert np.sign(fu[south_wall, i]) == sign


def test_mean_transport_follows_thickness_contours(default, geometry, velocities):
    """Away from the walls the time-mean depth-integrated transport runs along contours of
    water-column thickness (f/h with constant f): its angle to ∇h is near 90°."""
    u, v, _ = velocities
    fu, fv = depth_integrated(default, u.mean(axis=0), v.mean(axis=0))
    tu, tv = centre_velocities(fu, fv)
    cell = SyntheticConfig().cell_size_m
    dh_dy, dh_dx = np.gradient(geometry.thickness, cell)
    wall_distance = ndimage.distance_transform_edt(geometry.wet) * cell
    near_front = ndimage.binary_dilation(geometry.ice_front)
    gradient, transport = np.hypot(dh_dx, dh_dy), np.hypot(tu, tv)
    select = (geometry.ice & ~near_front & (wall_distance > 8000.0) & (gradient > 2e-3)
              & (transport > 1e-3 * transport.max()))
    assert select.sum() > 50
    cosine = np.abs(tu * dh_dx + tv * dh_dy)[select] / (gradient * transport)[select]
    assert np.median(cosine) < 0.15  # random directions would give ~0.64


def test_eddy_variance_comparable_to_mean_at_mid_depth(default, geometry, velocities):
    u, v, _ = velocities
    um, vm = mid_depth_series(default, geometry, u, v)
    ratio = np.sqrt(um.var(axis=0) + vm.var(axis=0)) / np.hypot(um.mean(axis=0), vm.mean(axis=0))
    assert 0.3 < np.median(ratio) < 2.0
    assert 0.2 < np.mean(ratio > 1.0) < 0.8


def test_eddy_decorrelation_time_of_days(default, geometry, velocities):
    u, v, _ = velocities
    um, _ = mid_depth_series(default, geometry, u, v)
    dt = float(default["time"][1] - default["time"][0])
    anomaly = low_pass(um - um.mean(axis=0), dt, cutoff_per_day=1.0)  # tide filtered out
    lags_days = np.arange(0, 15, 0.125)
    correlation = np.array([np.median(cyclic_autocorrelation(anomaly, round(d * DAY / dt)))
                            for d in lags_days])
    efolding = lags_days[np.argmax(correlation < np.exp(-1))]
    assert 2.0 <= efolding <= 5.0
    assert correlation[lags_days == 1.0] > 0.6
    assert abs(correlation[lags_days == 10.0]) < 0.25


def test_semidiurnal_tidal_peak(default, geometry, velocities):
    u, v, _ = velocities
    um, _ = mid_depth_series(default, geometry, u, v)
    dt = float(default["time"][1] - default["time"][0])
    power = (np.abs(np.fft.rfft(um - um.mean(axis=0), axis=0)) ** 2).mean(axis=1)
    freqs = np.fft.rfftfreq(um.shape[0], dt)
    sub_daily = freqs * DAY > 1.2
    peak = np.nonzero(sub_daily)[0][np.argmax(power[sub_daily])]
    assert 12.0 < 1 / freqs[peak] / 3600.0 < 12.8
    np.testing.assert_allclose(1 / freqs[peak], default.attrs["synthetic_tide_period_s"])
    neighbours = np.r_[power[peak - 20:peak], power[peak + 1:peak + 21]]
    assert power[peak] > 100 * np.median(neighbours)


def test_record_is_periodic(default, velocities):
    """The record continues smoothly from the last snapshot back to the first.

    At 3-hourly sampling the tide changes every snapshot by as much as two unrelated
    snapshots differ, so it is fitted (least squares at the dataset's tidal period, which
    does not presume periodicity) and removed before the slow (eddy) part is compared."""
    times = default["time"].values
    omega = 2 * np.pi / default.attrs["synthetic_tide_period_s"]
    harmonics = np.column_stack([np.cos(omega * times), np.sin(omega * times)])
    for values in velocities:
        flat = values.reshape(times.size, -1)
        tide_free = flat - harmonics @ np.linalg.lstsq(harmonics, flat, rcond=None)[0]
        steps = np.sqrt((np.diff(flat, axis=0) ** 2).mean(axis=1))
        assert np.sqrt(((flat[0] - flat[-1]) ** 2).mean()) <= steps.max()
        steps = np.sqrt((np.diff(tide_free, axis=0) ** 2).mean(axis=1))
        wrap = np.sqrt(((tide_free[0] - tide_free[-1]) ** 2).mean())
        assert 0.5 * np.median(steps) < wrap < 2.0 * np.median(steps)
        # a record that did not wrap would jump like two snapshots days apart
        days_apart = np.sqrt(((tide_free[0] - tide_free[times.size // 2]) ** 2).mean())
        assert wrap < 0.4 * days_apart


# ------------------------------------------------------------------------ reproducibility
def test_deterministic_for_a_seed():
    first, again = make_synthetic_dataset(SHORT), make_synthetic_dataset(SHORT)
    other = make_synthetic_dataset(SHORT.model_copy(update={"seed": 1}))
    for name in ("U", "V", "W", "hFacC", "rSurfC"):
        np.testing.assert_array_equal(first[name].values, again[name].values)
    np.testing.assert_array_equal(first["hFacC"].values, other["hFacC"].values)
    for name in ("U", "V", "W"):
        assert not np.array_equal(first[name].values, other[name].values)


def test_synthetic_cavity_is_cyclic_with_the_record_period(tmp_path):
    cavity = synthetic_cavity(SHORT)
    assert cavity.flow.cyclic
    assert cavity.flow.period == pytest.approx(2 * DAY)
    assert cavity.geometry.grounding_line.any()
    assert cavity.source == "synthetic:seed=0,duration_days=2.0"
    # the attributes survive NetCDF
    with xr.open_dataset(save_dataset(cavity.dataset, tmp_path / "synthetic.nc")) as saved:
        assert saved.attrs["icenav_cyclic"] == 1
        assert saved.attrs["synthetic_config"] == cavity.dataset.attrs["synthetic_config"]
        np.testing.assert_array_equal(saved["U"].values, cavity.dataset["U"].values)


@pytest.mark.parametrize("change, message", [
    ({"snapshot_interval_s": 4 * 3600.0}, "less than or equal to 10800"),
    ({"duration_days": 1.01}, "whole number"),
    ({"length_m": 81_000.0}, "whole number"),
    ({"ridge_x_m": 10_000.0}, "ice_front_x_m < ridge_x_m"),
    ({"embayment_east_x_m": 70_000.0}, "embayment"),
    ({"levels": 30}, "does not reach the deepest sea bed"),
    ({"ridge_height_m": 600.0}, "ridge crest"),
    ({"coriolis_parameter_s": 0.0}, "non-zero"),
    ({"unknown_key": 1}, "Extra inputs"),
])
def test_bad_configuration_is_rejected(change, message):
    with pytest.raises(pydantic.ValidationError, match=message):
        SyntheticConfig(**change)


# ----------------------------------------------------------------------------- perturbed truths
def test_perturbations_off_leave_the_scenario_as_it_is():
    plain = make_synthetic_dataset(SHORT)
    same = make_synthetic_dataset(SHORT.model_copy(update={"mean_flow_scale": 1.0,
                                                           "geometry_perturbation_m": 0.0}))
    for name in ("U", "V", "W", "hFacC", "rSurfC"):
        np.testing.assert_array_equal(plain[name].values, same[name].values)


def test_the_mean_flow_scale_scales_the_mean_circulation():
    calm = SHORT.model_copy(update={"eddy_speed_m_s": 0.0, "baroclinic_eddy_speed_m_s": 0.0,
                                    "tide_speed_m_s": 0.0})
    full = make_synthetic_dataset(calm)
    weak = make_synthetic_dataset(calm.model_copy(update={"mean_flow_scale": 0.7}))
    for name in ("U", "V", "W"):
        np.testing.assert_allclose(weak[name].values, 0.7 * full[name].values, rtol=1e-5,
                                   atol=1e-9)
    assert np.abs(full["U"].values).max() > 0.01


def test_a_geometry_perturbation_moves_ice_base_and_sea_bed_by_its_amplitude():
    plain = synthetic_cavity(SHORT).geometry
    moved = synthetic_cavity(SHORT.model_copy(update={"geometry_perturbation_m": 40.0})).geometry
    both = plain.wet & moved.wet & plain.ice & moved.ice
    change = np.abs(moved.ceiling - plain.ceiling)[both]
    assert 15.0 < np.sqrt(np.mean(change**2)) < 60.0  # rms ~ 40 m, quantised by the levels
    assert (plain.wet != moved.wet).any()  # navigable water differs
    again = synthetic_cavity(SHORT.model_copy(update={"geometry_perturbation_m": 40.0})).geometry
    np.testing.assert_array_equal(again.ceiling, moved.ceiling)  # seeded


def test_zarr_writer_gives_the_same_record_block_by_block(tmp_path):
    """Written a few snapshots at a time (a 3-snapshot block bound), the Zarr store holds
    bitwise the velocities, geometry and attributes of the in-memory dataset, one snapshot a
    chunk, and opens as a cavity."""
    from icenav.ocean.files import open_cavity
    from icenav.ocean.synthetic import write_synthetic_zarr

    want = make_synthetic_dataset(SHORT)
    snapshot_bytes = 3 * want["U"][0].nbytes
    path = write_synthetic_zarr(tmp_path / "short.zarr", SHORT, block_bytes=3 * snapshot_bytes)
    got = xr.open_zarr(path, consolidated=False)
    assert got["U"].chunks[0] == (1,) * want.sizes["time"]
    for name in ("U", "V", "W", "hFacC", "hFacW", "hFacS", "rSurfC", "drF", "time"):
        assert got[name].dtype == want[name].dtype, name
        assert got[name].values.tobytes() == want[name].values.tobytes(), name
    assert got.attrs == want.attrs
    assert open_cavity(path).flow.times.size == want.sizes["time"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.zarr"]
    with pytest.raises(FileExistsError, match="short.zarr"):
        write_synthetic_zarr(path, SHORT)


def test_a_record_for_disk_may_exceed_the_in_memory_bound():
    """400 m cells and 175 levels over 90 days of 3-hourly snapshots: 9.07e9 velocity values
    (36 GB as float32) is refused in memory, accepted for a record written block by block;
    every other check still applies to it."""
    fine = dict(cell_size_m=400.0, levels=175, level_thickness_m=50 / 7, duration_days=90.0,
                snapshot_interval_s=10800.0)
    with pytest.raises(pydantic.ValidationError, match="9.07e.09 velocity values.*in memory"):
        SyntheticConfig(**fine)
    assert SyntheticConfig.on_disk(**fine).cell_size_m == 400.0
    with pytest.raises(pydantic.ValidationError, match="whole number"):
        SyntheticConfig.on_disk(**{**fine, "width_m": 48100.0})
    with pytest.raises(pydantic.ValidationError, match="not a finite record"):
        SyntheticConfig.on_disk(**{**fine, "length_m": 1e308, "width_m": 1e308})


def test_a_failed_zarr_write_leaves_nothing(tmp_path, monkeypatch):
    from icenav.ocean import synthetic

    snapshot_bytes = 3 * make_synthetic_dataset(SHORT)["U"][0].nbytes
    original = synthetic._SyntheticRecord.blocks

    def failing(self, snapshots):
        for k, block in enumerate(original(self, snapshots)):
            if k == 1:
                raise OSError("disk full")
            yield block

    monkeypatch.setattr(synthetic._SyntheticRecord, "blocks", failing)
    with pytest.raises(OSError, match="disk full"):
        synthetic.write_synthetic_zarr(tmp_path / "short.zarr", SHORT,
                                       block_bytes=2 * snapshot_bytes)
    assert list(tmp_path.iterdir()) == []


def test_a_column_centred_on_the_ice_front_is_open_water():
    """With 1600 m cells a column centre falls on the ice front (x = 20 km): it is open shelf,
    not a dry gap between the shelf and the ice (which left the cavity without an ice front)."""
    cavity = synthetic_cavity(SyntheticConfig(cell_size_m=1600.0, duration_days=1.0))
    column = int(np.flatnonzero(cavity.grid.xc == 20_000.0)[0])
    rows = slice(1, -1)
    assert cavity.geometry.wet[rows, column].any()
    assert not cavity.geometry.ice[:, column].any()
    assert cavity.geometry.ice_front.any()
