"""icenav.report: the experiment's results table (text/CSV/JSON), figures and CF trajectories."""

from icenav.atomic import atomic_path, write_bytes, write_text
from icenav.report.figures import (
    depth_change_class,
    draw_cavity,
    figure_arrival_times,
    figure_policy_map,
    figure_trajectories,
    figure_value_map,
    lattice_maps,
    save_figure,
    trajectory_segments,
    write_figures,
    write_policy_maps,
)
from icenav.report.table import (
    format_table,
    read_results,
    summarise,
    summarise_all,
    table_csv,
    wilson_interval,
    write_results,
    write_table,
)
from icenav.report.trajectories import (
    read_trajectories,
    read_trajectory_parameters,
    write_trajectories,
)

__all__ = [
    "atomic_path", "write_bytes", "write_text",
    "depth_change_class", "draw_cavity", "figure_arrival_times", "figure_policy_map",
    "figure_trajectories", "figure_value_map", "lattice_maps", "save_figure",
    "trajectory_segments", "write_figures", "write_policy_maps",
    "format_table", "read_results", "summarise", "summarise_all", "table_csv",
    "wilson_interval", "write_results", "write_table",
    "read_trajectories", "read_trajectory_parameters", "write_trajectories",
]
