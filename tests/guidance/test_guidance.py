"""Guidance policies: the belief, the baselines, MDP and QMDP (against a slow reference
implementation, and equal to MDP as σ → 0), each fed observations, never the truth."""

from __future__ import annotations

import copy
import functools

import numpy as np
import pytest
from support import with_snapshot_cache

from icenav.config import ExperimentConfig, LocalisationConfig, PlannerConfig, VehicleConfig
from icenav.guidance import (
    DepthFraction,
    Drift,
    GaussHermiteBelief,
    MDPController,
    Observation,
    PolicyLookup,
    QMDPController,
)
from icenav.guidance.lookahead import BeliefLookaheadController, next_readings
from icenav.guidance.particles import ParticleFilter
from icenav.guidance.qmdp import ParticleQMDPController, best_levels, qmdp_scores
from icenav.guidance.registry import build_controller
from icenav.ocean.analytic import make_dataset
from icenav.ocean.cavity import Cavity
from icenav.ocean.regions import Region
from icenav.simulation import GaussianFixSensor, PerfectSensor, simulate
from icenav.simulation.outcomes import ROW_FIELDS
from icenav.streams import VehicleStreams

DAY = 86400.0


# ----------------------------------------------------------------------------- belief
def test_gauss_hermite_belief_moments():
    loc = LocalisationConfig(sigma_x_m=1000.0, sigma_y_m=500.0, sigma_z_m=3.0,
                             quadrature_points=3)
    belief = GaussHermiteBelief.from_config(loc)
    assert belief.size == 27 and belief.points_per_axis == (3, 3, 3)
    w, d = belief.weights, belief.offsets
    assert w.sum() == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(w @ d, 0.0, atol=1e-9)
    # 3 nodes integrate polynomials up to degree 5 exactly: E x² = σ², E x⁴ = 3σ⁴, E x²y² = σx²σy²
    sig = np.array([1000.0, 500.0, 3.0])
    np.testing.assert_allclose(w @ d**2, sig**2, rtol=1e-12)
    np.testing.assert_allclose(w @ d**4, 3 * sig**4, rtol=1e-12)
    assert w @ (d[:, 0] ** 2 * d[:, 1] ** 2) == pytest.approx(sig[0] ** 2 * sig[1] ** 2, rel=1e-12)
    px, py, pz = belief.points(np.array([1.0, 2.0]), np.array([3.0, 4.0]), np.array([-5.0, -6.0]))
    assert px.shape == (2, 27)
    np.testing.assert_allclose(pz[1] - (-6.0), d[:, 2])


def test_point_belief_has_one_point():
    loc = LocalisationConfig(sigma_x_m=0.0, sigma_y_m=0.0, sigma_z_m=0.0, quadrature_points=5)
    belief = GaussHermiteBelief.from_config(loc)
    assert belief.size == 1 and np.all(belief.offsets == 0) and belief.weights[0] == 1.0
    flat = GaussHermiteBelief.from_config(LocalisationConfig(sigma_z_m=0.0, quadrature_points=4))
    assert flat.points_per_axis == (4, 4, 1) and flat.size == 16


def seen(x, y, z, t=0.0) -> Observation:
    """What vehicles at x, y, z know with a perfect sensor."""
    x = np.asarray(x, dtype=np.float64)
    return PerfectSensor().observe(np.broadcast_to(t, x.shape), x, y, z)


# ----------------------------------------------------------------------------- baselines
def stepped_cavity() -> Cavity:
    """Ice base at −20 m; sea bed −200 m west of x = 10 km, −160 m east; a wall at x ≥ 18 km."""
    shape = (10, 10, 20)
    hfac = np.ones(shape)
    hfac[0] = 0.0
    hfac[8:, :, 10:] = 0.0
    hfac[:, :, 18:] = 0.0
    return Cavity(make_dataset(shape=shape, spacing=(20.0, 1000.0, 1000.0), hfac_c=hfac))


def test_depth_fraction_targets_three_quarters_of_the_local_column():
    geometry = stepped_cavity().geometry
    policy = DepthFraction(geometry, 0.75)
    x = np.array([5500.0, 15500.0, 10000.0, 19500.0])  # column centres, midway, in the wall
    y = np.full(4, 5500.0)
    target = policy.command(seen(x, y, np.full(4, -50.0)))
    np.testing.assert_allclose(target[:3], [-20 - 0.75 * 180, -20 - 0.75 * 140,
                                            -20 - 0.75 * 160])
    assert np.isnan(target[3])
    with pytest.raises(ValueError, match="depth fraction"):
        DepthFraction(geometry, 1.5)


