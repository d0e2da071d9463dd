"""Planning pipeline figures: time and peak memory per stage, solver methods, and icenav's value
iteration against mdptoolbox-hiive's on the same MDP.

Scales (both on the built-in synthetic Pine-Island-like cavity, 80 km x 48 km, 37 levels,
480 snapshots; 20 % of them sampled, i.e. 96 samples per state):

- ``default``: ``PlannerConfig()`` as shipped on this scenario (its grid-fitted 1000 m x 25 m
  stride);
- ``pig``: a 500 m x 25 m stride, ≥ 150 000 states (the paper's Pine Island problem size);
- ``million``: a 190 m x 25 m stride, 1.09 M states (run it with
  ``--methods modified-policy-iteration --no-toolbox``: the others take many minutes there).

For each scale it builds lattice → flow statistics → MDP, solves with every method, writes and
reads the policy store, then exports the MDP as mdptoolbox's per-action sparse matrices (plus
absorbing failure / end states; ``GuidanceMDP.action_matrices``) and runs
``hiive.mdptoolbox.mdp.ValueIteration`` on it with the same tolerance as icenav's
``value-iteration`` (hiive stops when span(V_k+1 − V_k) < ε(1 − γ)/γ, so ε = tol·γ/(1 − γ)),
starting both from V = 0, and checks the two policies agree. hiive's constructor computes an
iteration bound (``_boundIter``) by slicing every column of every P_a in Python — hours at this
size — so it is skipped (``max_iter`` given explicitly); its check of P and R (which densifies)
is skipped with ``skip_check=True``. Only ``run()`` is timed.

Memory: "traced" is the peak of Python/numpy allocations during the stage (tracemalloc; numba's
and SuperLU's own allocations are not traced); "max RSS" is the process's high-water mark after
the stage (resource.getrusage), which includes everything.

The toolbox comparison can use its own discount (``--toolbox-gamma``, default: the planner's):
mdptoolbox needs as many sweeps as icenav's value iteration, thousands at γ = 0.998.

Usage: python benchmarks/bench_solver.py [--scales default pig million] [--gamma G]
                                         [--toolbox-gamma pig=0.99] [--no-toolbox]
                                         [--methods M ...]

Measured (2 shared cores of a virtual machine whose speed varies by ±30 % from run to run,
γ = 0.998, tolerance 1e-4; each ratio from one run of both solvers in the same process):
default scale, 39 995 states — modified policy iteration 0.56 s (22 backups + 968 evaluation
sweeps), policy iteration 2.3 s, value iteration 5.9 s (917 sweeps), mdptoolbox 17.3 s
(917 sweeps): the default solver 30.7x mdptoolbox; pig scale, 158 521 states, 3.35 M kernel
non-zeros — modified policy iteration 5.1 s (23 + 1064), value iteration 37 s (1670 sweeps),
policy iteration 39 s, mdptoolbox 184 s (1670 sweeps, 57.5 M non-zeros in its 44 matrices;
2.8 GB max RSS): the default solver 36.0x; mdptoolbox's policy is icenav value iteration's at
100 % of states and modified policy iteration's at 99.999 % (2 near-ties within the error
bound); million scale, 1 094 012 states, 53.9 M non-zeros — modified policy iteration 78 s
(33 + 1318), 5.4 GB max RSS for the whole benchmark. Before the policy evaluations swept the
policy's own state-space system in parallel (they swept the kernel's rows, serially): pig scale
10.5 s (25 + 1635) against mdptoolbox 154 s (14.6x) on the same machine; with the parallel
sweeps but before the extrapolation and the merge into kept buffers, million scale 117 s
(39 + 2016).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import resource
import tempfile
import time
import tracemalloc

import numba
import numpy as np
from hiive.mdptoolbox.mdp import ValueIteration

from icenav.config import PlannerConfig, VehicleConfig
from icenav.ocean.regions import grounding_zone
from icenav.ocean.synthetic import synthetic_cavity
from icenav.planning import (
    DEFAULT_METHOD,
    METHODS,
    FlowStatistics,
    GuidanceMDP,
    Lattice,
    PolicyStore,
    solve,
)

SCALES = {"default": {"stride_xy_m": 1000.0}, "pig": {"stride_xy_m": 500.0},
          "million": {"stride_xy_m": 190.0}}


class _ToolboxValueIteration(ValueIteration):
    """hiive's value iteration without its Python-loop iteration bound (see the docstring)."""

    def _boundIter(self, epsilon):  # noqa: N802 (hiive's name)
        pass


