"""Every tunable parameter of icenav, with its default, units and source, in one place.

The paper (Rossi et al.) fixes the lattice stride (840 × 840 × 25 m), the sample fraction (20 %),
the belief (σ 1000 m horizontal, 3 m vertical) and the experiment protocol (500 rollouts, random
start time, 3-month limit). It does not state the decision period, the vertical rates, the
energy costs, the rewards or the discount; the defaults below are chosen for a profiling float
such as EM-APEX or IceNode and say where they come from. All models reject unknown keys.

The mission schema (``DataConfig``, ``StartConfig``, ``EndRegionConfig`` and ``Mission``, the
sections of a mission file) lives here too, on the same base class. The module is longer than
most (~600 lines) because these docstrings are the documentation of every key: ``icenav init``
writes the mission file from them, so each parameter's meaning, unit and source stays in one
place.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, model_validator

#: Largest magnitude of a reward, penalty, energy weight or hotel power: no mission needs more,
#: and much larger values overflow the value iteration's float64 sums (1e308 did).
REWARD_BOUND = 1e9


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True,
                              allow_inf_nan=False)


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
        depth_time_constant_s: τ of the depth-keeping loop, s: the vehicle asks for a vertical
            speed (target − z)/τ through the water column, limited by the ascent/descent rates,
            so it settles exponentially on a commanded depth and then holds it against the
            vertical current. 20 min is short against the decision period and long against
            the buoyancy engine's response (icenav's choice; profiling floats settle on a
            park depth within tens of minutes). The simulator's internal step is at most τ.
    """

    depth_rating_m: float = Field(2000.0, gt=0)
    ascent_rate_m_s: float = Field(0.1, gt=0)
    descent_rate_m_s: float = Field(0.1, gt=0)
    hotel_power_w: float = Field(0.3, ge=0, le=REWARD_BOUND)
    ascent_energy_j_per_m: float = Field(20.0, ge=0)
    depth_time_constant_s: float = Field(1200.0, ge=1.0)


class PlannerConfig(_Strict):
    """The MDP and its approximate dynamic programming solution.

    Attributes:
        decision_period_s: δ, time between depth commands, s. 4 h makes a typical 5 cm/s
            current move the vehicle about one paper-stride (720 m) per step.
        discount: γ per decision step, in (0, 1). 0.998 gives an effective horizon
            1/(1 − γ) = 500 steps ≈ 83 days at δ = 4 h, about the paper's 3-month limit; a
            much smaller γ makes a distant grounding zone worth less than the hotel load.
        stride_xy_m: horizontal lattice spacing, m (paper: 840 m, three of its 280 m cells), or
            "grid": fitted to the planning model's grid, half the median width of its water
            columns (so the lattice resolves every cell; on the built-in scenario and piglike,
            2 km cells, 1000 m), coarsened to two significant digits until the lattice holds
            at most max_grid_states states. A run records the stride it used.
        max_grid_states: with stride_xy_m = "grid", the most lattice states (navigable nodes)
            the fitted stride may give. Planning memory and time grow with states x flow
            samples: 250 000 states of 96 samples (the built-in record) need about 2 GB.
        stride_z_m: vertical lattice spacing, m (paper: 25 m).
        sample_fraction: fraction of the record's snapshots, evenly spaced, whose velocities
            form each state's empirical flow distribution (paper: 0.2).
        end_reward: lump reward for reaching an end region (reward units).
        failure_penalty: lump reward (negative) for leaving navigable water.
        failure_pays_hotel: a lost vehicle is also charged the hotel cost of the rest of the
            (discounted) horizon, e_h/(1 − γ), so its failure is worth
            failure_penalty − e_h/(1 − γ): being lost is then never better than surviving
            without ascending, whatever the decision period. false: failure_penalty alone
            (the paper's), which makes deliberate loss the optimum once failure_penalty >
            −e_h/(1 − γ), e.g. with 5-day decisions (validation warns).
        energy_weight_per_kj: reward units lost per kJ of energy used; with the vehicle's hotel
            power this gives e_h, with its ascent energy α_b (per metre).
        tolerance: value iteration stops when the Bellman residual ‖V_{k+1} − V_k‖∞ is below
            this (reward units); then ‖V − V*‖∞ ≤ γ·tol/(1 − γ).
        max_iterations: hard cap on value-iteration sweeps.
        grounding_zone_km: the automatic end region is navigable water within this distance of
            the grounding line.
        sea_margin_km: open (ice-free) water farther than this from the ice front is the open
            sea: a vehicle there is swept out of the cavity and lost, in the MDP (failure
            terminal) and in the rollouts alike.
        pool_radius_strides: robust planning against model error: each state's empirical
            flow distribution pools the samples of the states within this many lattice strides
            on its level (a (2r+1)² stencil), so a plan does not rely on the model placing
            every current to the stride. 0: each state's own samples (the paper's). Memory
            and planning time grow (2r+1)²-fold.
        flow_spread_factor: robust planning against model error: each state's flow samples
            (after pooling) are spread about their mean by this factor κ, u' = ū + κ (u − ū),
            so the plan allows for currents more variable than the model's (κ > 1). 1: the
            model's own spread (the paper's); 0: the mean flow alone.
        risk_level: robust planning: the level α of a risk-averse objective. Each action is
            valued by the CVaR_α of its next-step value over the flow samples — the mean of the
            worst α of them by probability — instead of their mean (a nested, time-consistent
            risk measure), so the plan shuns actions that fail under a minority of the
            sampled currents. 1: the expectation (the paper's); 0.25: the worst quarter.
            Below 1 each sample has a kernel row of its own (more memory and planning time).
        risk_weight: with risk_level below 1, the weight λ of CVaR_α against the mean,
            ρ = (1 − λ)·mean + λ·CVaR_α: 1 the CVaR alone; smaller values temper the nested
            measure's pessimism, which compounds over the many steps of a long mission.
        transition: the MDP's horizontal displacement over a decision period. "paper": the
            flow at the state's own depth for the whole period (the paper's Euler step).
            "dwell": split between the flow at the state's depth and the flow at the target
            depth (the same column's state there) by the time the vehicle's depth law
            (``vehicle.depth_time_constant_s`` and its rates) takes to get there: a vehicle
            that reaches its target depth in 20 minutes of a 4-hour period drifts ~92 % of the
            period with the target depth's currents (``planning.mdp.dwell_fractions``). Needs
            risk_level = 1.
    """

    decision_period_s: float = Field(4 * 3600.0, gt=0)
    discount: float = Field(0.998, gt=0, lt=1)
    stride_xy_m: Annotated[float, Field(gt=0)] | Literal["grid"] = "grid"
    max_grid_states: int = Field(250_000, gt=0)
    stride_z_m: float = Field(25.0, gt=0)
    sample_fraction: float = Field(0.2, gt=0, le=1)
    end_reward: float = Field(100.0, ge=-REWARD_BOUND, le=REWARD_BOUND)
    failure_penalty: float = Field(-100.0, ge=-REWARD_BOUND, le=0)
    failure_pays_hotel: bool = True
    energy_weight_per_kj: float = Field(0.01, ge=0, le=REWARD_BOUND)
    tolerance: float = Field(1e-4, gt=0)
    max_iterations: int = Field(20_000, gt=0)
    grounding_zone_km: float = Field(5.0, gt=0)
    sea_margin_km: float = Field(5.0, ge=0)
    pool_radius_strides: int = Field(0, ge=0, le=3)
    flow_spread_factor: float = Field(1.0, ge=0, le=10)
    risk_level: float = Field(1.0, gt=0, le=1)
    risk_weight: float = Field(1.0, ge=0, le=1)
    transition: Literal["paper", "dwell"] = "paper"

    @model_validator(mode="after")
    def _dwell_is_risk_neutral(self) -> PlannerConfig:
        if self.transition == "dwell" and self.risk_level < 1.0:
            raise ValueError(f"planner.transition = 'dwell' needs planner.risk_level = 1 (the "
                             f"expectation), got risk_level = {self.risk_level:g}")
        return self


