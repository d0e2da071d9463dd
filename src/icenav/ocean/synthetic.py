"""The built-in synthetic Pine-Island-like ice-shelf cavity, icenav's default scenario.

A closed Cartesian box, x along the cavity and y across it (defaults in ``SyntheticConfig``):
an open continental shelf with a free surface at small x, a vertical ice front, an ice shelf
whose draft deepens from ~400 m at the front to ~1000 m at the grounding line, a ~1050–1100 m
deep sea bed with a transverse ridge (crest ~700 m, a deeper saddle) under the shelf, an
ice-covered side embayment opening northward off the main cavity, and a grounding zone where the
sea bed rises to meet the ice base (the last wet column holds a few tens of metres of water; solid
beyond). Dry wall cells close the box on every edge. Cells are partial (MITgcm ``hFacMin``) at
the ice base and the sea bed.

The flow is a genuine C-grid field made of

* a steady melt-driven overturning, the dominant circulation under the shelf: outflow toward
  the ice front just under the ice base, inflow toward the grounding line above the sea bed,
  with zero vertical integral on every face. Its speed holds from the ice front into the
  grounding zone (only columns a few tens of metres thin slow it), so its transport falls
  with the thinning water column while the deep inflow keeps carrying water to the grounding
  line; it is stronger within a boundary-current width of the side walls;
* a weaker steady cyclonic gyre (clockwise for f < 0) from a streamfunction on cell corners
  that follows water-column-thickness (f/h) contours in the interior and the walls within a
  boundary-current width of them, plus a closed recirculation in the embayment. Added to the
  overturning it makes the side-wall boundary currents layered, as in the piglike run: the
  outflow runs under the ice along the wall on its left (y = 0 in the Southern Hemisphere)
  over a nearly still deep layer, the inflow along the bed of the opposite wall under a
  nearly still upper layer — so at the walls, too, the depth a vehicle holds decides where
  it goes;
* mesoscale eddies: barotropic (corner streamfunction) and first-baroclinic-mode (zero
  vertical integral) patterns whose amplitudes are red-noise series with a Lorentzian spectrum
  (e-folding time ~3 days), their variance comparable to the mean flow at mid-depth;
* a barotropic semi-diurnal tide (a rotating pattern, two streamfunctions in quadrature).

Every barotropic streamfunction vanishes at each corner touching a closed face, so no flow
crosses a closed face and the depth-integrated transport is discretely non-divergent; with the
baroclinic parts integrating to zero over each face's wet levels, W integrated upward from W = 0
at the sea bed comes back to zero at the ice base (checked to rounding, then set exactly). W is
positive upward and uses the full horizontal cell area, as MITgcm does.

The record is exactly periodic with period ``duration_days`` (the snapshot after the last is the
first): eddy amplitudes are random-phase Fourier series on that period, and the tidal period is
adjusted from its nominal value to a whole number of cycles per record. The dataset therefore
has ``icenav_cyclic = 1`` and supports rollouts of any length starting at any time. Everything
random comes from ``numpy.random.default_rng(config.seed)``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from scipy import ndimage

from icenav.atomic import atomic_store
from icenav.config import SyntheticConfig
from icenav.errors import CavityDataError
from icenav.ocean.analytic import face_open_fractions
from icenav.ocean.cavity import Cavity

SECONDS_PER_DAY = 86400.0
M3_S_PER_SV = 1e6
#: snapshots per block of whole-array work (bounds the float64 working memory)
TIME_BLOCK = 64
#: relative size of the ice-base residual of the upward W integration above which the
#: construction is broken (float64 rounding is ~1e-16)
DIVERGENCE_TOLERANCE = 1e-11


@dataclass(frozen=True)
class _Layout:
    """The grid and its water.

    Attributes:
        xg, xc, yg, yc: west faces / centres along x and south faces / centres along y, m.
        zf, zc, drf: level faces, centres (m, negative down) and thicknesses (m).
        hfac_c, hfac_w, hfac_s: open fractions (nz, ny, nx).
        ice_base: (ny, nx) z of the ceiling of wet columns (0 on open water and dry columns), m.
        ice: (ny, nx) wet columns under the ice shelf.
    """

    xg: np.ndarray
    xc: np.ndarray
    yg: np.ndarray
    yc: np.ndarray
    zf: np.ndarray
    zc: np.ndarray
    drf: np.ndarray
    hfac_c: np.ndarray
    hfac_w: np.ndarray
    hfac_s: np.ndarray
    ice_base: np.ndarray
    ice: np.ndarray

    @property
    def cell(self) -> float:
        return float(self.xg[1] - self.xg[0])


def _draft_and_bed(cfg: SyntheticConfig, x: np.ndarray, y: np.ndarray):
    """Ice draft (0 on the open shelf) and sea-bed depth at points (x, y), positive metres."""
    cell = cfg.cell_size_m
    s = np.clip((x - cfg.ice_front_x_m) / (cfg.grounding_line_x_m - cfg.ice_front_x_m), 0, 1)
    # 0 at the mouth of the embayment, 1 at its back wall
    back = cfg.width_m - cell
    eta = np.clip((y - cfg.cavity_north_y_m) / (back - cfg.cavity_north_y_m), 0, 1)
    eta = np.where(x > cfg.ice_front_x_m, eta, 0.0)
    draft = cfg.draft_front_m + (cfg.draft_grounding_m - cfg.draft_front_m) * s**cfg.draft_exponent
    draft = np.where(x > cfg.ice_front_x_m, draft - cfg.embayment_draft_rise_m * eta, 0.0)
    axis = 0.5 * (cell + cfg.cavity_north_y_m)
    trough = np.exp(-(((y - axis) / cfg.trough_halfwidth_m) ** 2))
    bed = cfg.bed_depth_m + cfg.trough_depth_m * trough
    crest_height = cfg.ridge_height_m - cfg.saddle_depth_m * np.exp(
        -(((y - cfg.saddle_y_m) / cfg.saddle_halfwidth_m) ** 2))
    bed = bed - crest_height * np.exp(-(((x - cfg.ridge_x_m) / cfg.ridge_halfwidth_m) ** 2))
    bed = bed - cfg.embayment_bed_rise_m * eta
    ramp = np.clip((x - (cfg.grounding_line_x_m - cfg.grounding_ramp_m)) / cfg.grounding_ramp_m,
                   0, 1)
    bed = bed + (cfg.draft_grounding_m - bed) * ramp
    draft, bed = np.broadcast_arrays(draft, bed)
    if cfg.geometry_perturbation_m > 0:
        rng = np.random.default_rng([cfg.geometry_perturbation_seed, 0x9E0])
        fields = _smooth_patterns(rng, 2, draft.shape, cfg.geometry_perturbation_length_m / cell)
        under_ice = draft > 0
        draft = np.where(under_ice, np.maximum(draft + cfg.geometry_perturbation_m * fields[0],
                                               0.0), 0.0)
        bed = np.maximum(bed + cfg.geometry_perturbation_m * fields[1], 0.0)
    return draft, bed


def _open_fractions(top: np.ndarray, bottom: np.ndarray, zf: np.ndarray, h_fac_min: float):
    """hFacC of columns open from z = top down to z = bottom, rounded as MITgcm does."""
    drf = zf[:-1] - zf[1:]
    upper = np.minimum(zf[:-1, None, None], top[None])
    lower = np.maximum(zf[1:, None, None], bottom[None])
    fraction = np.clip((upper - lower) / drf[:, None, None], 0.0, 1.0)
    small = fraction < h_fac_min
    return np.where(small, np.where(fraction < 0.5 * h_fac_min, 0.0, h_fac_min), fraction)


def _layout(cfg: SyntheticConfig) -> _Layout:
    """Grid, open fractions and ice base of the configured cavity."""
    cell = cfg.cell_size_m
    nx, ny, nz = round(cfg.length_m / cell), round(cfg.width_m / cell), cfg.levels
    xg, yg = cell * np.arange(nx), cell * np.arange(ny)
    xc, yc = xg + 0.5 * cell, yg + 0.5 * cell
    zf = 0.0 - cfg.level_thickness_m * np.arange(nz + 1)
    zc = 0.5 * (zf[:-1] + zf[1:])
    drf = zf[:-1] - zf[1:]
    x, y = xc[None, :], yc[:, None]
    interior = np.zeros((ny, nx), bool)
    interior[1:-1, 1:-1] = True
    shelf = x <= cfg.ice_front_x_m  # a column centred on the ice front is open water
    under_shelf = (x > cfg.ice_front_x_m) & (x < cfg.grounding_line_x_m)
    main_cavity = under_shelf & (y < cfg.cavity_north_y_m)
    embayment = ((x > cfg.embayment_west_x_m) & (x < cfg.embayment_east_x_m)
                 & (y > cfg.cavity_north_y_m))
    water = interior & (shelf | main_cavity | embayment)
    draft, bed = _draft_and_bed(cfg, x, y)
    top = np.where(water, -draft, 0.0)
    bottom = np.where(water, -bed, 0.0)
    hfac_c = _open_fractions(top, bottom, zf, cfg.h_fac_min)
    hfac_w, hfac_s = face_open_fractions(hfac_c)
    wet_cells = hfac_c > 0
    wet = wet_cells.any(axis=0)
    jj, ii = np.indices((ny, nx))
    k_top = np.argmax(wet_cells, axis=0)
    k_bot = nz - 1 - np.argmax(wet_cells[::-1], axis=0)
    h_top = hfac_c[k_top, jj, ii]
    # the ceiling implied by the rounded fractions; a single wet cell keeps the ice base inside it
    ceiling = np.where(
        k_top == k_bot,
        np.clip(top, zf[k_top + 1] + h_top * drf[k_top], zf[k_top]),
        zf[k_top + 1] + h_top * drf[k_top],
    )
    ice = wet & (draft > 0)
    ice_base = np.where(ice, ceiling, 0.0)
    return _Layout(xg=xg, xc=xc, yg=yg, yc=yc, zf=zf, zc=zc, drf=drf, hfac_c=hfac_c,
                   hfac_w=hfac_w, hfac_s=hfac_s, ice_base=ice_base, ice=ice)


# ------------------------------------------------------------------------ face columns
@dataclass(frozen=True)
class _FaceColumns:
    """The water columns of the west (U) or south (V) faces.

    Attributes:
        weights: (nz, ny, nx) open thickness hFac·drF of each face level, m.
        thickness: (ny, nx) open water thickness of each face, m (0: closed face).
        area: (ny, nx) depth-integrated open area, m^2.
        zeta: (nz, ny, nx) open-thickness depth of each level's wet part below the face's top,
            as a fraction of its thickness (0 at the ceiling, 1 at the sea bed).
    """

    weights: np.ndarray
    thickness: np.ndarray
    area: np.ndarray
    zeta: np.ndarray

    @classmethod
    def of(cls, hfac: np.ndarray, drf: np.ndarray, cell: float) -> _FaceColumns:
        weights = hfac * drf[:, None, None]
        thickness = weights.sum(axis=0)
        depth = np.cumsum(weights, axis=0) - 0.5 * weights
        zeta = np.divide(depth, thickness, out=np.zeros_like(depth), where=thickness > 0)
        return cls(weights=weights, thickness=thickness, area=thickness * cell, zeta=zeta)

    @property
    def open_levels(self) -> np.ndarray:
        return self.weights > 0

    @property
    def open(self) -> np.ndarray:
        return self.thickness > 0

    def damping(self, thickness_m: float) -> np.ndarray:
        """h / (h + thickness_m): fades flows out in thin water columns."""
        return self.thickness / (self.thickness + thickness_m)


def _thin_damped(h: np.ndarray, thickness_m: float) -> np.ndarray:
    """h² / (h + thickness_m): a streamfunction scale whose face speeds stay bounded as h → 0."""
    return h**2 / (h + thickness_m)


# ------------------------------------------------------------------------ barotropic pieces
def _corner_thickness(west: _FaceColumns, south: _FaceColumns) -> np.ndarray:
    """(ny+1, nx+1): the thinnest open water thickness of the four faces meeting at each corner.

    0 where any of them is closed (or lies outside the grid): a streamfunction scaled by it is 0
    at every corner of a closed face, so no transport crosses a closed face.
    """
    ny, nx = west.thickness.shape
    u_faces = np.zeros((ny + 2, nx + 1))
    u_faces[1:-1, :nx] = west.thickness
    v_faces = np.zeros((ny + 1, nx + 2))
    v_faces[:ny, 1:-1] = south.thickness
    return np.minimum(np.minimum(u_faces[:-1], u_faces[1:]),
                      np.minimum(v_faces[:, :-1], v_faces[:, 1:]))


def _transports(psi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Face transports (m^3/s) of a corner streamfunction psi (..., ny+1, nx+1), m^3/s.

    U-transport through the west face of cell (j, i) is −(ψ[j+1, i] − ψ[j, i]), V-transport
    through its south face ψ[j, i+1] − ψ[j, i]: (U, V) = (−∂ψ/∂y, ∂ψ/∂x), discretely
    non-divergent in every cell.
    """
    return -(psi[..., 1:, :-1] - psi[..., :-1, :-1]), psi[..., :-1, 1:] - psi[..., :-1, :-1]