@contextlib.contextmanager
def stage(name: str, rows: list):
    tracemalloc.reset_peak()
    start = time.perf_counter()
    info: dict = {}
    yield info
    seconds = time.perf_counter() - start
    peak = tracemalloc.get_traced_memory()[1]
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    rows.append((name, seconds, peak, rss, info.get("note", "")))
    print(f"  {name:<34s} {seconds:9.2f} s  traced {peak / 2**20:8.1f} MiB  "
          f"max RSS {rss / 2**20:8.1f} MiB  {info.get('note', '')}", flush=True)


def run_scale(label: str, cavity, gamma: float, toolbox_gamma: float | None,
              methods: list[str]) -> None:
    planner = PlannerConfig(discount=gamma, **SCALES[label])
    vehicle = VehicleConfig()
    print(f"\n== scale {label!r}: stride {planner.stride_xy_m:g} x {planner.stride_z_m:g} m, "
          f"γ = {gamma}, tolerance {planner.tolerance:g}, numba threads "
          f"{numba.get_num_threads()}", flush=True)
    rows: list = []
    regions = [grounding_zone(cavity.geometry, planner.grounding_zone_km, planner.end_reward)]
    with stage("lattice", rows) as info:
        lattice = Lattice.build(cavity.geometry, regions, planner.stride_xy_m,
                                planner.stride_z_m, vehicle.depth_rating_m,
                                sea_margin_m=planner.sea_margin_km * 1000.0)
        info["note"] = (f"{lattice.n_states} states, nodes {lattice.shape}, "
                        f"{int((lattice.kind == 2).sum())} end nodes")
    with stage("flow statistics", rows) as info:
        stats = FlowStatistics.compute(lattice, cavity.flow, planner.sample_fraction,
                                       progress=False)
        info["note"] = (f"{stats.n_samples} samples/state, {stats.nbytes / 2**20:.1f} MiB of "
                        "samples")
    with stage("mdp build", rows) as info:
        mdp = GuidanceMDP.build(lattice, cavity.geometry, stats, planner, vehicle)
        s = mdp.summary()
        info["note"] = (f"{s['state_action_pairs']} (s, a) pairs, kernel {s['kernel_rows']} "
                        f"rows x {lattice.n_columns} columns, {s['kernel_nonzeros']} non-zeros")
    solutions = {}
    for method in methods:
        with stage(f"solve {method}", rows) as info:
            sol = solve(mdp, tolerance=planner.tolerance, max_iterations=planner.max_iterations,
                        method=method)
            solutions[method] = sol
            unit = "evaluations" if method == "policy-iteration" else "backups"
            info["note"] = (f"{sol.iterations} {unit}"
                            + (f" + {sol.evaluation_sweeps} evaluation sweeps"
                               if sol.evaluation_sweeps else "")
                            + f", residual {sol.residuals[-1]:.2e}, bound {sol.error_bound:.2e}")
    reference = solutions.get("policy-iteration", solutions[methods[-1]])
    for method, sol in solutions.items():
        gap = np.max(np.abs(sol.value - reference.value))
        print(f"    {method:<25s} max |V − V_ref| = {gap:.2e}  (bound {sol.error_bound:.2e}); "
              f"same action at {np.mean(sol.action == reference.action) * 100:.2f} % of states")
    best = reference
    with tempfile.TemporaryDirectory() as folder, stage("policy store save + load", rows) as info:
        store = PolicyStore(lattice=lattice, value=best.value, q=best.q, action=best.action,
                            failure_penalty=planner.failure_penalty, discount=gamma,
                            parameters={"planner": planner.model_dump(),
                                        "vehicle": vehicle.model_dump()},
                            solver=best.describe(), residuals=best.residuals)
        path = store.save(os.path.join(folder, "policy.nc"))
        PolicyStore.load(path)
        info["note"] = f"{os.path.getsize(path) / 2**20:.1f} MiB NetCDF"
    fastest = min(solutions, key=lambda m: solutions[m].seconds)
    print(f"    fastest: {fastest} ({solutions[fastest].seconds:.2f} s); "
          + ", ".join(f"{m} {s.seconds / solutions[fastest].seconds:.1f}x slower"
                      for m, s in solutions.items() if m != fastest))
    if toolbox_gamma is None:
        return
    if toolbox_gamma != gamma or "value-iteration" not in solutions:
        mdp = dataclasses.replace(mdp, discount=toolbox_gamma)
        print(f"  -- mdptoolbox comparison at γ = {toolbox_gamma} (same MDP otherwise)")
        with stage(f"solve value-iteration γ={toolbox_gamma}", rows) as info:
            ours = solve(mdp, tolerance=planner.tolerance,
                         max_iterations=planner.max_iterations, method="value-iteration")
            info["note"] = f"{ours.iterations} backups"
    else:
        ours = solutions["value-iteration"]
    gamma = toolbox_gamma
    with stage("mdptoolbox export", rows) as info:
        matrices, rewards = mdp.action_matrices()
        nnz = sum(m.nnz for m in matrices)
        info["note"] = f"{len(matrices)} actions, {nnz} non-zeros in all"
    epsilon = planner.tolerance * gamma / (1.0 - gamma)
    with stage("mdptoolbox ValueIteration.run", rows) as info:
        tool = _ToolboxValueIteration(matrices, rewards, gamma, epsilon=epsilon,
                                      max_iter=planner.max_iterations, skip_check=True)
        start = time.perf_counter()
        tool.run()
        tool_seconds = time.perf_counter() - start
        info["note"] = f"{tool.iter} iterations"
    n = mdp.n_states
    tool_v, tool_a = np.asarray(tool.V)[:n], np.asarray(tool.policy)[:n]
    same = tool_a == ours.action
    loss = ours.value - ours.q[np.arange(n), tool_a]
    print(f"    speed: icenav value-iteration {ours.seconds:.2f} s ({ours.iterations} sweeps) vs "
          f"mdptoolbox {tool_seconds:.2f} s ({tool.iter} sweeps): "
          f"{tool_seconds / ours.seconds:.1f}x faster per solve, "
          f"{(tool_seconds / tool.iter) / (ours.seconds / ours.iterations):.1f}x per sweep")
    if toolbox_gamma == planner.discount and DEFAULT_METHOD in solutions:
        default = solutions[DEFAULT_METHOD]
        print(f"    default solver ({DEFAULT_METHOD}) {default.seconds:.2f} s vs mdptoolbox "
              f"{tool_seconds:.2f} s: {tool_seconds / default.seconds:.1f}x faster; same action "
              f"at {np.mean(tool_a == default.action) * 100:.3f} % of states")
    print(f"    policy: same action at {same.mean() * 100:.3f} % of states; where they differ, "
          f"the toolbox action loses at most {loss.max():.2e} in icenav's Q (error bound "
          f"{ours.error_bound:.2e}); max |V_icenav − V_toolbox| = "
          f"{np.max(np.abs(tool_v - ours.value)):.2e}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scales", nargs="+", choices=list(SCALES),
                        default=["default", "pig"])
    parser.add_argument("--gamma", type=float, default=PlannerConfig().discount)
    parser.add_argument("--toolbox-gamma", nargs="*", default=[],
                        help="SCALE=GAMMA discount of the mdptoolbox comparison per scale")
    parser.add_argument("--no-toolbox", action="store_true", help="skip mdptoolbox-hiive")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS),
                        help="solvers to run (the reference of the comparisons: policy "
                             "iteration when run, else the last)")
    args = parser.parse_args()
    toolbox_gamma = {label: args.gamma for label in SCALES}
    toolbox_gamma.update({k: float(v) for k, v in (item.split("=") for item in args.toolbox_gamma)})
    tracemalloc.start()
    start = time.perf_counter()
    cavity = synthetic_cavity()
    print(f"synthetic cavity: grid {cavity.grid.shape}, {len(cavity.flow.times)} snapshots, "
          f"built in {time.perf_counter() - start:.1f} s; load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores", flush=True)
    for label in args.scales:
        run_scale(label, cavity, args.gamma, None if args.no_toolbox else toolbox_gamma[label],
                  args.methods)
    print(f"\nload average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
