"""icenav.planning: the stochastic flow MDP on a lattice and its approximate dynamic programming
solution (Rossi et al., "Continuous-space MDP", "Approximate Dynamic Programming Solution").

``plan`` runs the whole pipeline: :class:`Lattice` → :class:`FlowStatistics` →
:class:`GuidanceMDP` → :func:`solve` → :class:`PolicyStore`.
"""

from icenav.planning.flowstats import FlowStatistics
from icenav.planning.lattice import Lattice, NodeKind
from icenav.planning.mdp import GuidanceMDP
from icenav.planning.solve import (
    DEFAULT_METHOD,
    METHODS,
    Plan,
    Solution,
    plan,
    regime_switching,
    solve,
    worst_case,
)
from icenav.planning.store import PolicyStore

__all__ = [
    "DEFAULT_METHOD",
    "METHODS",
    "FlowStatistics",
    "GuidanceMDP",
    "Lattice",
    "NodeKind",
    "Plan",
    "PolicyStore",
    "Solution",
    "plan",
    "regime_switching",
    "solve",
    "worst_case",
]
