"""icenav.report: the experiment's results table (text/CSV/JSON), figures, CF trajectories and
a sweep's table and figure (``icenav.report.sweep``)."""

from icenav.report.figures import write_figures, write_policy_maps
from icenav.report.table import (
    format_table,
    oracle_summary,
    read_results,
    summarise_all,
    with_regret,
    write_results,
    write_table,
)
from icenav.report.trajectories import (
    read_trajectories,
    read_trajectory_parameters,
    write_trajectories,
)

__all__ = ["format_table", "oracle_summary", "read_results", "read_trajectories",
           "read_trajectory_parameters", "summarise_all", "with_regret", "write_figures",
           "write_policy_maps", "write_results", "write_table", "write_trajectories"]