def test_drift_is_uncontrolled():
    assert np.isnan(Drift().command(seen(np.zeros(3), np.zeros(3), np.zeros(3)))).all()


# ----------------------------------------------------------------------------- MDP / QMDP
class FakePolicy:
    """States at given positions with given Q rows (−inf = infeasible); nearest state by brute
    force (Euclidean metres), like ``planning.PolicyStore``."""

    def __init__(self, positions: np.ndarray, q: np.ndarray, levels: np.ndarray):
        self.positions, self.q, self.levels = positions, q, levels

    def _nearest(self, x, y, z):
        p = np.column_stack([np.ravel(x), np.ravel(y), np.ravel(z)])
        d2 = ((p[:, None, :] - self.positions[None, :, :]) ** 2).sum(axis=2)
        return np.argmin(d2, axis=1)

    def target_depth(self, x, y, z):
        return self.levels[np.argmax(self.q[self._nearest(x, y, z)], axis=1)]

    def q_at(self, x, y, z):
        q = self.q[self._nearest(x, y, z)]
        return q, np.isfinite(q)


def random_policy(geometry, seed=0, stride=1000.0, infeasible=0.3) -> FakePolicy:
    rng = np.random.default_rng(seed)
    grid = geometry.grid
    levels = np.arange(-30.0, -200.0, -25.0)
    xs = np.arange(grid.xc[0], grid.xc[-1] + 1, stride)
    ys = np.arange(grid.yc[0], grid.yc[-1] + 1, stride)
    zz, yy, xx = np.meshgrid(levels, ys, xs, indexing="ij")
    ok = geometry.navigable(xx, yy, zz)
    positions = np.column_stack([xx[ok], yy[ok], zz[ok]])
    q = rng.normal(size=(len(positions), levels.size))
    q[rng.random(q.shape) < infeasible] = -np.inf
    q[np.arange(len(q)), rng.integers(0, levels.size, len(q))] = rng.normal(size=len(q))
    return FakePolicy(positions, q, levels)


def test_fake_policy_satisfies_the_lookup_protocol():
    assert isinstance(random_policy(stepped_cavity().geometry), PolicyLookup)


def test_mdp_controller_takes_the_nearest_state_action():
    geometry = stepped_cavity().geometry
    policy = random_policy(geometry)
    rng = np.random.default_rng(1)
    x, y, z = rng.uniform(1000, 17000, 50), rng.uniform(1000, 9000, 50), rng.uniform(-150, -30, 50)
    x[3] = np.nan  # an ended rollout
    controller = MDPController(policy)
    target = controller.command(seen(x, y, z))
    live = np.isfinite(x)
    np.testing.assert_array_equal(target[live], policy.target_depth(x[live], y[live], z[live]))
    assert np.isnan(target[3])


def reference_qmdp(policy, geometry, belief, ex, ey, ez, depth_rating=np.inf):
    """Paper eq. 7, one vehicle and one belief point at a time."""
    actions = []
    for e in zip(ex, ey, ez, strict=True):
        probs, qs, feas = [], [], []
        for w, off in zip(belief.weights, belief.offsets, strict=True):
            p = np.array(e) + off
            ok = bool(geometry.navigable(p[:1], p[1:2], p[2:])[0]) and p[2] >= -depth_rating
            q, f = policy.q_at(p[:1], p[1:2], p[2:])
            probs.append(w if ok else 0.0)
            qs.append(q[0])
            feas.append(f[0])
        probs = np.array(probs)
        if probs.sum() == 0:
            actions.append(policy.target_depth(*(np.array([v]) for v in e))[0])
            continue
        probs /= probs.sum()
        allowed = np.ones(policy.levels.size, bool)
        for p, f in zip(probs, feas, strict=True):
            if p > 0:
                allowed &= f
        if not allowed.any():
            actions.append(policy.target_depth(*(np.array([v]) for v in e))[0])
            continue
        best, best_value = None, -np.inf
        for a in np.flatnonzero(allowed):
            value = sum(p * q[a] for p, q in zip(probs, qs, strict=True) if p > 0)
            if value > best_value:
                best, best_value = a, value
        actions.append(policy.levels[best])
    return np.array(actions)


