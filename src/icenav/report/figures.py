"""Figures of the experiment (PNG): value and policy maps, trajectories, times to arrival, the
error of the position each vehicle steered by.

Matplotlib is used through ``matplotlib.figure.Figure`` (Agg), never pyplot, so no global
backend or figure state is touched. Maps are in km of the cavity's local frame; z is metres,
negative downward. Trajectory colours follow the paper (Rossi et al., Fig. 5): yellow where the
vehicle ascends, blue where it drifts at constant depth, cyan where it descends; red dots are
the final positions.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Literal

import cmocean
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator

from icenav.atomic import atomic_path
from icenav.ocean.geometry import Geometry
from icenav.ocean.regions import Region
from icenav.report.table import POLICY_LABELS
from icenav.simulation.outcomes import Outcome, Rollouts

ASCENT, CONSTANT, DESCENT = 1, 0, -1
#: Colour of each depth-change class (paper: yellow ascent, blue constant depth, cyan descent).
DEPTH_CHANGE_COLOURS = {ASCENT: "#f2c200", CONSTANT: "#1f3fbf", DESCENT: "#00d8ff"}
#: A segment whose depth changes by at most this much counts as constant-depth drifting, m
#: (a tenth of the paper's 25 m lattice stride).
DEPTH_TOLERANCE_M = 2.5
#: Most line segments drawn per trajectory panel; longer records are thinned along time.
MAX_SEGMENTS = 300_000
FINAL_COLOUR = "#d62728"
REGION_COLOUR = "#2ca02c"
GROUNDING_LINE_COLOUR = "#7a0177"
ICE_FRONT_COLOUR = "black"
DRY_COLOUR = "#cfc6b4"
#: Wet columns without a lattice state at the map's depth (above the ice base, below the bed).
WATER_COLOUR = "#a9b3bb"
#: Light-to-dark greys for the cavity background, so the trajectory colours stand out.
BACKGROUND_CMAP = ListedColormap(cmocean.cm.gray(np.linspace(0.95, 0.5, 256)),
                                 name="icenav_background")

def _geometry(cavity) -> Geometry:
    return cavity.geometry if hasattr(cavity, "geometry") else cavity


def _batches(rollouts: Mapping[str, Rollouts] | Iterable[Rollouts]) -> list[Rollouts]:
    batches = list(rollouts.values() if isinstance(rollouts, Mapping) else rollouts)
    if not batches:
        raise ValueError("figures: no rollouts given")
    return batches


def _label(policy: str) -> str:
    return POLICY_LABELS.get(policy, policy)


# ---------------------------------------------------------------------- depth-change colouring
def depth_change_class(dz, tolerance_m: float = DEPTH_TOLERANCE_M) -> np.ndarray:
    """Classify depth changes dz (m, positive up): +1 ascent, 0 constant depth, −1 descent.

    |dz| ≤ ``tolerance_m`` is constant depth; NaN counts as constant depth.
    """
    if not tolerance_m >= 0:
        raise ValueError(f"depth_change_class: tolerance_m must be >= 0, got {tolerance_m}")
    dz = np.asarray(dz, dtype=np.float64)
    return np.where(dz > tolerance_m, ASCENT, np.where(dz < -tolerance_m, DESCENT, CONSTANT)
                    ).astype(np.int8)


def trajectory_segments(rollouts: Rollouts, max_segments: int | None = MAX_SEGMENTS
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Straight segments between consecutive valid records of every vehicle.

    When there would be more than ``max_segments`` segments, every k-th record is kept (and
    each vehicle's final position), so a segment spans up to k records and its dz is the net
    depth change over them; the result has at most ``max_segments`` segments, or one per
    vehicle where that is more.

    Returns:
        xy: (m, 2, 2) segment end points (x, y), m.
        dz: (m,) depth change along each segment, m (positive up).
    """
    x, y, z = (np.asarray(a, dtype=np.float64) for a in (rollouts.track_x, rollouts.track_y,
                                                          rollouts.track_z))
    valid = np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    n, n_obs = x.shape
    stride = 1
    if max_segments is not None:
        linked = valid[:, 1:] & valid[:, :-1]
        pairs = int(np.count_nonzero(linked))
        # thinning adds up to one segment per moving vehicle (the one to its final record)
        budget = max(1, max_segments - int(np.count_nonzero(linked.any(axis=1))))
        stride = max(1, -(-pairs // budget))
    if stride > 1:
        columns = np.arange(0, n_obs, stride)
        last = np.where(valid.any(axis=1), n_obs - 1 - np.argmax(valid[:, ::-1], axis=1), 0)
        kept = np.zeros((n, columns.size + 1), dtype=np.int64)
        kept[:, :-1] = columns
        # append each vehicle's final record right after its last kept record
        kept_valid = valid[:, columns]
        count = kept_valid.sum(axis=1)
        last_kept = np.where(count > 0, columns[np.maximum(count - 1, 0)], -1)
        kept[:, -1] = columns[-1]
        rows = np.arange(n)
        needs_final = last > last_kept
        kept[rows[needs_final], count[needs_final]] = last[needs_final]
        slots = np.arange(columns.size + 1)[None, :]
        selected = slots < (count + needs_final)[:, None]
        x, y, z = (np.where(selected, a[rows[:, None], kept], np.nan) for a in (x, y, z))
        valid = selected & np.isfinite(x) & np.isfinite(y) & np.isfinite(z)
    both = valid[:, 1:] & valid[:, :-1]
    xy = np.stack([np.stack([x[:, :-1][both], y[:, :-1][both]], axis=-1),
                   np.stack([x[:, 1:][both], y[:, 1:][both]], axis=-1)], axis=1)
    dz = z[:, 1:][both] - z[:, :-1][both]
    return xy, dz


def draw_segments(ax, xy, classes: np.ndarray, linewidth: float = 0.5,
                  alpha: float = 0.8) -> None:
    """Draw segments ``xy`` (m, 2, 2) coloured by depth-change class on ``ax``.

    One NaN-separated polyline per class (three artists in all): far faster to build and
    render than a LineCollection of one path per segment. Constant depth is drawn first so
    ascents and descents stay visible on top.
    """
    for k in (CONSTANT, DESCENT, ASCENT):
        chosen = xy[classes == k]
        if not chosen.size:
            continue
        points = np.concatenate([chosen, np.full((chosen.shape[0], 1, 2), np.nan)], axis=1)
        points = points.reshape(-1, 2)
        ax.plot(points[:, 0], points[:, 1], color=DEPTH_CHANGE_COLOURS[k], lw=linewidth,
                alpha=alpha, solid_capstyle="butt", rasterized=True, zorder=3)


# ---------------------------------------------------------------------- cavity background
def region_footprint(geometry: Geometry, region: Region) -> np.ndarray:
    """(ny, nx) columns whose centre holds a point of ``region`` at some depth."""
    g = geometry.grid
    yy, xx = np.meshgrid(g.yc, g.xc, indexing="ij")
    top = np.minimum(geometry.ceiling, region.zmax)
    bottom = np.maximum(geometry.floor, region.zmin)
    overlap = geometry.wet & (bottom <= top)
    z = np.where(overlap, 0.5 * (top + bottom), 0.0)
    return overlap & region.contains(geometry, xx, yy, z)


def _outline(ax, xc_km, yc_km, field, **style) -> None:
    finite = field[np.isfinite(field)]
    if finite.size and finite.min() < 0.5 < finite.max():
        ax.contour(xc_km, yc_km, np.ma.masked_invalid(field), levels=[0.5], **style)


def draw_cavity(ax, cavity, *,
                background: Literal["thickness", "draft", "water"] | None = "thickness",
                regions: Sequence[Region] = ()):
    """Draw the cavity on ``ax`` (km): background raster, coast, ice front, grounding line,
    end-region outlines; dry columns are sand-coloured.

    ``background``: water-column thickness or ice draft in greys (returned as the mappable for
    a colour bar), ``"water"`` for a plain light fill of the wet columns, ``None`` for none.
    """
    geometry = _geometry(cavity)
    g = geometry.grid
    xc, yc = g.xc / 1000, g.yc / 1000
    ax.set_facecolor(DRY_COLOUR)
    mappable = None
    if background is not None:
        if background == "thickness":
            field = geometry.thickness
        elif background == "draft":
            field = -geometry.ceiling
        elif background == "water":
            field = np.zeros(geometry.wet.shape)
        else:
            raise ValueError(f"draw_cavity: background must be 'thickness', 'draft', 'water' "
                             f"or None, got {background!r}")
        x_edges = np.append(g.xg, g.x_east) / 1000
        y_edges = np.append(g.yg, g.y_north) / 1000
        cmap = ListedColormap([WATER_COLOUR]) if background == "water" else BACKGROUND_CMAP
        mesh = ax.pcolormesh(x_edges, y_edges, np.where(geometry.wet, field, np.nan),
                             cmap=cmap, shading="flat", rasterized=True, zorder=0)
        mappable = None if background == "water" else mesh
    wet = geometry.wet.astype(np.float64)
    _outline(ax, xc, yc, wet, colors="0.25", linewidths=0.6)
    _outline(ax, xc, yc, np.where(geometry.wet, geometry.ice, np.nan),
             colors=ICE_FRONT_COLOUR, linewidths=1.0, linestyles="--")
    if geometry.grounding_line.any():
        near = _dilate(geometry.grounding_line)
        _outline(ax, xc, yc, np.where(near, wet, np.nan), colors=GROUNDING_LINE_COLOUR,
                 linewidths=2.0)
    for region in regions:
        _outline(ax, xc, yc, region_footprint(geometry, region).astype(np.float64),
                 colors=REGION_COLOUR, linewidths=1.5)
    ax.set_xlim(g.xg[0] / 1000, g.x_east / 1000)
    ax.set_ylim(g.yg[0] / 1000, g.y_north / 1000)
    ax.set_aspect("equal")
    ax.set_xlabel("x [km]")
    ax.set_ylabel("y [km]")
    return mappable


def _dilate(mask: np.ndarray) -> np.ndarray:
    padded = np.pad(mask, 1)
    out = mask.copy()
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            out |= padded[1 + dj:padded.shape[0] - 1 + dj, 1 + di:padded.shape[1] - 1 + di]
    return out


def _cavity_legend_handles(geometry: Geometry, regions: Sequence[Region]) -> list[Line2D]:
    handles = []
    if (geometry.ice & geometry.wet).any() and (geometry.wet & ~geometry.ice).any():
        handles.append(Line2D([], [], color=ICE_FRONT_COLOUR, ls="--", lw=1.0, label="ice front"))
    if geometry.grounding_line.any():
        handles.append(Line2D([], [], color=GROUNDING_LINE_COLOUR, lw=2.0,
                              label="grounding line"))
    if regions:
        handles.append(Line2D([], [], color=REGION_COLOUR, lw=1.5, label="end region"))
    return handles


def _extent(geometry: Geometry | None, batches: list[Rollouts]
            ) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) in m: the model domain, or the tracks' span without one."""
    if geometry is not None:
        g = geometry.grid
        return g.xg[0], g.x_east, g.yg[0], g.y_north
    xs = np.concatenate([np.ravel(b.track_x) for b in batches])
    ys = np.concatenate([np.ravel(b.track_y) for b in batches])
    xs, ys = xs[np.isfinite(xs)], ys[np.isfinite(ys)]
    if not xs.size:
        return 0.0, 1000.0, 0.0, 1000.0
    margin = 0.05 * max(np.ptp(xs), np.ptp(ys), 1000.0)
    return xs.min() - margin, xs.max() + margin, ys.min() - margin, ys.max() + margin


def _panel_layout(extent: tuple[float, float, float, float], panels: int,
                  panel_width_in: float) -> tuple[int, int, tuple[float, float]]:
    aspect = (extent[3] - extent[2]) / (extent[1] - extent[0])
    ncols = panels if aspect >= 1 or panels <= 2 else 2
    nrows = -(-panels // ncols)
    panel_height = float(np.clip(panel_width_in * aspect, 2.0, 8.0))
    # room for the y label and ticks, the colour bar, each title, the x label and the legend
    return nrows, ncols, (ncols * panel_width_in + 2.0, nrows * (panel_height + 0.4) + 1.2)


# ---------------------------------------------------------------------- trajectories
def figure_trajectories(rollouts: Mapping[str, Rollouts] | Iterable[Rollouts], cavity, *,
                        regions: Sequence[Region] = (),
                        background: Literal["thickness", "draft"] | None = "thickness",
                        tolerance_m: float = DEPTH_TOLERANCE_M,
                        max_segments: int | None = MAX_SEGMENTS,
                        panel_width_in: float = 4.5) -> Figure:
    """One map panel per policy: trajectories coloured by depth change, final positions (red),
    release points (white star), over the cavity (``cavity``: a Cavity or its Geometry; with
    ``None`` the tracks are drawn alone, framed by their own extent)."""
    geometry = None if cavity is None else _geometry(cavity)
    batches = _batches(rollouts)
    extent = _extent(geometry, batches)
    nrows, ncols, size = _panel_layout(extent, len(batches), panel_width_in)
    fig = Figure(figsize=size, layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True).ravel()
    mappable = None
    for ax, batch in zip(axes, batches, strict=False):  # a grid may hold spare panels
        if geometry is not None:
            mappable = draw_cavity(ax, geometry, background=background, regions=regions)
        else:
            ax.set_xlim(extent[0] / 1000, extent[1] / 1000)
            ax.set_ylim(extent[2] / 1000, extent[3] / 1000)
            ax.set_aspect("equal")
            ax.set_xlabel("x [km]")
            ax.set_ylabel("y [km]")
        xy, dz = trajectory_segments(batch, max_segments=max_segments)
        draw_segments(ax, xy / 1000, depth_change_class(dz, tolerance_m))
        fx, fy, _ = batch.final_positions()
        ax.scatter(fx / 1000, fy / 1000, s=5, c=FINAL_COLOUR, zorder=4, linewidths=0)
        starts = np.stack([np.asarray(batch.track_x)[:, 0], np.asarray(batch.track_y)[:, 0]],
                          axis=1)
        starts = np.unique(starts[np.isfinite(starts).all(axis=1)], axis=0)
        ax.scatter(starts[:, 0] / 1000, starts[:, 1] / 1000, s=90, marker="*", c="white",
                   edgecolors="black", linewidths=0.8, zorder=5)
        reached = np.count_nonzero(np.asarray(batch.status) == Outcome.REACHED)
        share = f"{100 * reached / batch.n:.1f}%" if batch.n else "—"
        ax.set_title(f"{_label(batch.policy)}: {share} reached (n = {batch.n})")
    for ax in axes[len(batches):]:
        ax.set_visible(False)
    for ax in axes:
        ax.label_outer()
    if mappable is not None:
        label = "water-column thickness [m]" if background == "thickness" else "ice draft [m]"
        fig.colorbar(mappable, ax=axes.tolist(), shrink=0.8, label=label)
    handles = [
        Line2D([], [], color=DEPTH_CHANGE_COLOURS[ASCENT], lw=2, label="ascent"),
        Line2D([], [], color=DEPTH_CHANGE_COLOURS[CONSTANT], lw=2,
               label=f"constant depth (|Δz| ≤ {tolerance_m:g} m)"),
        Line2D([], [], color=DEPTH_CHANGE_COLOURS[DESCENT], lw=2, label="descent"),
        Line2D([], [], color=FINAL_COLOUR, marker="o", ls="", ms=4, label="final position"),
        Line2D([], [], color="black", marker="*", mfc="white", ls="", ms=10, label="release"),
        *(_cavity_legend_handles(geometry, regions) if geometry is not None else []),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4),
               fontsize="small", frameon=False)
    return fig


def figure_arrival_times(rollouts: Mapping[str, Rollouts] | Iterable[Rollouts], *,
                         bins: int | np.ndarray | None = None,
                         panel_width_in: float = 3.6) -> Figure:
    """Histograms of the time from release to the end region (h), one panel per policy,
    common bins; the median is marked."""
    batches = _batches(rollouts)
    hours = {b.policy: np.asarray(b.arrival_time_s, dtype=np.float64)[
        np.asarray(b.status) == Outcome.REACHED] / 3600.0 for b in batches}
    everything = np.concatenate(list(hours.values()))
    if bins is None:
        bins = (np.histogram_bin_edges(everything, bins=min(40, max(5, int(np.sqrt(
            everything.size))))) if everything.size else np.linspace(0.0, 1.0, 6))
    fig = Figure(figsize=(panel_width_in * len(batches), 3.2), layout="constrained")
    axes = fig.subplots(1, len(batches), squeeze=False, sharex=True, sharey=True).ravel()
    for ax, batch in zip(axes, batches, strict=True):
        values = hours[batch.policy]
        ax.hist(values, bins=bins, color="#4c72b0", edgecolor="white", linewidth=0.5)
        if values.size:
            median = float(np.median(values))
            ax.axvline(median, color=FINAL_COLOUR, lw=1.2)
            std = f", std {np.std(values, ddof=1):.0f} h" if values.size >= 2 else ""
            note = f"{values.size} reached\nmedian {median:.0f} h{std}"
        else:
            note = "no vehicle reached"
        ax.text(0.97, 0.95, note, transform=ax.transAxes, ha="right", va="top",
                fontsize="small", bbox={"fc": "white", "ec": "none", "alpha": 0.8})
        ax.set_title(_label(batch.policy))
        ax.set_xlabel("time to end region [h]")
    axes[0].set_ylabel("vehicles")
    axes[0].yaxis.set_major_locator(MaxNLocator(integer=True))
    return fig


def figure_estimate_errors(rollouts: Mapping[str, Rollouts] | Iterable[Rollouts]) -> Figure:
    """The horizontal error of the position steered by (estimate − truth, m) against the time
    since release (days): median and 10–90 % band over the vehicles still under way, per
    policy that steered by a position."""
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.subplots()
    drawn = 0
    for batch in _batches(rollouts):
        errors = batch.estimate_errors()
        slots = np.flatnonzero(np.isfinite(errors).any(axis=0))
        if not slots.size:
            continue
        days = np.array([np.median(batch.track_time_s[np.isfinite(errors[:, k]), k])
                         for k in slots]) / 86400.0
        low, median, high = np.nanpercentile(errors[:, slots], [10, 50, 90], axis=0)
        line, = ax.plot(days, median, lw=1.4, label=_label(batch.policy))
        ax.fill_between(days, low, high, color=line.get_color(), alpha=0.2, lw=0)
        drawn += 1
    if drawn:
        ax.legend(fontsize="small")
    else:
        ax.text(0.5, 0.5, "no decision was steered by a position", transform=ax.transAxes,
                ha="center", va="center")
    ax.set_xlabel("time since release [days]")
    ax.set_ylabel("position estimate error [m]")
    ax.set_ylim(bottom=0)
    return fig


# ---------------------------------------------------------------------- value and policy maps
def nearest_level(z_levels, z_m: float) -> int:
    """Index of the lattice level nearest ``z_m`` (m, negative down); an error when ``z_m``
    lies more than half a level spacing outside the levels (a single level is always taken)."""
    z_levels = np.asarray(z_levels, dtype=np.float64)
    if z_levels.ndim != 1 or z_levels.size == 0:
        raise ValueError(f"nearest_level: z levels must be a non-empty 1-D array, got shape "
                         f"{z_levels.shape}")
    k = int(np.argmin(np.abs(z_levels - z_m)))
    half_spacing = 0.5 * np.abs(np.diff(z_levels)).max() if z_levels.size > 1 else np.inf
    if abs(z_levels[k] - z_m) > half_spacing + 1e-9:
        raise ValueError(f"nearest_level: z = {z_m} m lies outside the lattice levels "
                         f"[{z_levels.min()}, {z_levels.max()}] m")
    return k


def _lattice_slice(x, y, z_levels, field, z_m: float, name: str
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    field = np.asarray(field, dtype=np.float64)
    z_levels = np.asarray(z_levels, dtype=np.float64)
    if field.shape != (z_levels.size, y.size, x.size):
        raise ValueError(f"{name}: array has shape {field.shape}, expected (nz, ny, nx) = "
                         f"{(z_levels.size, y.size, x.size)} from the lattice z, y, x")
    k = nearest_level(z_levels, z_m)
    return x, y, field[k], float(z_levels[k])


def _map_figure(x, y, cavity, regions, panel_width_in) -> tuple[Figure, object]:
    if cavity is not None:
        g = _geometry(cavity).grid
        aspect = (g.y_north - g.yg[0]) / (g.x_east - g.xg[0])
    else:
        aspect = (np.ptp(y) or 1.0) / (np.ptp(x) or 1.0)
    height = float(np.clip(panel_width_in * aspect, 2.5, 9.0))
    fig = Figure(figsize=(panel_width_in + 1.6, height + 1.0), layout="constrained")
    ax = fig.add_subplot()
    if cavity is not None:
        draw_cavity(ax, cavity, background="water", regions=regions)
    else:
        ax.set_facecolor("0.85")
        ax.set_aspect("equal")
        ax.set_xlabel("x [km]")
        ax.set_ylabel("y [km]")
    return fig, ax


def _mark(ax, xy: tuple[float, float], marker: str, colour: str, size: float,
          label: str) -> Line2D:
    """A point (local m) drawn on a map in km, black-edged; its legend handle."""
    ax.scatter([xy[0] / 1000], [xy[1] / 1000], s=size, marker=marker, c=colour,
               edgecolors="black", linewidths=0.8, zorder=5)
    return Line2D([], [], color="black", marker=marker, mfc=colour, ls="",
                  ms=np.sqrt(size) * 0.9, label=label)


def _finish_map(ax, cavity, regions, start_xy) -> None:
    handles = []
    if start_xy is not None:
        handles.append(_mark(ax, start_xy, "*", "white", 120, "release"))
    if cavity is not None:
        handles += _cavity_legend_handles(_geometry(cavity), regions)
        handles.append(Patch(color=WATER_COLOUR, label="water, no state at this depth"))
    if handles:
        ax.legend(handles=handles, loc="best", fontsize="small", framealpha=0.8)


def figure_value_map(x, y, z_levels, values, *, z_m: float, cavity=None,
                     regions: Sequence[Region] = (), start_xy: tuple[float, float] | None = None,
                     title: str | None = None, panel_width_in: float = 6.0) -> Figure:
    """The optimal value V* on the lattice level nearest ``z_m`` (paper Fig. 3).

    Args:
        x, y: lattice node coordinates (nx,), (ny,), local m.
        z_levels: lattice levels (nz,), m, negative down.
        values: (nz, ny, nx) V* per state, NaN where a node is not a state.
        z_m: depth to show, m (negative down); the nearest level is drawn.
        cavity: a Cavity or Geometry for the outline (optional).
    """
    x, y, layer, z_shown = _lattice_slice(x, y, z_levels, values, z_m, "figure_value_map")
    fig, ax = _map_figure(x, y, cavity, regions, panel_width_in)
    mesh = ax.pcolormesh(x / 1000, y / 1000, np.ma.masked_invalid(layer), shading="nearest",
                         cmap=cmocean.cm.thermal, rasterized=True)
    fig.colorbar(mesh, ax=ax, shrink=0.85, label="V* [reward units]")
    ax.set_title(title or f"State value V* at z = {z_shown:g} m")
    _finish_map(ax, cavity, regions, start_xy)
    return fig


def figure_policy_map(x, y, z_levels, depth_change, *, z_m: float, cavity=None,
                      regions: Sequence[Region] = (), start_xy: tuple[float, float] | None = None,
                      title: str | None = None, panel_width_in: float = 6.0) -> Figure:
    """The change in depth a* − z prescribed by the policy on the level nearest ``z_m`` (paper
    Fig. 4); positive is an ascent. Arguments as :func:`figure_value_map`, with
    ``depth_change`` (nz, ny, nx) in m, NaN where a node is not a state."""
    x, y, layer, z_shown = _lattice_slice(x, y, z_levels, depth_change, z_m,
                                          "figure_policy_map")
    fig, ax = _map_figure(x, y, cavity, regions, panel_width_in)
    finite = layer[np.isfinite(layer)]
    steps = np.unique(finite)
    reach = float(np.abs(finite).max()) if finite.size else 1.0
    reach = reach or 1.0
    if 0 < steps.size <= 15:
        # discrete moves (multiples of the vertical stride): one colour per move
        edges = np.concatenate([[steps[0] - 0.5], 0.5 * (steps[1:] + steps[:-1]),
                                [steps[-1] + 0.5]])
        cmap = ListedColormap(cmocean.cm.balance(0.5 + 0.5 * steps / reach))
        norm = BoundaryNorm(edges, cmap.N)
        mesh = ax.pcolormesh(x / 1000, y / 1000, np.ma.masked_invalid(layer),
                             shading="nearest", cmap=cmap, norm=norm, rasterized=True)
        bar = fig.colorbar(mesh, ax=ax, shrink=0.85, ticks=steps)
        bar.ax.set_yticklabels([f"{s:+g}" for s in steps])
    else:
        mesh = ax.pcolormesh(x / 1000, y / 1000, np.ma.masked_invalid(layer),
                             shading="nearest", cmap=cmocean.cm.balance, vmin=-reach,
                             vmax=reach, rasterized=True)
        bar = fig.colorbar(mesh, ax=ax, shrink=0.85)
    bar.set_label("a* − z [m] (+ ascend, − descend)")
    ax.set_title(title or f"Policy: depth change a* − z at z = {z_shown:g} m")
    _finish_map(ax, cavity, regions, start_xy)
    return fig


def figure_release_map(lattice, reach_any: np.ndarray, candidates: np.ndarray, *,
                       cavity=None, regions: Sequence[Region] = (),
                       recommended_xy: tuple[float, float] | None = None,
                       start_xy: tuple[float, float] | None = None,
                       panel_width_in: float = 6.0) -> Figure:
    """The release-probability map: for every lattice column, the highest probability over
    its levels that the MDP policy reaches an end region within the horizon (the planning
    model's forecast, ``planning.reach``), with the candidate release columns (over open
    water) outlined, the recommended release point and the mission's start.

    Args:
        lattice: the planning lattice (``icenav.planning.Lattice``), local m.
        reach_any: (n_states,) reach probability of every state.
        candidates: state indices of the candidate release points.
        recommended_xy, start_xy: local m.
    """
    reach_any = np.asarray(reach_any, dtype=np.float64)
    index = np.asarray(lattice.state_index)
    field = np.full(index.shape, np.nan)
    field[index >= 0] = reach_any[index[index >= 0]]
    best = np.full(field.shape[1:], np.nan)
    has_state = np.isfinite(field).any(axis=0)
    best[has_state] = np.nanmax(field[:, has_state], axis=0)
    x, y = np.asarray(lattice.x), np.asarray(lattice.y)
    fig, ax = _map_figure(x, y, cavity, regions, panel_width_in)
    mesh = ax.pcolormesh(x / 1000, y / 1000, np.ma.masked_invalid(best), shading="nearest",
                         cmap=cmocean.cm.haline, vmin=0.0, vmax=1.0, rasterized=True)
    fig.colorbar(mesh, ax=ax, shrink=0.85, label="P(reach) from the best depth")
    columns = np.unique(lattice.state_column[np.asarray(candidates, dtype=np.int64)])
    nx = x.size
    ax.scatter(x[columns % nx] / 1000, y[columns // nx] / 1000, s=14, marker="s",
               facecolors="none", edgecolors="black", linewidths=0.5, zorder=4)
    handles = [Line2D([], [], color="black", marker="s", mfc="none", ls="", ms=5,
                      label="candidate release column")]
    if start_xy is not None:
        handles.append(_mark(ax, start_xy, "^", "white", 70, "mission start"))
    if recommended_xy is not None:  # drawn over the start where they coincide
        handles.append(_mark(ax, recommended_xy, "*", "#ffd700", 160, "recommended release"))
    if cavity is not None:
        handles += _cavity_legend_handles(_geometry(cavity), regions)
    ax.legend(handles=handles, loc="best", fontsize="small", framealpha=0.8)
    ax.set_title("Release map: forecast reach probability of the MDP policy")
    return fig


def figure_release_times(by_release_time: Sequence[Mapping], policy: str = "mdp") -> Figure:
    """Reached fraction (Wilson 95 % intervals) of each flight of ``policy`` by release time
    (days of the record): ``by_release_time`` rows as ``icenav.experiment.release`` writes
    them."""
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.add_subplot()
    names = [k for k in by_release_time[0] if k not in ("from_day", "to_day")]
    centre = np.array([0.5 * (row["from_day"] + row["to_day"]) for row in by_release_time])
    width = np.array([row["to_day"] - row["from_day"] for row in by_release_time])
    for offset, name in zip(np.linspace(-0.12, 0.12, len(names)), names, strict=True):
        cells = [row[name] for row in by_release_time]
        fraction = np.array([np.nan if c["reached_fraction"] is None else c["reached_fraction"]
                             for c in cells])
        ci = np.array([[np.nan, np.nan] if c["reached_ci95"] is None else c["reached_ci95"]
                       for c in cells])
        ax.errorbar(centre + offset * width, 100 * fraction,
                    yerr=100 * np.abs(np.vstack([fraction - ci[:, 0], ci[:, 1] - fraction])),
                    marker="o", capsize=3, ls="-", label=name)
    ax.set_xlabel("release time [days of the record]")
    ax.set_ylabel("reached [%]")
    ax.set_ylim(0, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    ax.set_title(f"{_label(policy)} flown in the truth, by release time")
    return fig


def figure_release_sweep(sweep: Mapping, bin_days: np.ndarray) -> Figure:
    """The release sweep (``icenav.experiment.release``): for every candidate column (rows,
    ordered along y, then x, in the dataset's coordinates), its forecast beside the fraction of
    its flights that reached an end region, overall and in each release-time bin
    (``bin_days``: the bins' edges, days of the record)."""
    rows = sorted(sweep["rows"], key=lambda r: (r["native"][1], r["native"][0]))
    flown = np.array([[np.nan if v is None else v for v in r["flown_by_bin"]] for r in rows])
    table = np.column_stack([[r["forecast_reached"] for r in rows],
                             [r["flown_reached"] for r in rows], flown])
    fig = Figure(figsize=(7.0, max(3.5, 0.05 * len(rows) + 1.5)), layout="constrained")
    ax = fig.add_subplot()
    image = ax.imshow(100 * table, aspect="auto", cmap="viridis", vmin=0, vmax=100,
                      interpolation="nearest")
    bins = [f"{a:.0f}–{b:.0f} d" for a, b in zip(bin_days[:-1], bin_days[1:], strict=True)]
    ax.set_xticks(np.arange(table.shape[1]), ["forecast", "flown", *bins], rotation=45,
                  ha="right")
    ax.axvline(1.5, color="white", lw=2)
    step = max(1, len(rows) // 12)
    ax.set_yticks(np.arange(0, len(rows), step),
                  [f"{r['native'][0]:.5g}, {r['native'][1]:.5g}, {r['native'][2]:.0f} m"
                   for r in rows[::step]], fontsize="x-small")
    ax.set_ylabel("candidate column: best depth (x, y, z)")
    fig.colorbar(image, ax=ax, label="reached [%]")
    n = sweep["vehicles_per_column"]
    rho = sweep["spearman_forecast_flown"]
    ax.set_title(f"Release sweep: {n} vehicles per column ({_label(sweep['policy'])}), "
                 "by release time"
                 + ("" if rho is None else f" (Spearman ρ forecast/flown {rho:.2f})"),
                 fontsize="medium")
    return fig


def write_release_figures(folder: str | Path, lattice, reach_any: np.ndarray,
                          candidates: np.ndarray, cavity=None, *,
                          regions: Sequence[Region] = (),
                          recommended_xy: tuple[float, float] | None = None,
                          start_xy: tuple[float, float] | None = None,
                          by_release_time: Sequence[Mapping] = (), sweep: Mapping | None = None,
                          bin_days: np.ndarray | None = None, policy: str = "mdp",
                          caption: str | None = None, dpi: int = 150) -> dict[str, Path]:
    """Write ``release_map.png`` (``figure_release_map``) and, with ``by_release_time``,
    ``release_times.png``, and with a ``sweep`` over some column, ``release_sweep.png``
    (``figure_release_sweep``) into ``folder``, under ``caption``; ``policy``: the flights'."""
    folder = Path(folder)
    paths = {"release_map": save_figure(_captioned(figure_release_map(
        lattice, reach_any, candidates, cavity=cavity, regions=regions,
        recommended_xy=recommended_xy, start_xy=start_xy), caption),
        folder / "release_map.png", dpi)}
    if by_release_time:
        paths["release_times"] = save_figure(_captioned(figure_release_times(
            by_release_time, policy), caption), folder / "release_times.png", dpi)
    if sweep is not None and sweep["rows"]:
        paths["release_sweep"] = save_figure(_captioned(figure_release_sweep(sweep, bin_days),
                                                        caption),
                                             folder / "release_sweep.png", dpi)
    return paths


def figure_fleet(assignments: Mapping[str, Mapping]) -> Figure:
    """The fleet's coverage: for each assignment (``icenav.experiment.fleet``), the expected
    number of distinct zones reached (independent vehicles) beside the simulated one (mean
    over the released fleets, 95 % interval), and each zone's simulated coverage."""
    labels = list(assignments)
    zones = list(next(iter(assignments.values()))["zones"])
    fig = Figure(figsize=(9.0, 3.8), layout="constrained")
    left, right = fig.subplots(1, 2)
    where = np.arange(len(labels))
    expected = [assignments[k]["expected_zones"] for k in labels]
    simulated = np.array([assignments[k]["simulated_zones"] for k in labels])
    ci = np.array([assignments[k]["simulated_zones_ci95"] for k in labels])
    left.bar(where - 0.2, expected, 0.4, label="expected (independent vehicles)",
             color="#9ecae1")
    left.bar(where + 0.2, simulated, 0.4, label="simulated", color="#08519c",
             yerr=np.abs(np.vstack([simulated - ci[:, 0], ci[:, 1] - simulated])), capsize=3)
    names = [k.replace(" ", "\n") for k in labels]
    left.set_xticks(where, [f"{name}\n" + "/".join(str(n) for n in assignments[k]["vehicles"]
                                                    .values())
                            for name, k in zip(names, labels, strict=True)])
    left.set_ylabel("distinct zones reached")
    left.set_ylim(0, len(zones) + 0.2)
    left.legend(fontsize="small", loc="lower right")
    left.set_title("Fleet coverage (vehicles per zone below)")
    width = 0.8 / len(zones)
    for z, name in enumerate(zones):
        covered = [100 * assignments[k]["zones"][name]["simulated_covered"] for k in labels]
        right.bar(where + (z - (len(zones) - 1) / 2) * width, covered, width, label=name)
    right.set_xticks(where, names)
    right.set_ylabel("fleets reaching the zone [%]")
    right.set_ylim(0, 125)
    right.set_yticks(np.arange(0, 101, 20))
    right.legend(fontsize="small", loc="upper center", ncols=min(len(zones), 3))
    right.set_title("Simulated coverage per zone")
    return fig


def write_fleet_figure(path: str | Path, assignments: Mapping[str, Mapping], *,
                       caption: str | None = None, dpi: int = 150) -> Path:
    """Write ``figure_fleet`` to ``path`` under ``caption``."""
    return save_figure(_captioned(figure_fleet(assignments), caption), path, dpi)


def lattice_maps(store) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A solved policy (``icenav.planning.store.PolicyStore``) as lattice arrays for the maps.

    Returns:
        x (nx,), y (ny,), z (nz,): lattice node coordinates, m.
        value: (nz, ny, nx) V* per state, NaN where a node is not a state.
        depth_change: (nz, ny, nx) a* − z per state, m (positive: ascend), NaN elsewhere.
    """
    lattice = store.lattice
    index = np.asarray(lattice.state_index)
    is_state = index >= 0
    states = index[is_state]
    node_z = np.broadcast_to(lattice.z[:, None, None], index.shape)[is_state]
    value = np.full(index.shape, np.nan)
    value[is_state] = store.value[states]
    depth_change = np.full(index.shape, np.nan)
    depth_change[is_state] = store.levels[store.action[states]] - node_z
    return lattice.x, lattice.y, lattice.z, value, depth_change


def busiest_level(values: np.ndarray, z_levels) -> float:
    """z (m) of the lattice level holding the most states (finite entries of ``values``)."""
    counts = np.isfinite(np.asarray(values)).reshape(len(z_levels), -1).sum(axis=1)
    return float(np.asarray(z_levels)[int(np.argmax(counts))])


# ---------------------------------------------------------------------- writing
def save_figure(fig: Figure, path: str | Path, dpi: int = 150) -> Path:
    """Save ``fig`` as PNG (atomically) at ``dpi``; the image is figsize × dpi pixels."""
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=dpi, format="png")
    return Path(path)


def _captioned(fig: Figure, caption: str | None) -> Figure:
    """``fig`` with ``caption`` (e.g. what was planned on and flown in) as its overall title."""
    if caption:
        fig.suptitle(caption, fontsize="small")
    return fig


def write_policy_maps(folder: str | Path, store, cavity=None, *, z_m: float | None = None,
                      regions: Sequence[Region] = (),
                      start_xy: tuple[float, float] | None = None,
                      caption: str | None = None, dpi: int = 150) -> dict[str, Path]:
    """Write ``value_map.png`` and ``policy_map.png`` of a PolicyStore into ``folder`` at the
    level nearest ``z_m`` (default: the level with the most states), under ``caption``."""
    folder = Path(folder)
    x, y, z, value, depth_change = lattice_maps(store)
    z_m = busiest_level(value, z) if z_m is None else z_m
    common = {"z_m": z_m, "cavity": cavity, "regions": regions, "start_xy": start_xy}
    return {
        "value_map": save_figure(_captioned(figure_value_map(x, y, z, value, **common),
                                            caption), folder / "value_map.png", dpi),
        "policy_map": save_figure(_captioned(figure_policy_map(x, y, z, depth_change, **common),
                                             caption), folder / "policy_map.png", dpi),
    }


def write_leg_trajectories(path: str | Path,
                           rollouts: Mapping[str, Rollouts] | Iterable[Rollouts], cavity, *,
                           regions: Sequence[Region] = (), caption: str | None = None,
                           dpi: int = 150) -> Path:
    """Write the trajectories of one leg of a mission (``figure_trajectories``) to ``path``
    under ``caption``."""
    return save_figure(_captioned(figure_trajectories(_batches(rollouts), cavity,
                                                      regions=regions), caption), path, dpi)


def write_figures(folder: str | Path, rollouts: Mapping[str, Rollouts] | Iterable[Rollouts],
                  cavity, *, regions: Sequence[Region] = (), caption: str | None = None,
                  dpi: int = 150) -> dict[str, Path]:
    """Write ``trajectories.png``, ``arrival_times.png`` and ``estimate_errors.png`` into
    ``folder`` (``cavity``: a Cavity, its Geometry, or ``None`` to draw the tracks without the
    cavity), under ``caption``."""
    folder = Path(folder)
    batches = _batches(rollouts)
    return {
        "trajectories": save_figure(_captioned(figure_trajectories(batches, cavity,
                                                                   regions=regions), caption),
                                    folder / "trajectories.png", dpi),
        "arrival_times": save_figure(_captioned(figure_arrival_times(batches), caption),
                                     folder / "arrival_times.png", dpi),
        "estimate_errors": save_figure(_captioned(figure_estimate_errors(batches), caption),
                                       folder / "estimate_errors.png", dpi),
    }