class AcousticConfig(_Strict):
    """Acoustic ranging to moored sound sources (``simulation.sensing.AcousticSensor``).

    The defaults are icenav's assumptions for a cavity, not a measured system. RAFOS floats
    listen for moored sources and turn travel times into ranges (Rossby, Dorson and Fontaine
    1986, J. Atmos. Oceanic Technol. 3, 672–679), heard at about 1000 km in the open ocean's
    sound channel; under sea ice the ranges are much shorter, coverage is intermittent and the
    errors are not Gaussian (artoa4argo on 21 Weddell Sea floats; Chamberlain et al. 2023,
    J. Atmos. Oceanic Technol. 40, "Acoustic float tracking with the Kalman smoother"). Under an
    ice shelf, whose base scatters sound, a 100 km range, a 500 m + 5 m/km error and one
    drop-out in ten are assumed. Floats under sea ice have also been placed by matching their
    depth on the sea bed to the bathymetry, as the contacts here do (Argo floats parked on
    the Antarctic shelf, "bathymetry-constrained navigation").

    Attributes:
        sources: [[x, y], ...] source positions in the dataset's coordinates (degrees on a
            spherical grid, metres on a Cartesian one); not set: ``automatic_sources`` of them
            spread along the ice front.
        automatic_sources: how many sources to place along the ice front when ``sources`` is
            not set.
        fix_period_s: time between acoustic fixes, s.
        range_sigma_m: constant part of a range's standard deviation, m.
        range_sigma_per_km: its part per km of range, m/km.
        max_range_km: sources farther than this are not heard, km.
        dropout_probability: chance that a source in range is not heard at a fix.
        release_sigma_m: σ of the ship's position fix at release, per axis, m.
    """

    sources: tuple[tuple[float, float], ...] | None = None
    automatic_sources: int = Field(3, ge=1, le=50)
    fix_period_s: float = Field(4 * 3600.0, gt=0)
    range_sigma_m: float = Field(500.0, ge=0)
    range_sigma_per_km: float = Field(5.0, ge=0)
    max_range_km: float = Field(100.0, gt=0)
    dropout_probability: float = Field(0.1, ge=0, lt=1)
    release_sigma_m: float = Field(50.0, ge=0)


class LocalisationConfig(_Strict):
    """What the vehicle knows of its position, and the beliefs the QMDP policies keep.

    Attributes:
        sigma_x_m, sigma_y_m, sigma_z_m: standard deviations of the Gaussian belief and of the
            fix error, m (paper: 1000, 1000, 3; EM-APEX acoustic ranging).
        noise_model: ``"independent"`` — each decision's fix error is drawn afresh;
            ``"correlated"`` — the error follows a first-order autoregression with e-folding
            time ``correlation_time_s``.
        correlation_time_s: e-folding time of a correlated fix error, s.
        quadrature_points: Gauss–Hermite points per axis for the belief expectation (3 → 27
            points).
        sensing: what the particle-belief policies (``qmdp_pf``, ``lookahead_pf``) fly with:
            ``"gaussian_fix"``, the paper's fix above, or ``"acoustic"`` (``acoustic``; a
            pressure depth of σ ``depth_sigma_m`` and contacts with the ice base and the sea
            bed besides).
        depth_sigma_m: σ of the pressure depth of the acoustic model, m.
        particles: particles per vehicle of the particle belief.
        belief_points: particles the QMDP expectation is taken over, per vehicle.
        lookahead_hypotheses: moved belief points the belief lookahead (``lookahead_pf``)
            takes in turn as the truth to predict the next readings.
        process_sigma_m: random walk of each particle per decision on top of the flow
            model's samples, m.
        contact_sigma_m: how well the planning model knows its ice base and sea bed, for a
            contact's likelihood, m.
        acoustic: the acoustic sensing model.
    """

    sigma_x_m: float = Field(1000.0, ge=0)
    sigma_y_m: float = Field(1000.0, ge=0)
    sigma_z_m: float = Field(3.0, ge=0)
    noise_model: Literal["independent", "correlated"] = "independent"
    correlation_time_s: float = Field(86400.0, gt=0)
    quadrature_points: int = Field(3, ge=1, le=9)
    sensing: Literal["gaussian_fix", "acoustic"] = "gaussian_fix"
    depth_sigma_m: float = Field(1.0, ge=0)
    particles: int = Field(300, ge=1, le=100_000)
    belief_points: int = Field(32, ge=1, le=10_000)
    lookahead_hypotheses: int = Field(8, ge=1, le=10_000)
    process_sigma_m: float = Field(100.0, ge=0)
    contact_sigma_m: float = Field(10.0, gt=0)
    acoustic: AcousticConfig = AcousticConfig()


#: The paper's four policies.
PAPER_POLICIES = ("uncontrolled", "depth_fraction", "mdp", "qmdp")
#: Policies that keep the vehicle's own particle belief: QMDP over it and the belief lookahead.
PARTICLE_POLICIES = ("qmdp_pf", "lookahead_pf")
#: Every built-in policy, the paper's and the particle-belief ones: all run by default.
POLICY_NAMES = (*PAPER_POLICIES, *PARTICLE_POLICIES)