def _per_area(transport: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Transport / open face area (m/s), 0 through closed faces."""
    out = np.zeros(np.broadcast_shapes(transport.shape, area.shape))
    return np.divide(transport, area, out=out, where=area > 0)


def _smooth_patterns(rng: np.random.Generator, count: int, shape: tuple[int, int],
                     length_cells: float) -> np.ndarray:
    """``count`` independent Gaussian random fields on ``shape``, zero mean, unit std."""
    noise = rng.standard_normal((count, *shape))
    fields = ndimage.gaussian_filter(noise, sigma=(0, length_cells, length_cells), mode="reflect")
    fields -= fields.mean(axis=(1, 2), keepdims=True)
    return fields / fields.std(axis=(1, 2), keepdims=True)


def _rms_face_speed(u: np.ndarray, v: np.ndarray, west: _FaceColumns,
                    south: _FaceColumns) -> np.ndarray:
    """Per pattern (leading axis), the rms speed over the open faces."""
    total = (u**2 * west.open).sum(axis=(1, 2)) + (v**2 * south.open).sum(axis=(1, 2))
    return np.sqrt(total / (west.open.sum() + south.open.sum()))


def _red_noise(rng: np.random.Generator, n_times: int, count: int,
               decorrelation_steps: float) -> np.ndarray:
    """(n_times, count) periodic series, zero mean, unit variance, Lorentzian spectrum.

    Random-phase Fourier series on the record's period: power ∝ 1 / (1 + (2π f τ)²) at the
    record's harmonics f = n / n_times (n ≥ 1, the Nyquist term left out), whose autocorrelation
    is ≈ exp(−|lag| / τ) for a record much longer than τ.
    """
    freqs = np.fft.rfftfreq(n_times)
    power = 1.0 / (1.0 + (2 * np.pi * freqs * decorrelation_steps) ** 2)
    power[0] = 0.0
    if n_times % 2 == 0:
        power[-1] = 0.0
    phases = rng.uniform(0.0, 2 * np.pi, (freqs.size, count))
    series = np.fft.irfft(np.sqrt(power)[:, None] * np.exp(1j * phases), n=n_times, axis=0)
    return series / series.std(axis=0)


def _gyre_streamfunction(cfg: SyntheticConfig, grid: _Layout, steering: np.ndarray,
                         taper: np.ndarray, cap: float) -> np.ndarray:
    """The steady barotropic circulation on corners, m^3/s (positive: clockwise).

    The cyclonic gyre is a function of the steering thickness tapered toward the walls, so its
    streamlines follow thickness (f/h) contours in the interior and the walls within a
    boundary-current width of them; the embayment adds a closed cyclonic recirculation that
    vanishes on its mouth.
    """
    sense = -np.sign(cfg.coriolis_parameter_s)  # cyclonic: clockwise (ψ > 0) for f < 0
    damping = cfg.thin_column_damping_m
    psi = sense * cfg.gyre_transport_sv * M3_S_PER_SV * (
        _thin_damped(steering * taper, damping) / _thin_damped(np.asarray(cap), damping))
    cell = grid.cell
    x = np.append(grid.xg, grid.xg[-1] + cell)[None, :]
    y = np.append(grid.yg, grid.yg[-1] + cell)[:, None]
    inside = ((x > cfg.embayment_west_x_m) & (x < cfg.embayment_east_x_m)
              & (y > cfg.cavity_north_y_m + 0.5 * cell) & (steering > 0))
    if inside.any():
        reach = ndimage.distance_transform_edt(inside) * cell
        width = min(cfg.boundary_current_width_m, reach.max())
        bump = (1 - (1 - np.minimum(reach / width, 1)) ** 2) * _thin_damped(steering, damping)
        psi = psi + sense * cfg.embayment_gyre_transport_sv * M3_S_PER_SV * bump / bump.max()
    return psi


def _barotropic_patterns(rng, count: int, length_m: float, steering: np.ndarray,
                         taper: np.ndarray, west: _FaceColumns, south: _FaceColumns,
                         cfg: SyntheticConfig) -> np.ndarray:
    """(count, ny+1, nx+1) random corner streamfunctions (m^3/s) of unit rms face speed."""
    fields = _smooth_patterns(rng, count, steering.shape, length_m / cfg.cell_size_m)
    patterns = fields * _thin_damped(steering, cfg.thin_column_damping_m) * taper
    fu, fv = _transports(patterns)
    rms = _rms_face_speed(_per_area(fu, west.area), _per_area(fv, south.area), west, south)
    return patterns / rms[:, None, None]


# ------------------------------------------------------------------------ baroclinic pieces
def _baroclinic_patterns(rng, count: int, west: _FaceColumns, south: _FaceColumns,
                         cfg: SyntheticConfig) -> tuple[np.ndarray, np.ndarray]:
    """(count, ny, nx) face speeds of unit rms, rotational (from random corner fields)."""
    chi = _smooth_patterns(rng, count, (west.thickness.shape[0] + 1, west.thickness.shape[1] + 1),
                           cfg.eddy_length_m / cfg.cell_size_m)
    du, dv = _transports(chi)  # −∂χ/∂y·dy and ∂χ/∂x·dx
    u = du / cfg.cell_size_m * west.open * west.damping(cfg.thin_column_damping_m)
    v = dv / cfg.cell_size_m * south.open * south.damping(cfg.thin_column_damping_m)
    rms = _rms_face_speed(u, v, west, south)
    return u / rms[:, None, None], v / rms[:, None, None]


def _first_mode_profile(faces: _FaceColumns) -> np.ndarray:
    """cos(πζ) less its weighted mean over the face's wet levels (0 on closed levels)."""
    mode = np.cos(np.pi * faces.zeta) * faces.open_levels
    mean = np.divide((faces.weights * mode).sum(axis=0), faces.thickness,
                     out=np.zeros_like(faces.thickness), where=faces.open)
    return (mode - mean) * faces.open_levels


def _overturning(cfg: SyntheticConfig, grid: _Layout, west: _FaceColumns) -> np.ndarray:
    """(nz, ny, nx) steady U of the melt-driven overturning, m/s (zero vertical integral).

    Profile −exp(−ζ/δ_out) + β·exp(−(1−ζ)/δ_in) with β per face so that Σ hFac·drF·profile = 0:
    outflow toward the front under the ice base, inflow toward the grounding line above the
    sea bed. Its amplitude is ``overturning_speed`` everywhere under the shelf plus
    ``overturning_boundary_speed``·(1 − d/W) within W = ``boundary_current_width`` of the
    cavity's side walls (d: distance across the cavity to the nearer one, the northern one
    being the line y = cavity_north_y across the embayment's mouth too; on the shelf, the
    box's walls), the boundary-current shape of the gyre: added to the gyre, the side-wall
    currents become layered, the outflow riding under the ice along the wall on its left
    and the inflow along the bed on the other side. It ramps up smoothly across the shelf and
    is full from the ice front to the grounding line, fading only in columns a few tens of
    metres thin (h/(h + ``overturning_thin_column``)): the inflow keeps its speed into the
    grounding zone while its transport falls with the thinning water column. The embayment
    has none.
    """
    x = grid.xg[None, :]
    y = grid.yc[:, None]
    cell = grid.cell
    shelf = x < cfg.ice_front_x_m
    r = np.clip((x - cell) / (cfg.ice_front_x_m - cell), 0, 1)
    strength = np.where(shelf, r * r * (3 - 2 * r), 1.0)
    north_wall = np.where(shelf, cfg.width_m - cell, cfg.cavity_north_y_m)
    across = np.minimum(y - cell, north_wall - y)
    wallness = np.clip(1 - across / cfg.boundary_current_width_m, 0, 1)
    outside_embayment = (y < cfg.cavity_north_y_m) | shelf
    speed = cfg.overturning_speed_m_s + cfg.overturning_boundary_speed_m_s * wallness
    thin = west.thickness / (west.thickness + cfg.overturning_thin_column_m)
    amplitude = speed * strength * outside_embayment * thin
    outflow = np.exp(-west.zeta / cfg.outflow_thickness_fraction) * west.open_levels
    inflow = np.exp(-(1 - west.zeta) / cfg.inflow_thickness_fraction) * west.open_levels
    out_sum = (west.weights * outflow).sum(axis=0)
    in_sum = (west.weights * inflow).sum(axis=0)
    beta = np.divide(out_sum, in_sum, out=np.zeros_like(out_sum), where=in_sum > 0)
    return amplitude[None] * (beta * inflow - outflow)


# ------------------------------------------------------------------------ continuity
def _vertical_velocity(u, v, area_w, area_s, cell_area, interior_top) -> np.ndarray:
    """W (positive up) on top faces from continuity, integrated upward from 0 at the sea bed.

    Raises:
        RuntimeError: the column-integrated divergence is not zero to rounding (W would not
            come back to 0 at the ice base): the construction is broken.
    """
    flux_x, flux_y = u * area_w, v * area_s
    outflow = -flux_x - flux_y
    outflow[..., :-1] += flux_x[..., 1:]
    outflow[..., :-1, :] += flux_y[..., 1:, :]
    upward = -np.cumsum(outflow[:, ::-1], axis=1)[:, ::-1]  # w·A at each top face
    scale = np.abs(flux_x).sum(axis=1).max() + np.abs(flux_y).sum(axis=1).max()
    residual = np.abs(upward[:, 0]).max()
    if residual > DIVERGENCE_TOLERANCE * scale:
        raise RuntimeError(
            f"synthetic cavity: depth-integrated divergence {residual:.3e} m^3/s is not zero "
            f"to rounding (flux scale {scale:.3e} m^3/s); W would not vanish at the ice base"
        )
    return np.where(interior_top, upward / cell_area, 0.0)


# ------------------------------------------------------------------------ public API
def source_description(config: SyntheticConfig) -> str:
    """``synthetic:`` and the parameters that differ from the defaults (the seed always)."""
    defaults = SyntheticConfig().model_dump()
    changed = {k: v for k, v in config.model_dump().items() if k == "seed" or v != defaults[k]}
    return "synthetic:" + ",".join(f"{k}={v}" for k, v in changed.items())


class _SyntheticRecord:
    """The synthetic cavity's geometry and flow model, with its velocities made block by block
    of snapshots (bounded memory); ``make_synthetic_dataset`` describes the result."""

    def __init__(self, config: SyntheticConfig):
        cfg = self.config = config
        rng = np.random.default_rng(cfg.seed)
        grid = self.grid = _layout(cfg)
        cell = grid.cell
        n_times = self.n_times = round(cfg.duration_days * SECONDS_PER_DAY
                                       / cfg.snapshot_interval_s)
        times = self.times = cfg.snapshot_interval_s * np.arange(n_times, dtype=np.float64)
        period = self.period = n_times * cfg.snapshot_interval_s
        west = self.west = _FaceColumns.of(grid.hfac_w, grid.drf, cell)
        south = self.south = _FaceColumns.of(grid.hfac_s, grid.drf, cell)

        # steering thickness at corners, capped at the thickest ice-covered column so that the
        # shelf's deeper water does not pile streamlines up along the ice front
        column_thickness = (grid.hfac_c * grid.drf[:, None, None]).sum(axis=0)
        if not grid.ice.any():
            raise CavityDataError(
                "synthetic cavity: no ice-covered water column is left (geometry_perturbation_m "
                f"= {cfg.geometry_perturbation_m:g} m against a {cfg.bed_depth_m:g} m deep "
                "bed?); reduce the perturbation or deepen the bed")
        cap = float(column_thickness[grid.ice].max())
        steering = np.minimum(_corner_thickness(west, south), cap)
        wall_distance = ndimage.distance_transform_edt(steering > 0) * cell
        taper = 1 - (1 - np.minimum(wall_distance / cfg.boundary_current_width_m, 1)) ** 2
        self.psi_mean = cfg.mean_flow_scale * _gyre_streamfunction(cfg, grid, steering, taper,
                                                                   cap)

        modes = cfg.eddy_modes
        decorrelation_steps = (cfg.eddy_decorrelation_days * SECONDS_PER_DAY
                               / cfg.snapshot_interval_s)
        eddy_patterns = _barotropic_patterns(rng, modes, cfg.eddy_length_m, steering, taper,
                                             west, south, cfg)
        eddy_series = _red_noise(rng, n_times, modes, decorrelation_steps)
        self.psi_eddy = cfg.eddy_speed_m_s / np.sqrt(modes) * np.einsum(
            "tm,mji->tji", eddy_series, eddy_patterns)
        self.bc_u, self.bc_v = _baroclinic_patterns(rng, modes, west, south, cfg)
        self.bc_series = cfg.baroclinic_eddy_speed_m_s / np.sqrt(modes) * _red_noise(
            rng, n_times, modes, decorrelation_steps)
        self.mode_w, self.mode_s = _first_mode_profile(west), _first_mode_profile(south)

        tide_patterns = _barotropic_patterns(rng, 2, cfg.tide_length_m, steering, taper,
                                             west, south, cfg)
        self.tide_period = period / max(1, round(period / (cfg.tide_period_h * 3600.0)))
        tide_phase = 2 * np.pi * times / self.tide_period + rng.uniform(0, 2 * np.pi)
        self.psi_tide = cfg.tide_speed_m_s * (
            np.cos(tide_phase)[:, None, None] * tide_patterns[0]
            + np.sin(tide_phase)[:, None, None] * tide_patterns[1])

        self.u_overturning = cfg.mean_flow_scale * _overturning(cfg, grid, west)
        wet = grid.hfac_c > 0
        self.interior_top = np.zeros_like(wet)
        self.interior_top[1:] = wet[1:] & wet[:-1]
        self.dtype = np.dtype(cfg.dtype)

    def blocks(self, snapshots: int = TIME_BLOCK) -> Iterator[tuple[slice, np.ndarray,
                                                                      np.ndarray, np.ndarray]]:
        """(time slice, U, V, W) of ``snapshots`` consecutive snapshots at a time, m/s in
        ``config.dtype``; CavityDataError if a block is not finite."""
        west, south, cell = self.west, self.south, self.grid.cell
        for start in range(0, self.n_times, snapshots):
            block = slice(start, min(start + snapshots, self.n_times))
            fu, fv = _transports(self.psi_mean + self.psi_eddy[block] + self.psi_tide[block])
            u_bc = np.einsum("tm,mji->tji", self.bc_series[block], self.bc_u)
            v_bc = np.einsum("tm,mji->tji", self.bc_series[block], self.bc_v)
            u = (_per_area(fu, west.area)[:, None] * west.open_levels + self.u_overturning
                 + u_bc[:, None] * self.mode_w)
            v = (_per_area(fv, south.area)[:, None] * south.open_levels
                 + v_bc[:, None] * self.mode_s)
            w = _vertical_velocity(u, v, west.weights * cell, south.weights * cell,
                                   cell * cell, self.interior_top)
            values = tuple(a.astype(self.dtype) for a in (u, v, w))
            for name, value in zip(("U", "V", "W"), values, strict=True):
                if not np.isfinite(value).all():
                    raise CavityDataError(
                        f"synthetic cavity: these parameters give non-finite {name} velocities "
                        f"({source_description(self.config)}); bring the extreme ones back to "
                        "ocean values")
            yield (block, *values)

    def dataset(self, u, v, w) -> xr.Dataset:
        """The cavity dataset around velocities (n_times, nz, ny, nx), numpy or dask."""
        grid, cfg = self.grid, self.config
        return xr.Dataset(
            {
                "U": (("time", "Z", "YC", "XG"), u, {"units": "m/s", "long_name": "x velocity"}),
                "V": (("time", "Z", "YG", "XC"), v, {"units": "m/s", "long_name": "y velocity"}),
                "W": (("time", "Zl", "YC", "XC"), w,
                      {"units": "m/s", "long_name": "vertical velocity, positive upward"}),
                "hFacC": (("Z", "YC", "XC"), grid.hfac_c),
                "hFacW": (("Z", "YC", "XG"), grid.hfac_w),
                "hFacS": (("Z", "YG", "XC"), grid.hfac_s),
                "rSurfC": (("YC", "XC"), grid.ice_base,
                           {"units": "m", "long_name": "z of ice base"}),
                "drF": (("Z",), grid.drf, {"units": "m"}),
            },
            coords={
                "XC": ("XC", grid.xc, {"units": "m"}), "YC": ("YC", grid.yc, {"units": "m"}),
                "XG": ("XG", grid.xg, {"units": "m"}), "YG": ("YG", grid.yg, {"units": "m"}),
                "Z": ("Z", grid.zc, {"units": "m"}), "Zl": ("Zl", grid.zf[:-1], {"units": "m"}),
                "Zp1": ("Zp1", grid.zf, {"units": "m"}),
                "time": ("time", self.times, {"units": "s"}),
            },
            attrs={
                "icenav_geometry": "cartesian",
                "icenav_cyclic": 1,
                "icenav_source": source_description(cfg),
                "synthetic_config": cfg.model_dump_json(),
                "synthetic_record_period_s": self.period,
                "synthetic_tide_period_s": self.tide_period,
            },
        )


def make_synthetic_dataset(config: SyntheticConfig | None = None) -> xr.Dataset:
    """The synthetic Pine-Island-like cavity as a cavity dataset (``docs/data-model.md``).

    Cartesian metres, snapshot times 0, Δt, ..., duration − Δt seconds, an exactly periodic
    record (``icenav_cyclic = 1``; the tidal period is adjusted to a whole number of cycles in
    ``duration_days``: attribute ``synthetic_tide_period_s``). ``icenav_source`` is
    ``"synthetic:"`` with the seed and the parameters that differ from the defaults;
    ``synthetic_config`` holds every parameter as JSON. Deterministic for a given config.

    Args:
        config: the cavity's parameters (default: ``SyntheticConfig()``).
    """
    record = _SyntheticRecord(config if config is not None else SyntheticConfig())
    shape = (record.n_times, *record.grid.hfac_c.shape)
    u_all, v_all, w_all = (np.empty(shape, record.dtype) for _ in range(3))
    for block, u, v, w in record.blocks():
        u_all[block], v_all[block], w_all[block] = u, v, w
    return record.dataset(u_all, v_all, w_all)


def write_synthetic_zarr(path: str | Path, config: SyntheticConfig | None = None, *,
                         block_bytes: int = 512 * 1024**2) -> Path:
    """Write the synthetic cavity (``make_synthetic_dataset``, the same values) as a Zarr
    store, block by block of snapshots, so a record far larger than memory can be made.

    U, V, W are stored uncompressed, one snapshot per chunk (as ``FlowField`` reads them). The
    store is written beside ``path`` under a temporary name and renamed when complete: a
    failed or interrupted write leaves nothing at ``path``.

    Args:
        path: the ``.zarr`` folder to create (FileExistsError if it exists).
        config: the cavity's parameters (default: ``SyntheticConfig()``).
        block_bytes: bound on the U, V, W bytes computed and written at a time.
    """
    import dask.array as da

    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path}: already exists; remove it or choose another path")
    record = _SyntheticRecord(config if config is not None else SyntheticConfig())
    shape = record.grid.hfac_c.shape
    snapshot_bytes = 3 * int(np.prod(shape)) * record.dtype.itemsize
    lazy = [da.zeros((record.n_times, *shape), dtype=record.dtype, chunks=(1, *shape))
            for _ in range(3)]
    template = record.dataset(*lazy)
    encoding = {name: {"chunks": (1, *shape), "compressors": None} for name in ("U", "V", "W")}
    with atomic_store(path) as partial:
        template.to_zarr(partial, mode="w", compute=False, consolidated=False,
                         encoding=encoding)
        for block, u, v, w in record.blocks(max(1, block_bytes // snapshot_bytes)):
            values = {name: (template[name].dims, value)
                      for name, value in zip(("U", "V", "W"), (u, v, w), strict=True)}
            xr.Dataset(values).to_zarr(partial, region={"time": block}, consolidated=False)
    return path


def synthetic_cavity(config: SyntheticConfig | None = None) -> Cavity:
    """The synthetic Pine-Island-like cavity (see ``make_synthetic_dataset``) as a ``Cavity``."""
    return Cavity(make_synthetic_dataset(config))
