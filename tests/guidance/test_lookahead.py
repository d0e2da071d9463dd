"""The belief lookahead's parts by hand: the next-step loss G of two particles that want
different depths, with uninformative and with decisive readings; and the readings a vehicle
expects next (fix, ranges in and out of range, drop-outs, exact sensors)."""

from __future__ import annotations

import numpy as np

from icenav.config import AcousticConfig, LocalisationConfig
from icenav.guidance.lookahead import EXACT_READING_SIGMA_M, next_readings
from icenav.guidance.lookahead import next_step_loss as loss_kernel

FAILURE = -100.0
#: Two states (0, 1) on two lattice columns (0, 1) at both of two levels (node_state[c, a]).
NODE_STATE = np.array([[0, 0], [1, 1]], dtype=np.int64)
LEVELS = np.array([-10.0, -20.0])


def loss(q, weights, truth=(0, 1), column=(0, 1), ceiling=(0.0, 0.0), floor=(-30.0, -30.0),
         candidates=(True, True)):
    """E_o[G_a(o)] (n_levels,) of one vehicle whose two particles sit on columns ``column``."""
    return loss_kernel(np.array([candidates]), np.array([column], dtype=np.int64),
                       np.array([ceiling]), np.array([floor]), LEVELS, NODE_STATE,
                       np.asarray(q, dtype=np.float64), FAILURE,
                       np.asarray(truth, dtype=np.int64), np.asarray([weights], dtype=float))[0]


def test_uninformative_readings_cost_the_disagreement_between_the_particles():
    """Particle 0 wants level 0 (Q = 10 vs 0), particle 1 level 1: with readings that cannot
    tell them apart the next decision picks one depth for both, G = 10 − 5 = 5."""
    q = [[10.0, 0.0], [0.0, 10.0]]
    np.testing.assert_allclose(loss(q, [[1.0, 1.0], [1.0, 1.0]]), [5.0, 5.0])
    # weights are likelihoods: only their ratio within a hypothesis matters
    np.testing.assert_allclose(loss(q, [[0.2, 0.2], [3.0, 3.0]]), [5.0, 5.0])
    # 3:1 for the truth: G = 10 − max(7.5, 2.5) = 2.5 under either hypothesis
    np.testing.assert_allclose(loss(q, [[0.75, 0.25], [0.25, 0.75]]), [2.5, 2.5])


def test_decisive_readings_or_agreeing_particles_cost_nothing():
    q = [[10.0, 0.0], [0.0, 10.0]]
    np.testing.assert_array_equal(loss(q, [[1.0, 0.0], [0.0, 1.0]]), [0.0, 0.0])
    alike = [[10.0, 0.0], [7.0, 3.0]]
    np.testing.assert_array_equal(loss(alike, [[1.0, 1.0], [1.0, 1.0]]), [0.0, 0.0])


def test_an_infeasible_next_action_is_worth_failure():
    """Particle 1 cannot take level 0, which particle 0 prefers: level 0 for both is worth
    (10 + FAILURE)/2 = −45, so the shared choice is level 1 at (0 + 1)/2 and G = (10 + 1)/2 −
    0.5 = 5 (were the infeasible action ignored, level 0 would win at 5 and G be 0.5)."""
    q = [[10.0, 0.0], [-np.inf, 1.0]]
    np.testing.assert_allclose(loss(q, [[1.0, 1.0], [1.0, 1.0]]), [5.0, 5.0])


def test_particles_that_end_take_no_next_decision():
    """A particle off the lattice, or whose level is not navigable where it moved, has ended:
    as the truth it adds G = 0, and it drops out of the other hypothesis' posterior."""
    q = [[10.0, 0.0], [0.0, 10.0]]
    uninformative = [[1.0, 1.0], [1.0, 1.0]]
    np.testing.assert_array_equal(loss(q, uninformative, column=(0, -1)), [0.0, 0.0])
    # particle 1 under the ice at level 0 only (ceiling −15 m): level 1 still costs 5
    np.testing.assert_allclose(loss(q, uninformative, ceiling=(0.0, -15.0)), [0.0, 5.0])
    # only candidate actions are evaluated
    np.testing.assert_allclose(loss(q, uninformative, candidates=(False, True)), [0.0, 5.0])


def test_a_gaussian_fix_is_expected_with_its_sigma_and_an_exact_one_sharply():
    model = next_readings(LocalisationConfig(sigma_x_m=800.0), 14400.0, None)
    readings = model.draw(np.array([0.0, 100.0]), np.array([5.0, 5.0]),
                          np.array([[1.0, -2.0], [0.0, 0.0]]), np.zeros((2, 0)))
    np.testing.assert_array_equal(readings.fix_x, [800.0, 100.0])
    np.testing.assert_array_equal(readings.fix_y, [5.0 - 1600.0, 5.0])
    np.testing.assert_array_equal(readings.fix_sigma_m, [800.0, 800.0])
    assert np.isnan(readings.depth_z).all() and not readings.contact.any()
    exact = next_readings(LocalisationConfig(sigma_x_m=0.0), 14400.0, None)
    sharp = exact.draw(np.zeros(1), np.zeros(1), np.ones((1, 2)), np.zeros((1, 0)))
    assert sharp.fix_sigma_m[0] == EXACT_READING_SIGMA_M


def test_ranges_come_from_the_sources_in_range_that_do_not_drop_out():
    acoustic = AcousticConfig(range_sigma_m=100.0, range_sigma_per_km=5.0, max_range_km=50.0,
                              dropout_probability=0.25, fix_period_s=14400.0)
    sources = np.array([[0.0, 0.0], [30e3, 40e3], [0.0, 60e3]])
    model = next_readings(LocalisationConfig(sensing="acoustic", acoustic=acoustic), 14400.0,
                          sources)
    assert model.fix_sigma_m is None and model.normals_per_reading == 5
    readings = model.draw(np.zeros(2), np.zeros(2), np.ones((2, 5)),
                          np.array([[0.5, 0.5, 0.5], [0.1, 0.5, 0.5]]))
    # vehicle 0 hears source 0 (range 0) and 1 (50 km, σ 100 + 250 m); source 2 is 60 km away
    np.testing.assert_allclose(readings.range_sigma_m[0, :2], [100.0, 350.0])
    np.testing.assert_allclose(readings.ranges_m[0, :2], [100.0, 50e3 + 350.0])
    assert np.isnan(readings.ranges_m[0, 2]) and np.isnan(readings.fix_x).all()
    # vehicle 1's draw for source 0 falls below the drop-out probability
    assert np.isnan(readings.ranges_m[1, 0]) and np.isfinite(readings.ranges_m[1, 1])


def test_no_ranges_are_expected_before_the_next_fix_falls_due():
    slow = AcousticConfig(fix_period_s=2 * 14400.0)
    model = next_readings(LocalisationConfig(sensing="acoustic", acoustic=slow), 14400.0,
                          np.zeros((3, 2)))
    assert model.fix_sigma_m is None and model.sources_xy.shape == (0, 2)
    assert model.normals_per_reading == 2