class ExperimentConfig(_Strict):
    """The Monte Carlo protocol of the paper.

    Attributes:
        rollouts: vehicles per policy (paper: 500).
        horizon_days: time limit of each rollout, days (paper: 3 months).
        seed: seed of every random draw (start times, fix errors).
        policies: which policies to run (by default all of ``POLICY_NAMES``): the paper's four,
            ``"qmdp_pf"``, QMDP over the vehicle's own particle belief (``localisation``), and
            ``"lookahead_pf"``, the belief lookahead on it (``guidance.lookahead``).
        depth_fraction: depth held by the depth-fraction policy, as a fraction of the water
            column measured down from the ceiling (EM-APEX Dotson 2019: 0.75).
        mdp_lookup: how the MDP policy reads the solved policy at the vehicle's position:
            ``"nearest"``, the optimal action of the nearest lattice state (the paper's), or
            ``"interpolated"``, the action of best Q* interpolated over the vertices of the
            position's lattice cell (inverse-distance weights, as values are).
        integrator: ``"rk4"`` (space and time) or ``"euler"``.
        max_cell_fraction: the internal step moves a vehicle at most this fraction of a model
            cell at the fastest current of the record.
        release_window_days: [start, end] days since the first snapshot of the truth's record
            ([data]) within which the vehicles are released, uniformly at random. Not set:
            anywhere a rollout of the horizon fits (a non-cyclic record), or over one period
            (a cyclic one).
        compare_in_sample: when planning on a model other than the truth ([plan]), also fly
            the same policies in the model itself and report both row sets (in-sample and
            out-of-sample) side by side.
        oracle: also compute the clairvoyant oracle (``simulation.oracle``), each vehicle's
            earliest possible arrival knowing the truth's future flow, and report every
            policy's regret against it, for the rows flown in the truth (on the built-in
            scenario it adds about half again to a run's time).
        oracle_stride_z_m: vertical stride of the oracle's lattice, m (None: the planner's).
        release_policy: the policy that ``icenav release`` (its confirmation flights and
            sweep) and ``icenav fleet`` fly in the truth: "mdp" (perfect position, the
            default) or a policy with the mission's sensing ("qmdp", "qmdp_pf",
            "lookahead_pf"), for a release point chosen for the vehicle as it will fly. The
            forecast that ranks the points is the MDP policy's either way.
        forecast_refinement: the MDP policy's forecast without Monte Carlo
            (``planning.reach``, in ``run``'s outlook, ``release`` and ``fleet``) keeps the
            vehicle's position on a lattice this many times finer horizontally than the
            policy's; its error shrinks and its time and memory grow with the square (1: the
            policy's own lattice, seconds; 3: within the Monte Carlo intervals of the flow
            model on the built-in scenario, tens of seconds).

    Whether the record loops is the data source's (``DataConfig.cyclic``), not the experiment's.
    """

    rollouts: int = Field(500, gt=0)
    horizon_days: float = Field(90.0, gt=0)
    seed: int = Field(0, ge=0, lt=2**64)
    policies: tuple[Literal["uncontrolled", "depth_fraction", "mdp", "qmdp", "qmdp_pf",
                            "lookahead_pf"], ...] = POLICY_NAMES
    depth_fraction: float = Field(0.75, ge=0, le=1)
    mdp_lookup: Literal["nearest", "interpolated"] = "nearest"
    integrator: Literal["rk4", "euler"] = "rk4"
    max_cell_fraction: float = Field(0.25, ge=0.01, le=1)
    release_window_days: tuple[float, float] | None = Field(None, examples=[(7.5, 15.0)])
    compare_in_sample: bool = False
    oracle: bool = False
    oracle_stride_z_m: float | None = Field(None, gt=0, examples=[10.0])
    forecast_refinement: int = Field(2, ge=1, le=8)
    release_policy: Literal["mdp", "qmdp", "qmdp_pf", "lookahead_pf"] = "mdp"

    @model_validator(mode="after")
    def _unique_policies(self) -> ExperimentConfig:
        if len(set(self.policies)) != len(self.policies):
            raise ValueError(f"policies must not repeat, got {self.policies}")
        window = self.release_window_days
        if window is not None and not 0 <= window[0] <= window[1]:
            raise ValueError(f"release_window_days must be [start, end] with 0 <= start <= end, "
                             f"got {list(window)}")
        return self


def check_window(window: tuple[float, float] | None, key: str) -> None:
    """Raise ``ValueError`` unless ``window`` is None or [start, end] days, 0 <= start < end."""
    if window is not None and not 0 <= window[0] < window[1]:
        raise ValueError(f"{key} must be [start, end] with 0 <= start < end, got {list(window)}")


#: Fastest speed parameter of the built-in scenario, m/s (no ocean current is faster).
SPEED_BOUND_M_S = 10.0
#: Longest length scale of the built-in scenario's patterns, m (a quarter of the Earth's
#: circumference; longer ones only cost time).
LENGTH_BOUND_M = 1e7
#: Most velocity values (U, V and W over every cell and snapshot) a built-in record may hold
#: in memory (``SyntheticConfig.on_disk`` lifts it for a record written block by block).
SYNTHETIC_MAX_VALUES = 2e9
#: Validation context key of ``SyntheticConfig.on_disk``.
_ON_DISK = "record_on_disk"