@pytest.mark.parametrize("quadrature_points", [2, 3])
def test_qmdp_matches_the_reference_implementation(quadrature_points):
    geometry = stepped_cavity().geometry
    policy = random_policy(geometry, seed=4, infeasible=0.15)
    loc = LocalisationConfig(sigma_x_m=700.0, sigma_y_m=700.0, sigma_z_m=10.0,
                             quadrature_points=quadrature_points)
    controller = QMDPController(policy, geometry, loc, depth_rating_m=180.0)
    rng = np.random.default_rng(5)
    n = 60
    ex, ey = rng.uniform(1000, 18000, n), rng.uniform(1000, 9000, n)  # some near the wall
    ez = rng.uniform(-170, -30, n)
    controller.reset(n, VehicleStreams.from_seed(0, np.arange(n)))
    got = controller.select(ex, ey, ez)
    expected = reference_qmdp(policy, geometry, controller.belief, ex, ey, ez, 180.0)
    np.testing.assert_array_equal(got, expected)
    d = controller.diagnostics()
    assert d["belief_points"] == quadrature_points**3 and d["decisions"] == n
    assert 0 < d["fallback_decisions"] < n  # both branches exercised


def test_qmdp_truncates_the_belief_to_navigable_water_and_falls_back():
    geometry = stepped_cavity().geometry
    levels = np.array([-50.0, -100.0])
    # two states: west one allows only level 0, east one (beyond the wall) only level 1
    positions = np.array([[16500.0, 5500.0, -50.0], [19500.0, 5500.0, -50.0]])
    q = np.array([[1.0, -np.inf], [-np.inf, 5.0]])
    policy = FakePolicy(positions, q, levels)
    loc = LocalisationConfig(sigma_x_m=1500.0, sigma_y_m=0.0, sigma_z_m=0.0)
    controller = QMDPController(policy, geometry, loc)
    controller.reset(1, VehicleStreams.from_seed(0, [0]))
    # belief points at 16.5 km ± 2.6 km: the east one is in the wall and carries no probability
    assert controller.select(np.array([16500.0]), np.array([5500.0]), np.array([-50.0]))[0] == -50
    assert controller.fallback_decisions == 0
    # wide open water: now both states are believed possible, their feasible sets are disjoint
    wide = FakePolicy(np.array([[5500.0, 5500.0, -50.0], [9500.0, 5500.0, -50.0]]), q, levels)
    controller = QMDPController(wide, geometry, loc)
    controller.reset(1, VehicleStreams.from_seed(0, [0]))
    assert controller.select(np.array([8000.0]), np.array([5500.0]), np.array([-50.0]))[0] == -100
    assert controller.fallback_decisions == 1  # the estimate's nearest state (east) decides


@pytest.mark.parametrize("sigma", [0.0, 1e-6])
def test_qmdp_equals_mdp_as_sigma_goes_to_zero(sigma):
    geometry = stepped_cavity().geometry
    policy = random_policy(geometry, seed=2)
    loc = LocalisationConfig(sigma_x_m=sigma, sigma_y_m=sigma, sigma_z_m=sigma)
    qmdp = QMDPController(policy, geometry, loc)
    mdp = MDPController(policy)
    rng = np.random.default_rng(3)
    n = 200
    x, y, z = rng.uniform(600, 17400, n), rng.uniform(600, 9400, n), rng.uniform(-150, -30, n)
    for controller in (qmdp, mdp):
        controller.reset(n, VehicleStreams.from_seed(0, np.arange(n)))
    np.testing.assert_array_equal(qmdp.command(seen(x, y, z)), mdp.command(seen(x, y, z)))
    assert qmdp.fallback_decisions == 0


