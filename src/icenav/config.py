"""Every tunable parameter of icenav, with its default, units and source, in one place.

The paper (Rossi et al.) fixes the lattice stride (840 × 840 × 25 m), the sample fraction (20 %),
the belief (σ 1000 m horizontal, 3 m vertical) and the experiment protocol (500 rollouts, random
start time, 3-month limit). It does not state the decision period, the vertical rates, the
energy costs, the rewards or the discount; the defaults below are chosen for a profiling float
such as EM-APEX or IceNode and say where they come from. All models reject unknown keys.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class VehicleConfig(_Strict):
    """A buoyancy-controlled vehicle.

    Attributes:
        depth_rating_m: deepest allowed depth, m (positive number; states below −rating are
            excluded). EM-APEX floats are rated to 2000 dbar.
        ascent_rate_m_s: fastest buoyancy-driven ascent relative to the water, m/s. Profiling
            floats move vertically at about 0.1 m/s.
        descent_rate_m_s: fastest descent relative to the water, m/s (positive number).
        hotel_power_w: constant electrical load (computing, acoustic localisation), W. Float
            electronics draw a few tenths of a watt.
        ascent_energy_j_per_m: pump energy per metre of commanded ascent, J/m (pumping oil out
            against ~1e7 Pa costs ~2.5 J/m at 100 % efficiency; ~20 J/m at a realistic 12 %).
            Descent is free (a valve lets the water pressure push the oil back).
    """

    depth_rating_m: float = Field(2000.0, gt=0)
    ascent_rate_m_s: float = Field(0.1, gt=0)
    descent_rate_m_s: float = Field(0.1, gt=0)
    hotel_power_w: float = Field(0.3, ge=0)
    ascent_energy_j_per_m: float = Field(20.0, ge=0)


class PlannerConfig(_Strict):
    """The MDP and its approximate dynamic programming solution.

    Attributes:
        decision_period_s: δ, time between depth commands, s. 4 h makes a typical 5 cm/s
            current move the vehicle about one paper-stride (720 m) per step.
        discount: γ per decision step, in (0, 1).
        stride_xy_m: horizontal lattice spacing, m (paper: 840 m).
        stride_z_m: vertical lattice spacing, m (paper: 25 m).
        sample_fraction: fraction of the record's snapshots, evenly spaced, whose velocities
            form each state's empirical flow distribution (paper: 0.2).
        end_reward: lump reward for reaching an end region (reward units).
        failure_penalty: lump reward (negative) for leaving navigable water.
        energy_weight_per_kj: reward units lost per kJ of energy used; with the vehicle's hotel
            power this gives e_h, with its ascent energy α_b (per metre).
        tolerance: value iteration stops when the Bellman residual ‖V_{k+1} − V_k‖∞ is below
            this (reward units); then ‖V − V*‖∞ ≤ γ·tol/(1 − γ).
        max_iterations: hard cap on value-iteration sweeps.
        grounding_zone_km: the automatic end region is navigable water within this distance of
            the grounding line.
    """

    decision_period_s: float = Field(4 * 3600.0, gt=0)
    discount: float = Field(0.99, gt=0, lt=1)
    stride_xy_m: float = Field(1000.0, gt=0)
    stride_z_m: float = Field(25.0, gt=0)
    sample_fraction: float = Field(0.2, gt=0, le=1)
    end_reward: float = 100.0
    failure_penalty: float = Field(-100.0, le=0)
    energy_weight_per_kj: float = Field(0.01, ge=0)
    tolerance: float = Field(1e-4, gt=0)
    max_iterations: int = Field(20_000, gt=0)
    grounding_zone_km: float = Field(5.0, gt=0)


class LocalisationConfig(_Strict):
    """The vehicle's position estimate, used by QMDP.

    Attributes:
        sigma_x_m, sigma_y_m, sigma_z_m: standard deviations of the Gaussian belief and of the
            fix error, m (paper: 1000, 1000, 3; EM-APEX acoustic ranging).
        noise_model: ``"independent"`` — each decision's fix error is drawn afresh;
            ``"correlated"`` — the error follows a first-order autoregression with e-folding
            time ``correlation_time_s``.
        correlation_time_s: e-folding time of a correlated fix error, s.
        quadrature_points: Gauss–Hermite points per axis for the belief expectation (3 → 27
            points).
    """

    sigma_x_m: float = Field(1000.0, ge=0)
    sigma_y_m: float = Field(1000.0, ge=0)
    sigma_z_m: float = Field(3.0, ge=0)
    noise_model: Literal["independent", "correlated"] = "independent"
    correlation_time_s: float = Field(86400.0, gt=0)
    quadrature_points: int = Field(3, ge=1, le=9)


POLICY_NAMES = ("uncontrolled", "depth_fraction", "mdp", "qmdp")


class ExperimentConfig(_Strict):
    """The Monte Carlo protocol of the paper.

    Attributes:
        rollouts: vehicles per policy (paper: 500).
        horizon_days: time limit of each rollout, days (paper: 3 months).
        seed: seed of every random draw (start times, fix errors).
        policies: which policies to run.
        depth_fraction: depth held by the depth-fraction policy, as a fraction of the water
            column measured down from the ceiling (EM-APEX Dotson 2019: 0.75).
        integrator: ``"rk4"`` (space and time) or ``"euler"``.
        max_cell_fraction: the internal step moves a vehicle at most this fraction of a model
            cell at the fastest current of the record.
        cyclic: loop a record shorter than the horizon.
        sea_margin_km: a vehicle in open (ice-free) water farther than this from the ice front
            counts as swept to sea.
    """

    rollouts: int = Field(500, gt=0)
    horizon_days: float = Field(90.0, gt=0)
    seed: int = 0
    policies: tuple[Literal["uncontrolled", "depth_fraction", "mdp", "qmdp"], ...] = POLICY_NAMES
    depth_fraction: float = Field(0.75, ge=0, le=1)
    integrator: Literal["rk4", "euler"] = "rk4"
    max_cell_fraction: float = Field(0.25, gt=0, le=1)
    cyclic: bool = False
    sea_margin_km: float = Field(5.0, ge=0)

    @model_validator(mode="after")
    def _unique_policies(self) -> ExperimentConfig:
        if len(set(self.policies)) != len(self.policies):
            raise ValueError(f"policies must not repeat, got {self.policies}")
        return self