class SyntheticConfig(_Strict):
    """The built-in synthetic Pine-Island-like cavity (``icenav.ocean.synthetic``).

    x runs along the cavity (open shelf at small x, grounding line at large x), y across it;
    lengths are metres, depths positive metres below the sea surface, speeds m/s. The geometry
    follows the idealised Pine-Island-like MITgcm run in ``shared/data/piglike`` (draft ~400 m at
    the ice front deepening to ~1000 m at the grounding line, sea bed ~1050 m with a transverse
    ridge under the shelf, a side embayment); the speeds follow its statistics (a few cm/s,
    eddy std ~2 cm/s at mid-depth, comparable to the mean there, decorrelation ~3 days) with a
    weak semi-diurnal tide added (Pine Island tidal currents are a few cm/s). The mean flow is
    dominated by the melt-driven overturning (~0.2 Sv through the outer cavity, the order that
    Pine Island's ~80-100 Gt/yr of basal melt, ~3000 m^3/s, leaving in an outflow of 1-3 %
    meltwater implies), whose deep inflow keeps its few-cm/s speed into the grounding zone; the
    barotropic gyre is weaker, and its wall currents combine with the overturning into layered
    boundary currents (in the piglike run the outflow under the ice along the y = 0 wall is
    several times faster than the water beneath it).

    Attributes:
        seed: seed of the eddy and tide patterns and phases.
        cell_size_m: horizontal cell size (dx = dy), m; must divide length and width.
        length_m, width_m: domain extent along x and y, m (one dry wall cell on each edge).
        levels: number of vertical levels.
        level_thickness_m: thickness of every level, m (levels × thickness must reach the sea bed).
        h_fac_min: smallest open fraction of a partial cell (MITgcm ``hFacMin``): fractions below
            half of it become dry, the others at least this.
        duration_days: record length and exact period of the cyclic record, days.
        snapshot_interval_s: time between snapshots, s; at most 3 h so the semi-diurnal tide is
            resolved (4 snapshots per cycle); duration must be a whole number of intervals.
        dtype: storage type of U, V, W.
        ice_front_x_m: x of the ice front (open shelf from the west wall to here), m.
        grounding_line_x_m: x of the grounding line, where the ice base meets the sea bed; solid
            beyond, m.
        cavity_north_y_m: northern edge of the main cavity (land north of it under the shelf,
            except the embayment), m.
        draft_front_m, draft_grounding_m: ice draft at the ice front and the grounding line, m.
        draft_exponent: the draft deepens as draft_front + (draft_grounding − draft_front)·s^p
            with s the fractional distance from ice front to grounding line (piglike: 2.2).
        bed_depth_m: sea-bed depth along the side walls, m.
        trough_depth_m: extra depth of a Gaussian trough along the cavity axis, m.
        trough_halfwidth_m: e-folding half-width of the trough, m.
        ridge_x_m: x of the crest of the transverse sea-bed ridge, m.
        ridge_height_m: height of the ridge above the sea bed, m (piglike crest ~700 m).
        ridge_halfwidth_m: e-folding half-width of the ridge along x, m.
        saddle_y_m, saddle_depth_m, saddle_halfwidth_m: a Gaussian gap in the ridge crest at
            y = saddle_y, this much deeper than the crest, with this e-folding half-width, m.
        grounding_ramp_m: over this distance before the grounding line the sea bed rises
            linearly to meet the ice base, m.
        embayment_west_x_m, embayment_east_x_m: x extent of the ice-covered side embayment that
            opens northward off the main cavity (from cavity_north_y to the north wall), m.
        embayment_draft_rise_m, embayment_bed_rise_m: how much shallower the ice base and the
            sea bed become toward the back of the embayment, m.
        coriolis_parameter_s: f, 1/s (−1.4e-4: Southern Hemisphere, as in piglike). Its sign
            sets the sense of the cyclonic gyre: for f < 0 the boundary current keeps the wall
            on its left, so the outflow leaves along the southern (y = 0) wall.
        gyre_transport_sv: depth-integrated transport of the cyclonic, topographically steered
            gyre, Sv (1e6 m^3/s).
        boundary_current_width_m: distance from the walls over which the gyre's streamlines
            turn from following the walls to following water-column-thickness contours, m.
        thin_column_damping_m: water-column thickness below which barotropic flows fade out
            (streamfunctions scale as h^2/(h + this)), m.
        embayment_gyre_transport_sv: transport of the closed cyclonic recirculation in the
            embayment, Sv.
        overturning_speed_m_s: speed scale of the melt-driven overturning (outflow along the
            ice base; the deep inflow toward the grounding line balances it) everywhere under
            the shelf, m/s.
        overturning_boundary_speed_m_s: extra overturning speed at the cavity's side walls,
            fading linearly over boundary_current_width_m: with the gyre it makes the side-wall
            boundary currents layered (outflow under the ice along the wall on its left, inflow
            at depth along the other wall), as in the piglike run, m/s.
        overturning_thin_column_m: water-column thickness below which the overturning's speed
            fades (as h/(h + this)); in thicker water its speed holds, so the deep inflow
            reaches the grounding zone while its transport shrinks with the column, m.
        outflow_thickness_fraction, inflow_thickness_fraction: e-folding thickness of the
            outflow below the ice base and of the inflow above the sea bed, as fractions of
            the water column.
        eddy_speed_m_s: rms speed of the barotropic mesoscale eddies, m/s.
        baroclinic_eddy_speed_m_s: rms speed scale of the first-baroclinic-mode eddies, m/s.
        eddy_length_m: correlation length (Gaussian filter scale) of the eddy patterns, m.
        eddy_decorrelation_days: e-folding time of the eddy amplitudes (Lorentzian spectrum),
            days (piglike: ~3).
        eddy_modes: number of independent eddy patterns (each with its own time series).
        tide_speed_m_s: rms speed of the barotropic tidal current, m/s.
        tide_period_h: nominal tidal period, h (M2: 12.4206); adjusted to a whole number of
            cycles per record so the record stays exactly periodic.
        tide_length_m: correlation length of the tidal current patterns, m.
        mean_flow_scale: factor on the mean circulation (the gyre and the overturning; eddies
            and tide unchanged): a model error of the mean flow, e.g. 0.7 for −30 % (a
            perturbed truth for planning-versus-truth experiments).
        geometry_perturbation_m: rms amplitude of smooth random perturbations added to the
            ice draft and, independently, to the sea-bed depth, m (0: none); navigable water
            then differs from the unperturbed cavity's.
        geometry_perturbation_length_m: correlation length (Gaussian filter scale) of those
            perturbations, m.
        geometry_perturbation_seed: seed of those perturbations.
    """

    seed: int = Field(0, ge=0, lt=2**64)
    cell_size_m: float = Field(2000.0, gt=0)
    length_m: float = Field(80_000.0, gt=0)
    width_m: float = Field(48_000.0, gt=0)
    levels: int = Field(37, ge=4)
    level_thickness_m: float = Field(30.0, gt=0)
    h_fac_min: float = Field(0.2, gt=0, le=1)
    duration_days: float = Field(60.0, gt=0)
    snapshot_interval_s: float = Field(3 * 3600.0, gt=0, le=3 * 3600.0)
    dtype: Literal["float32", "float64"] = "float32"
    ice_front_x_m: float = Field(20_000.0, gt=0)
    grounding_line_x_m: float = Field(76_000.0, gt=0)
    cavity_north_y_m: float = Field(38_000.0, gt=0)
    draft_front_m: float = Field(400.0, gt=0)
    draft_grounding_m: float = Field(1000.0, gt=0)
    draft_exponent: float = Field(2.0, gt=0)
    bed_depth_m: float = Field(1050.0, gt=0)
    trough_depth_m: float = Field(50.0, ge=0)
    trough_halfwidth_m: float = Field(10_000.0, ge=1.0, le=LENGTH_BOUND_M)
    ridge_x_m: float = Field(40_000.0, gt=0)
    ridge_height_m: float = Field(340.0, ge=0)
    ridge_halfwidth_m: float = Field(5000.0, ge=1.0, le=LENGTH_BOUND_M)
    saddle_y_m: float = Field(26_000.0, gt=0)
    saddle_depth_m: float = Field(120.0, ge=0)
    saddle_halfwidth_m: float = Field(4000.0, ge=1.0, le=LENGTH_BOUND_M)
    grounding_ramp_m: float = Field(8000.0, ge=1.0, le=LENGTH_BOUND_M)
    embayment_west_x_m: float = Field(44_000.0, gt=0)
    embayment_east_x_m: float = Field(62_000.0, gt=0)
    embayment_draft_rise_m: float = Field(100.0, ge=0)
    embayment_bed_rise_m: float = Field(150.0, ge=0)
    coriolis_parameter_s: float = -1.4e-4
    gyre_transport_sv: float = Field(0.15, ge=0, le=100)
    boundary_current_width_m: float = Field(6000.0, ge=1.0, le=LENGTH_BOUND_M)
    thin_column_damping_m: float = Field(200.0, ge=1.0, le=LENGTH_BOUND_M)
    embayment_gyre_transport_sv: float = Field(0.03, ge=0, le=100)
    overturning_speed_m_s: float = Field(0.05, ge=0, le=SPEED_BOUND_M_S)
    overturning_boundary_speed_m_s: float = Field(0.1, ge=0, le=SPEED_BOUND_M_S)
    overturning_thin_column_m: float = Field(30.0, ge=1.0, le=LENGTH_BOUND_M)
    outflow_thickness_fraction: float = Field(0.2, ge=0.01, le=10)
    inflow_thickness_fraction: float = Field(0.4, ge=0.01, le=10)
    eddy_speed_m_s: float = Field(0.012, ge=0, le=SPEED_BOUND_M_S)
    baroclinic_eddy_speed_m_s: float = Field(0.012, ge=0, le=SPEED_BOUND_M_S)
    eddy_length_m: float = Field(6000.0, gt=0, le=LENGTH_BOUND_M)
    eddy_decorrelation_days: float = Field(3.0, gt=0, le=36500)
    eddy_modes: int = Field(32, ge=1, le=1024)
    tide_speed_m_s: float = Field(0.012, ge=0, le=SPEED_BOUND_M_S)
    tide_period_h: float = Field(12.4206012, gt=0)
    tide_length_m: float = Field(25_000.0, gt=0, le=LENGTH_BOUND_M)
    mean_flow_scale: float = Field(1.0, ge=0, le=100)
    geometry_perturbation_m: float = Field(0.0, ge=0, le=LENGTH_BOUND_M)
    geometry_perturbation_length_m: float = Field(8000.0, gt=0, le=LENGTH_BOUND_M)
    geometry_perturbation_seed: int = Field(1, ge=0, lt=2**64)

    @classmethod
    def on_disk(cls, **values) -> SyntheticConfig:
        """The parameters ``values`` for a record written to disk block by block
        (``ocean.synthetic.write_synthetic_zarr``): no bound on the record's size in memory."""
        return cls.model_validate(values, context={_ON_DISK: True})

    @model_validator(mode="after")
    def _consistent_layout(self, info: ValidationInfo) -> SyntheticConfig:
        cell = self.cell_size_m
        counts = {"length_m": self.length_m / cell, "width_m": self.width_m / cell,
                  "duration_days": self.duration_days * 86400.0 / self.snapshot_interval_s}
        values = 3 * counts["length_m"] * counts["width_m"] * self.levels * counts[
            "duration_days"]
        size = (f"the record would hold {values:.3g} velocity values ({counts['length_m']:.3g} "
                f"x {counts['width_m']:.3g} cells, {self.levels} levels, "
                f"{counts['duration_days']:.3g} snapshots)")
        if not values < math.inf:
            raise ValueError(f"{size}: not a finite record")
        if not (info.context or {}).get(_ON_DISK) and not values <= SYNTHETIC_MAX_VALUES:
            raise ValueError(
                f"{size}; at most {SYNTHETIC_MAX_VALUES:.0e} (8 GB as float32) in memory: "
                "coarsen cell_size_m or snapshot_interval_s, or shorten duration_days "
                "(SyntheticConfig.on_disk, for write_synthetic_zarr, has no such bound)")
        for name in ("length_m", "width_m"):
            cells = counts[name]
            if abs(cells - round(cells)) > 1e-6 or round(cells) < 8:
                raise ValueError(
                    f"{name}={getattr(self, name)} must be a whole number (>= 8) of "
                    f"cell_size_m={cell} cells"
                )
        snapshots = self.duration_days * 86400.0 / self.snapshot_interval_s
        if abs(snapshots - round(snapshots)) > 1e-6 or round(snapshots) < 2:
            raise ValueError(
                f"duration_days={self.duration_days} must be a whole number (>= 2) of "
                f"snapshot_interval_s={self.snapshot_interval_s} intervals"
            )
        if self.tide_period_h * 3600.0 > self.duration_days * 86400.0:
            raise ValueError(f"duration_days={self.duration_days} holds no whole tidal cycle")
        along = (cell, self.ice_front_x_m, self.ridge_x_m, self.grounding_line_x_m,
                 self.length_m - cell)
        if not (along[0] + 3 * cell <= along[1] < along[2] < along[3] <= along[4]):
            raise ValueError(
                "need wall + 3 cells of open shelf <= ice_front_x_m < ridge_x_m < "
                f"grounding_line_x_m <= length_m - cell_size_m; got {along}"
            )
        if not (self.ice_front_x_m < self.embayment_west_x_m < self.embayment_east_x_m
                < self.grounding_line_x_m - self.grounding_ramp_m):
            raise ValueError(
                "the embayment must lie under the shelf before the grounding ramp: "
                "ice_front_x_m < embayment_west_x_m < embayment_east_x_m < "
                "grounding_line_x_m - grounding_ramp_m"
            )
        if self.coriolis_parameter_s == 0:
            raise ValueError(
                "coriolis_parameter_s must be non-zero (its sign sets the gyre's sense)")
        if not (2 * cell <= self.cavity_north_y_m <= self.width_m - 3 * cell):
            raise ValueError(
                f"cavity_north_y_m={self.cavity_north_y_m} must leave a main cavity and a "
                f"northern land strip at least 2 cells wide inside width_m={self.width_m}"
            )
        if not cell < self.saddle_y_m < self.cavity_north_y_m:
            raise ValueError(
                f"saddle_y_m={self.saddle_y_m} must lie across the main cavity "
                f"({cell} < y < cavity_north_y_m={self.cavity_north_y_m})"
            )
        if not self.draft_front_m < self.draft_grounding_m < self.bed_depth_m:
            raise ValueError(
                "need draft_front_m < draft_grounding_m < bed_depth_m, got "
                f"{self.draft_front_m}, {self.draft_grounding_m}, {self.bed_depth_m}"
            )
        deepest = self.bed_depth_m + self.trough_depth_m
        if self.levels * self.level_thickness_m < deepest:
            raise ValueError(
                f"levels × level_thickness_m = {self.levels * self.level_thickness_m} m does not "
                f"reach the deepest sea bed ({deepest} m)"
            )
        s = (self.ridge_x_m - self.ice_front_x_m) / (self.grounding_line_x_m - self.ice_front_x_m)
        draft_at_ridge = self.draft_front_m + (
            self.draft_grounding_m - self.draft_front_m) * s ** self.draft_exponent
        crest = self.bed_depth_m - self.ridge_height_m
        if crest < draft_at_ridge + 2 * self.level_thickness_m:
            raise ValueError(
                f"the ridge crest ({crest:.0f} m) must stay at least two levels below the ice "
                f"base above it ({draft_at_ridge:.0f} m): lower ridge_height_m"
            )
        return self