# ----------------------------------------------------------------------------- with the planner
@functools.cache
def planned():
    """A small cavity whose eastward current is fastest near the ice, with a solved policy for
    a box in the east."""
    from icenav.planning import Lattice, plan

    shape = (8, 10, 16)
    hfac = np.ones(shape)
    hfac[0] = 0.0
    ds = make_dataset(
        shape=shape, spacing=(20.0, 1000.0, 1000.0), times=np.arange(0, 6 * DAY, 6 * 3600.0),
        u=lambda x, y, z, t: 0.03 + 0.0005 * (z + 80) + 0.01 * np.cos(t / DAY) + 0 * y,
        v=lambda x, y, z, t: 0.0003 * (z + 80) * np.sin(t / (2 * DAY)) + 0 * x,
        hfac_c=hfac)
    cavity = Cavity(ds)
    region = Region("east", 100.0, box=(9000.0, 1e9, -1e9, 1e9))
    planner = PlannerConfig(stride_xy_m=1000.0, stride_z_m=20.0)
    lattice = Lattice.for_planner(cavity.geometry, [region], planner, VehicleConfig())
    store = plan(cavity, lattice, planner, VehicleConfig(), progress=False).store
    return cavity, region, planner, store


def rollouts(controller, n=8, seed=1, vehicle_ids=None, start=(2500.0, 5000.0, -60.0),
             sensor=None):
    cavity, region, planner, _ = planned()
    experiment = ExperimentConfig(horizon_days=2.0, seed=seed)
    return simulate(cavity, controller, start_xyz=start, n=n, regions=[region],
                    vehicle=VehicleConfig(), planner=planner, experiment=experiment,
                    sensor=sensor, progress=False, vehicle_ids=vehicle_ids)


def test_controllers_accept_the_planning_store():
    cavity, _, _, store = planned()
    assert isinstance(store, PolicyLookup)
    rng = np.random.default_rng(0)
    x, y, z = rng.uniform(1000, 12000, 30), rng.uniform(1000, 9000, 30), rng.uniform(-140, -30, 30)
    mdp = MDPController(store)
    np.testing.assert_array_equal(mdp.command(seen(x, y, z)), store.target_depth(x, y, z))
    around = MDPController(store, interpolate=True)
    np.testing.assert_array_equal(around.command(seen(x, y, z)),
                                  store.levels[store.interpolated_action(x, y, z)])
    for lookup, interpolate in (("nearest", False), ("interpolated", True)):
        built = build_controller("mdp", store, cavity.geometry,
                                 ExperimentConfig(mdp_lookup=lookup), VehicleConfig(),
                                 LocalisationConfig())
        assert built.interpolate is interpolate
    qmdp = QMDPController(store, cavity.geometry, LocalisationConfig(sigma_x_m=0.0,
                                                                       sigma_y_m=0.0,
                                                                       sigma_z_m=0.0))
    qmdp.reset(30, VehicleStreams.from_seed(0, np.arange(30)))
    np.testing.assert_array_equal(qmdp.command(seen(x, y, z)), mdp.command(seen(x, y, z)))