# ----------------------------------------------------------------------------- the mission
class PlausibilityConfig(_Strict):
    """Bounds outside which data are taken for wrong (byte-swapped or mislabelled files, wrong
    units, a wrong model time step) rather than ocean; checked when a source is opened (grid,
    times) and by the scan of the whole record (speeds), for [data] and [plan] alike. Raise a
    bound where you know better, or set enforce = false to be warned and go on.

    Attributes:
        max_speed_m_s: fastest velocity component (U, V or W) on an open face, m/s; ocean
            currents under ice shelves are centimetres to decimetres per second.
        min_cell_m, max_cell_m: narrowest and widest horizontal cell, m (local metres).
        min_level_m, max_level_m: thinnest and thickest vertical level, m.
        max_depth_m: deepest level face below the sea surface, m.
        min_snapshot_interval_s, max_snapshot_interval_s: shortest and longest time between
            two velocity snapshots, s.
        enforce: stop with an error on data outside a bound (false: a warning).
    """

    max_speed_m_s: float = Field(5.0, gt=0)
    min_cell_m: float = Field(1.0, gt=0)
    max_cell_m: float = Field(1.0e6, gt=0)
    min_level_m: float = Field(0.01, gt=0)
    max_level_m: float = Field(5000.0, gt=0)
    max_depth_m: float = Field(12_000.0, gt=0)
    min_snapshot_interval_s: float = Field(1.0, gt=0)
    max_snapshot_interval_s: float = Field(3.2e8, gt=0)
    enforce: bool = True

    @model_validator(mode="after")
    def _ordered(self) -> PlausibilityConfig:
        for low, high in (("min_cell_m", "max_cell_m"), ("min_level_m", "max_level_m"),
                          ("min_snapshot_interval_s", "max_snapshot_interval_s")):
            if getattr(self, low) > getattr(self, high):
                raise ValueError(f"{low} = {getattr(self, low):g} exceeds {high} = "
                                 f"{getattr(self, high):g}")
        return self


class DataConfig(_Strict):
    """Where the flow comes from.

    Attributes:
        path: MITgcm output folder (.data/.meta files), or a NetCDF (.nc) / Zarr (.zarr)
            cavity file (docs/data-model.md); a relative path is relative to the mission
            file's folder. Not set: the built-in synthetic Pine-Island-like scenario, set up
            by [data.synthetic].
        format: "auto" (a folder of MITgcm output, or from the suffix .nc / .zarr),
            "mitgcm", "netcdf" or "zarr".
        delta_t_s: MITgcm model time step, s, to turn iteration numbers into times (MITgcm
            output only). Not set: deltaT from the `data` namelist in the folder.
        cyclic: treat the record as periodic in time, so a record shorter than the horizon
            loops. Not set: the source decides (the built-in scenario is periodic, MITgcm
            output is not, .nc/.zarr files say so in their icenav_cyclic attribute).
        synthetic: the built-in scenario's parameters (used only when path is not set).
        plausible: the bounds of plausible data, for [data] and [plan].
        window_days: [start, end] days since the record's first snapshot: the vehicles fly in
            the snapshots inside only (looped when cyclic), a held-out window of the record.
            With plan.window_days on another window of the same record, a train/test split
            in time. Not set: the whole record.
    """

    path: str | None = Field(None, min_length=1, examples=["/data/pig-run"])
    format: Literal["auto", "mitgcm", "netcdf", "zarr"] = "auto"
    delta_t_s: float | None = Field(None, gt=0, examples=[300.0])
    cyclic: bool | None = Field(None, examples=[True])
    synthetic: SyntheticConfig = Field(default_factory=SyntheticConfig)
    plausible: PlausibilityConfig = Field(default_factory=PlausibilityConfig)
    window_days: tuple[float, float] | None = Field(None, examples=[(7.5, 15.0)])

    @model_validator(mode="after")
    def _window(self) -> DataConfig:
        check_window(self.window_days, "window_days")
        return self