def test_qmdp_rollouts_equal_mdp_rollouts_for_a_point_belief():
    cavity, _, _, store = planned()
    point = LocalisationConfig(sigma_x_m=0.0, sigma_y_m=0.0, sigma_z_m=0.0)
    a = rollouts(MDPController(store))
    b = rollouts(QMDPController(store, cavity.geometry, point))
    for name in ("status", "end_time_s", "energy_j", "track_x", "track_z", "track_target_z"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert b.diagnostics["controller_fallback_decisions"] == 0
    assert b.diagnostics["controller_belief_points"] == 1


def test_noisy_qmdp_rollouts_reproduce_and_split():
    cavity, _, _, store = planned()
    loc = LocalisationConfig(noise_model="correlated", correlation_time_s=DAY)

    def qmdp():
        return QMDPController(store, cavity.geometry, loc)

    def fly(**kwargs):
        return rollouts(qmdp(), sensor=GaussianFixSensor(loc), **kwargs)

    whole = fly(n=6, seed=9)
    again = fly(n=6, seed=9)
    parts = [fly(n=ids.size, seed=9, vehicle_ids=ids)
             for ids in (np.array([0, 1]), np.arange(2, 6))]
    other = fly(n=6, seed=10)
    for name in ("status", "start_time_s", "energy_j", "track_x", "track_y", "track_z",
                 "track_target_z"):
        np.testing.assert_array_equal(getattr(whole, name), getattr(again, name))
        np.testing.assert_array_equal(getattr(whole, name),
                                      np.concatenate([getattr(p, name) for p in parts]))
    assert not np.array_equal(whole.track_target_z, other.track_target_z, equal_nan=True)
    assert whole.diagnostics["controller_quadrature"] == "Gauss-Hermite 3 x 3 x 3"


# ----------------------------------------------------------------------------- QMDP over particles
@functools.cache
def planned_with_statistics():
    """``planned``'s cavity and policy with the flow statistics the policy was made from."""
    from icenav.planning import Lattice, plan

    cavity, region, planner, _ = planned()
    lattice = Lattice.for_planner(cavity.geometry, [region], planner, VehicleConfig())
    result = plan(cavity, lattice, planner, VehicleConfig(), progress=False)
    return cavity, result.store, result.flow_statistics


def particle_qmdp(n_particles: int = 200, **settings) -> ParticleQMDPController:
    cavity, store, statistics = planned_with_statistics()
    particles = ParticleFilter(statistics, cavity.geometry, PlannerConfig().decision_period_s,
                               n_particles, **settings)
    return ParticleQMDPController(store, cavity.geometry, particles, belief_points=16)


def test_particle_qmdp_with_exact_readings_flies_as_the_mdp():
    """Exact fixes pin every particle to the truth: the belief is a point, QMDP is the MDP."""
    _, store, _ = planned_with_statistics()
    exact = LocalisationConfig(sigma_x_m=0.0, sigma_y_m=0.0, sigma_z_m=0.0)
    a = rollouts(MDPController(store))
    b = rollouts(particle_qmdp(), sensor=GaussianFixSensor(exact))
    for name in ("status", "end_time_s", "energy_j", "track_x", "track_z", "track_target_z"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert b.diagnostics["controller_filter_restarts"] == 0


def belief_lookahead(loc: LocalisationConfig, n_particles: int = 200, hypotheses: int = 8,
                     **settings) -> BeliefLookaheadController:
    cavity, store, statistics = planned_with_statistics()
    delta = PlannerConfig().decision_period_s
    particles = ParticleFilter(statistics, cavity.geometry, delta, n_particles, **settings)
    return BeliefLookaheadController(store, cavity.geometry, particles,
                                     next_readings(loc, delta, None), hypotheses=hypotheses,
                                     belief_points=16)


def test_the_belief_lookahead_with_exact_readings_flies_as_the_mdp():
    """Exact fixes: the belief is a point and the next readings pin every hypothesis down, so
    every next-step loss is 0 and the lookahead is the MDP."""
    _, store, _ = planned_with_statistics()
    exact = LocalisationConfig(sigma_x_m=0.0, sigma_y_m=0.0, sigma_z_m=0.0)
    a = rollouts(MDPController(store))
    b = rollouts(belief_lookahead(exact), sensor=GaussianFixSensor(exact))
    for name in ("status", "end_time_s", "energy_j", "track_x", "track_z", "track_target_z"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert b.diagnostics["controller_lookahead_hypotheses"] == 8


def test_the_belief_lookahead_charges_uncertainty_and_reproduces():
    """On noisy fixes (σ 1000 m): the next-step loss is never negative, is positive for some
    beliefs and shrinks as the next fix sharpens; the decisions differ from QMDP's on the same
    belief somewhere; the rollouts reproduce and split across batches."""
    loc = LocalisationConfig(sigma_x_m=1000.0, sigma_y_m=1000.0, sigma_z_m=3.0)
    controller = belief_lookahead(loc)
    n = 40
    controller.reset(n, VehicleStreams.from_seed(3, np.arange(n)))
    sensor = GaussianFixSensor(loc)
    sensor.reset(VehicleStreams.from_seed(3, np.arange(n)))
    rng = np.random.default_rng(5)
    x, y = rng.uniform(1500.0, 8000.0, n), rng.uniform(1500.0, 8500.0, n)
    controller.command(sensor.observe(np.zeros(n), x, y, np.full(n, -60.0)))
    rows = np.arange(n)
    points = controller._belief_points(rows)
    prob = np.full(points[0].shape, 1.0 / controller.belief_points)
    score, _ = qmdp_scores(controller.policy, controller.geometry, np.inf, *points, prob)
    candidates = np.isfinite(score)
    losses = {}
    for sigma in (5000.0, 1000.0, 10.0):
        controller.next_readings = next_readings(
            LocalisationConfig(sigma_x_m=sigma), PlannerConfig().decision_period_s, None)
        losses[sigma] = controller.next_step_loss(rows, *points, candidates)
        assert (losses[sigma] >= 0).all() and not losses[sigma][~candidates].any()
    assert losses[5000.0].max() > 0
    assert losses[5000.0].sum() > losses[1000.0].sum() > losses[10.0].sum()
    chosen = best_levels(controller.policy.levels,
                         np.where(candidates, score - controller.policy.discount
                                  * losses[5000.0], -np.inf))
    assert (chosen != best_levels(controller.policy.levels, score)).any()

    flown = rollouts(belief_lookahead(loc), n=6, sensor=GaussianFixSensor(loc))
    again = rollouts(belief_lookahead(loc), n=6, sensor=GaussianFixSensor(loc))
    np.testing.assert_array_equal(flown.track_target_z, again.track_target_z)
    part = rollouts(belief_lookahead(loc), n=2, vehicle_ids=[1, 4],
                    sensor=GaussianFixSensor(loc))
    np.testing.assert_array_equal(part.track_target_z, flown.track_target_z[[1, 4]])


def test_the_belief_lookahead_needs_a_hypothesis():
    with pytest.raises(ValueError, match="lookahead hypotheses must be at least 1"):
        belief_lookahead(LocalisationConfig(), hypotheses=0)


def test_particle_qmdp_keeps_a_belief_from_noisy_fixes():
    """With the paper's noisy fixes (σ 500 m) the particle belief is nearer the truth than the
    fixes are, decision after decision; the rollouts reproduce and split across batches."""
    loc = LocalisationConfig(sigma_x_m=500.0, sigma_y_m=500.0, sigma_z_m=3.0)
    flown = rollouts(particle_qmdp(300, process_sigma_m=100.0), sensor=GaussianFixSensor(loc))
    later = flown.estimate_errors()[:, 3:]  # the belief's mean, once a few fixes are in
    later = later[np.isfinite(later)]
    assert later.size >= 20
    assert np.sqrt(np.mean(later**2)) < 0.8 * np.sqrt(2) * 500.0  # one fix: √2 σ RMS
    again = rollouts(particle_qmdp(300, process_sigma_m=100.0), sensor=GaussianFixSensor(loc))
    np.testing.assert_array_equal(flown.track_x, again.track_x)
    part = rollouts(particle_qmdp(300, process_sigma_m=100.0), n=3, vehicle_ids=[2, 5, 7],
                    sensor=GaussianFixSensor(loc))
    np.testing.assert_array_equal(part.track_x, flown.track_x[[2, 5, 7]])


def test_release_groups_fly_stateful_policies_on_their_own_copies():
    """Through a 6-snapshot cache the vehicles fly in interleaved release groups, each on its
    own copy of the controller and the sensor: QMDP on correlated fixes and QMDP over
    particles (carried through a model frame) give the rows and counters of the record in
    memory, bitwise, and the copies leave the original's batch state alone."""
    from icenav.guidance.frame import ModelFrameController
    from icenav.simulation.montecarlo import release_batches

    cavity, region, planner, store = planned()
    small = with_snapshot_cache(cavity, 6)
    loc = LocalisationConfig(noise_model="correlated", correlation_time_s=DAY)

    def policies(geometry):
        qmdp = QMDPController(store, geometry, loc)
        particles = ModelFrameController(particle_qmdp(100), cavity.grid, cavity.grid)
        return (qmdp, GaussianFixSensor(loc)), (particles, GaussianFixSensor(loc))

    experiment = ExperimentConfig(horizon_days=2.0, seed=4)
    kw = dict(start_xyz=(2500.0, 5000.0, -60.0), n=12, regions=[region],
              vehicle=VehicleConfig(), planner=planner, experiment=experiment, progress=False)
    for (want_policy, want_sensor), (policy, sensor) in zip(policies(cavity.geometry),
                                                           policies(small.geometry),
                                                           strict=True):
        want = simulate(cavity, want_policy, sensor=want_sensor, **kw)
        got = simulate(small, policy, sensor=sensor, **kw)
        assert len(release_batches(small.flow, want.start_time_s)) >= 3
        for name in ROW_FIELDS:
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name),
                                          err_msg=f"{policy.name}: {name}")
        assert got.diagnostics == want.diagnostics

    def exact_fixes(x) -> Observation:
        sensor = GaussianFixSensor(LocalisationConfig(sigma_x_m=0.0, sigma_y_m=0.0,
                                                      sigma_z_m=0.0))
        sensor.reset(VehicleStreams.from_seed(0, np.arange(x.size)))
        return sensor.observe(np.zeros(x.size), x, np.full(x.size, 5000.0),
                              np.full(x.size, -60.0))

    original = particle_qmdp(50)
    original.reset(2, VehicleStreams.from_seed(0, np.arange(2)))
    original.command(exact_fixes(np.array([2500.0, 3000.0])))
    kept = original.filter.x.copy()
    other = copy.copy(original)
    assert other.filter is not original.filter and other.policy is original.policy
    other.reset(3, VehicleStreams.from_seed(1, np.arange(3)))
    other.command(exact_fixes(np.full(3, 4000.0)))
    np.testing.assert_array_equal(original.filter.x, kept)


def test_the_position_steered_by_is_recorded_at_every_decision():
    """MDP (perfect position): the truth at every decision, nothing at the final record;
    drifting: nothing (no command); QMDP on the paper's fixes (independent, σ 500 m per axis):
    the fix, whose horizontal error has the Rayleigh median σ √(2 ln 2) = 589 m."""
    cavity, _, _, store = planned()
    mdp = rollouts(MDPController(store), n=6)
    final = np.isfinite(mdp.track_x).sum(axis=1) - 1  # every record before it is a decision
    decided = np.arange(mdp.track_x.shape[1])[None, :] < final[:, None]
    np.testing.assert_array_equal(mdp.track_estimate_x[decided], mdp.track_x[decided])
    np.testing.assert_array_equal(mdp.track_estimate_y[decided], mdp.track_y[decided])
    assert np.isnan(mdp.track_estimate_x[~decided]).all()
    assert np.isnan(rollouts(Drift(), n=3).track_estimate_x).all()
    loc = LocalisationConfig(sigma_x_m=500.0, sigma_y_m=500.0, sigma_z_m=3.0,
                             noise_model="independent")
    qmdp = rollouts(QMDPController(store, cavity.geometry, loc), n=60,
                    sensor=GaussianFixSensor(loc))
    errors = qmdp.estimate_errors()
    errors = errors[np.isfinite(errors)]
    assert errors.size > 500
    assert np.median(errors) == pytest.approx(500.0 * np.sqrt(2 * np.log(2)), rel=0.08)


def test_a_model_frame_controller_carries_its_estimate_back_into_the_truths_frame():
    """Planned on a spherical grid centred elsewhere than the truth's: the controller sees the
    observation in its model's frame, and what it steered by comes back in the truth's."""
    from icenav.guidance.frame import ModelFrameController
    from icenav.ocean.grid import CGrid

    def grid(origin):
        return CGrid.from_dataset(make_dataset(shape=(3, 6, 8), spacing=(20.0, 0.05, 0.1),
                                               origin=origin,
                                               attrs={"icenav_geometry": "sphericalpolar"}))

    truth, model = grid((-100.0, -75.0)), grid((-100.3, -75.1))

    class SteersByWhatItSees:
        name = "echo"

        def reset(self, n, streams):
            pass

        def command(self, observation):
            self.seen = (observation.x, observation.y)
            return np.full(observation.x.shape, -30.0)

        def position_estimate(self):
            return self.seen

    wrapped = ModelFrameController(SteersByWhatItSees(), truth, model)
    x, y = np.array([1000.0, -5000.0]), np.array([2000.0, 800.0])
    wrapped.command(seen(x, y, np.array([-30.0, -30.0])))
    assert not np.allclose(wrapped.controller.seen[0], x)  # another frame
    back = wrapped.position_estimate()
    np.testing.assert_allclose(back[0], x, atol=1e-6)
    np.testing.assert_allclose(back[1], y, atol=1e-6)
    assert ModelFrameController(Drift(), truth, model).position_estimate() is None


def test_particle_qmdp_needs_raw_readings():
    controller = particle_qmdp()
    controller.reset(2, VehicleStreams.from_seed(0, [0, 1]))
    with pytest.raises(ValueError, match="raw readings"):
        controller.command(seen([1000.0, 2000.0], [5000.0, 5000.0], [-60.0, -60.0]))