class PlanConfig(_Strict):
    """Where the planning model comes from, when it is not the truth the vehicles fly in.

    The flow statistics, the lattice and the policy come from this source; the vehicles drift in
    [data], the truth, whose geometry decides what is navigable, grounded and reached. Both must
    use the same kind of coordinates and cover the same place; they may differ in time window,
    forcing, grid and geometry. The controllers know only the model: where the model has rock
    but the truth has water (or the reverse), the outputs count the events. A record can also be
    split in time: window_days alone plans on a window of [data]'s own record (and
    data.window_days flies the vehicles in another).

    Attributes:
        path: the planning model's output: an MITgcm folder, or a .nc / .zarr cavity file,
            relative to the mission file's folder; or a list of them on one grid (ensemble
            members, years, windows written apart), whose samples are pooled. Not set (and no
            [plan.synthetic]): plan on [data].
        weights: with several pooled records (paths, or windows of one record), the weight of
            each in the pooled flow distribution (its samples share it). Not set: equal.
        format: "auto", "mitgcm", "netcdf" or "zarr", as data.format.
        delta_t_s: MITgcm model time step of the planning output, s. Not set: data.delta_t_s,
            else the folder's namelist.
        cyclic: treat the planning record as periodic. Not set: data.cyclic, else the source
            decides.
        synthetic: plan on the built-in scenario with these parameters (an empty
            [plan.synthetic] table: its defaults), e.g. while [data.synthetic] makes a
            perturbed truth. Not with path.
        window_days: [start, end] days since the planning record's first snapshot: plan on the
            snapshots inside only (of every record, with several paths). Or a list of windows,
            [[start, end], ...], whose samples are pooled: one per path, or several windows
            of the one planning record (of [data]'s own, with no path), each weighted as a
            pooled record (``weights``). Not set: the whole record.
        allow_overlap: when planning on [data]'s own record, allow the flight (data.window_days,
            else experiment.release_window_days) to overlap the planning window (an in-sample
            check); refused otherwise.
        split_windows: split each planning record (or window) into this many consecutive
            parts of (nearly) equal numbers of snapshots, each a planning record of its own
            (its weight shared by its parts in proportion to their snapshots): the regimes of
            one record, for ``combine = "worst"`` or ``"switching"``. Each part samples
            ``planner.sample_fraction`` of its own snapshots (a short record: use every
            snapshot). 1: no split.
        combine: how several planning records (paths, windows, or the parts of
            split_windows) make one plan. "pool": their flow samples are pooled into one MDP
            (``weights``): the plan expects the flow to switch among them at every decision.
            "worst": a robust plan against model error: one MDP per record, and in every
            state the action whose worst Q* over them is best, so the plan holds in whichever
            record's regime the flight meets; it can be too cautious where one record is much
            harsher than the others (weights do not apply). "switching": the records are
            regimes that persist: one MDP per record, solved together as a flow that stays
            in regime k and leaves it with probability δ / (record k's period: span + one
            snapshot) per decision, spending its weight's share of the time in each
            (``planning.regime_switching``); the vehicle, not knowing the regime, flies the
            mean of their Q over that share. The flow model of the particle beliefs and the
            forecast pools the records either way.
        regime_days: with ``combine = "switching"``, how long a regime lasts on average,
            days: each is left with probability δ / regime_days per decision instead (a flow
            whose parts decorrelate faster than they last). Not set: each record's period.
    """

    path: str | tuple[str, ...] | None = Field(None, min_length=1,
                                               examples=["/data/pig-run-2019"])
    weights: tuple[float, ...] | None = Field(None, examples=[(2.0, 1.0)])
    format: Literal["auto", "mitgcm", "netcdf", "zarr"] = "auto"
    delta_t_s: float | None = Field(None, gt=0, examples=[300.0])
    cyclic: bool | None = Field(None, examples=[True])
    synthetic: SyntheticConfig | None = None
    window_days: tuple[float, float] | tuple[tuple[float, float], ...] | None = Field(
        None, examples=[(0.0, 7.5)])
    allow_overlap: bool = False
    split_windows: int = Field(1, ge=1, le=64)
    combine: Literal["pool", "worst", "switching"] = "pool"
    regime_days: float | None = Field(None, gt=0, examples=[3.0])

    @model_validator(mode="after")
    def _one_source(self) -> PlanConfig:
        if self.path is not None and self.synthetic is not None:
            raise ValueError("give plan.path or [plan.synthetic], not both")
        if isinstance(self.path, tuple) and not all(self.path):
            raise ValueError("plan.path: every path must be a non-empty text")
        windows = self.windows
        for k, window in enumerate(windows):
            check_window(window, "window_days" if len(windows) == 1 else f"window_days[{k}]")
        if len(windows) > 1 and len(self.paths) > 1 and len(windows) != len(self.paths):
            raise ValueError(f"window_days: {len(windows)} windows for {len(self.paths)} "
                             "paths: give one window for all, or one per plan.path")
        if len(windows) > 1 and self.synthetic is not None:
            raise ValueError("window_days: several windows pool records of a data source; the "
                             "built-in scenario ([plan.synthetic]) takes one")
        count = self.pooled_records
        if self.weights is not None and (len(self.weights) != count or
                                         not all(w > 0 for w in self.weights)):
            what = ("plan.window_days window" if len(windows) > 1 and len(self.paths) < 2
                    else "plan.path")
            raise ValueError(f"weights must be one positive number per {what} ({count}), got "
                             f"{list(self.weights)}")
        if self.combine != "pool" and count * self.split_windows < 2:
            raise ValueError(f"combine = '{self.combine}' needs several planning records: "
                             "several paths or windows, or split_windows above 1")
        if self.regime_days is not None and self.combine != "switching":
            raise ValueError("regime_days is how long a regime of combine = 'switching' "
                             f"lasts: it does not apply with combine = '{self.combine}'")
        if self.combine == "worst" and self.weights is not None:
            raise ValueError("weights weigh pooled samples: they do not apply with "
                             "combine = 'worst'")
        return self

    @property
    def windows(self) -> tuple[tuple[float, float], ...]:
        """``window_days`` as a list of windows (empty when not set)."""
        if self.window_days is None:
            return ()
        if isinstance(self.window_days[0], tuple):
            return tuple(self.window_days)
        return (self.window_days,)

    @property
    def pooled_records(self) -> int:
        """How many planning records are pooled: one per path, or one per window of a single
        record."""
        return max(1, len(self.paths), len(self.windows) if len(self.paths) < 2 else 0)

    @property
    def paths(self) -> tuple[str, ...]:
        """The planning data paths (empty when none)."""
        if self.path is None:
            return ()
        return (self.path,) if isinstance(self.path, str) else self.path

    @property
    def separate(self) -> bool:
        """Whether the planning model is a source of its own (not [data])."""
        return self.path is not None or self.synthetic is not None

    def sources(self, truth: DataConfig) -> tuple[DataConfig, ...]:
        """The planning data sources: [data] itself, or this section's (one per path, or the
        synthetic scenario) with delta_t_s and cyclic inherited from [data] where not set."""
        if not self.separate:
            return (truth,)
        cyclic = truth.cyclic if self.cyclic is None else self.cyclic
        if self.synthetic is not None:
            return (DataConfig(synthetic=self.synthetic, cyclic=cyclic,
                               plausible=truth.plausible),)
        def delta_t(path: str) -> float | None:
            if self.delta_t_s is not None:
                return self.delta_t_s
            files = self.format in ("netcdf", "zarr") or path.lower().endswith((".nc", ".zarr"))
            return None if files else truth.delta_t_s  # a file's times are seconds already

        return tuple(DataConfig(path=path, format=self.format, delta_t_s=delta_t(path),
                                cyclic=cyclic, plausible=truth.plausible)
                     for path in self.paths)

    @property
    def source_weights(self) -> tuple[float, ...]:
        """The weight of each pooled planning record in the pooled distribution."""
        return self.weights if self.weights is not None else (1.0,) * self.pooled_records


class StartConfig(_Strict):
    """Where the vehicles are released.

    Attributes:
        position: [x, y, z]: x, y in the dataset's horizontal coordinates (degrees east and
            north on a spherical grid, metres on a Cartesian one), z in m, negative downward.
            Not set: automatic (``automatic``).
        automatic: how the automatic start is chosen: "inflow", on the ice-front face with
            the strongest time-mean inflow; "forecast", the lattice state over open water
            from which the solved MDP policy's forecast probability of arrival within the
            horizon (``planning.reach``) is highest (``icenav release`` ranks them all and
            flies the best).
    """

    position: tuple[float, float, float] | None = Field(
        None, examples=[(25000.0, 10000.0, -450.0)])
    automatic: Literal["inflow", "forecast"] = "inflow"


#: Characters allowed in an end region's name (they name CF flags in the trajectory file).
REGION_NAME_PATTERN = r"^[A-Za-z0-9_.+\-@]+$"


class EndRegionConfig(_Strict):
    """An end region: where a vehicle may land, and what landing there is worth.

    A region with neither box nor polygon is the grounding zone (navigable water within
    grounding_zone_km of the grounding line); a box or a polygon may be combined with
    grounding_zone_km and with a depth range. A lattice node inside several regions belongs to
    the first of them.

    Attributes:
        name: label in the outputs: letters, digits and _.+-@, unique among the regions.
        reward: lump reward for arriving, reward units. Not set: planner.end_reward.
        box: [xmin, xmax, ymin, ymax] in the dataset's horizontal coordinates (degrees east
            and north on a spherical grid, metres on a Cartesian one).
        polygon: [[x, y], [x, y], [x, y], ...] vertices in the dataset's horizontal
            coordinates, at least 3 (the last joins the first).
        grounding_zone_km: keep only water within this distance of the grounding line, km.
            Not set: planner.grounding_zone_km for a region with neither box nor polygon, no
            limit otherwise.
        zmin_m, zmax_m: depth range, m (z negative downward). Not set: the whole water column.
    """

    name: str = Field(pattern=REGION_NAME_PATTERN, examples=["grounding_zone"])
    reward: float | None = Field(None, ge=-REWARD_BOUND, le=REWARD_BOUND, examples=[100.0])
    box: tuple[float, float, float, float] | None = Field(
        None, examples=[(60000.0, 76000.0, 0.0, 38000.0)])
    polygon: tuple[tuple[float, float], ...] | None = Field(
        None, min_length=3, examples=[((60000.0, 0.0), (76000.0, 0.0), (76000.0, 38000.0))])
    grounding_zone_km: float | None = Field(None, gt=0, examples=[5.0])
    zmin_m: float | None = Field(None, le=0, examples=[-1000.0])
    zmax_m: float | None = Field(None, le=0, examples=[-600.0])


class FleetConfig(_Strict):
    """A fleet released together, its vehicles assigned to the end regions (``icenav fleet``).

    Attributes:
        vehicles: vehicles in the fleet, released at the same time from the start.
        releases: fleets simulated, each at a random release time (as ``experiment``
            releases its vehicles), to count the distinct end regions each one reaches.
        release_spread_m: standard deviation of each vehicle's horizontal release position
            about the start, m (a ship does not drop every float on one spot; 0: all on it).
    """

    vehicles: int = Field(10, ge=1, le=1000)
    releases: int = Field(100, ge=1, le=100_000)
    release_spread_m: float = Field(200.0, ge=0, le=LENGTH_BOUND_M)


class FullMissionConfig(_Strict):
    """The whole IceNode mission (``icenav full-mission``): ingress to the end regions, landed
    there, egress to recovery.

    Attributes:
        dwell_days: time landed before the egress, days (IceNode: about a year); the flow
            moves on in the record meanwhile (looped where the record is cyclic).
        landed_power_w: power drawn while landed, W.
        egress_horizon_days: time limit of the egress, days.
        battery_kj: energy carried for the whole mission, kJ; a vehicle whose legs and dwell
            need more runs out and fails. Not set: no limit.
        recovery: the egress's end region. Not set: the open water in front of the ice.
    """

    dwell_days: float = Field(365.0, ge=0, le=36500)
    landed_power_w: float = Field(0.02, ge=0, le=1000)
    egress_horizon_days: float = Field(90.0, gt=0)
    battery_kj: float | None = Field(None, gt=0, examples=[3000.0])
    recovery: EndRegionConfig | None = None


class Mission(_Strict):
    """Everything a run needs.

    Attributes:
        data: the flow data source: the truth the vehicles fly in (and, unless [plan] names
            another, the planning model too).
        plan: the planning model, when it is not [data].
        vehicle: the vehicle.
        planner: the MDP and its solution.
        localisation: the vehicle's position estimate (QMDP).
        experiment: the Monte Carlo protocol.
        start: the release point.
        end_regions: the end regions, each with its reward.
        fleet: a fleet over the end regions (``icenav fleet``).
        full_mission: ingress, landing and egress (``icenav full-mission``).
    """

    data: DataConfig = Field(default_factory=DataConfig)
    plan: PlanConfig = Field(default_factory=PlanConfig)
    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    planner: PlannerConfig = Field(default_factory=PlannerConfig)
    localisation: LocalisationConfig = Field(default_factory=LocalisationConfig)
    experiment: ExperimentConfig = Field(default_factory=ExperimentConfig)
    start: StartConfig = Field(default_factory=StartConfig)
    end_regions: tuple[EndRegionConfig, ...] = Field(
        (EndRegionConfig(name="grounding_zone"),), min_length=1)
    fleet: FleetConfig = Field(default_factory=FleetConfig)
    full_mission: FullMissionConfig = Field(default_factory=FullMissionConfig)

    @property
    def senses_acoustically(self) -> bool:
        """Whether a policy flown hears acoustic sources: a particle-belief policy
        (``PARTICLE_POLICIES``) with ``localisation.sensing = "acoustic"``."""
        return (any(p in PARTICLE_POLICIES for p in self.experiment.policies)
                and self.localisation.sensing == "acoustic")
