"""RecursiveLeastSquares against LeastSquares.refit on the same transitions (the double
pendulum and the arm with a small basis), the acceptance rule, the trust weight and the
trusted correction."""

import math

import numpy as np
import pytest

from fbl_drake.analysis import RunningGram
from fbl_drake.bases import AngleFeatures, LinearCorrection, PolynomialBasis
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.recursive_least_squares import (
    RecursiveLeastSquares,
    TrustedCorrection,
    accept_update,
    authority_repair,
    holdout_rms,
    ridge_grid,
    trust_weight,
)

SYSTEMS = {
    "double-pendulum": ["basis=rbf", "basis.num_functions=20"],
    "arm": ["system=arm", "learner=least-squares", "basis.degree=1", "basis.num_state_samples=200"],
}


@pytest.fixture(scope="module", params=sorted(SYSTEMS))
def fitted(request):
    """A LeastSquares learner after two small rounds, on each system."""
    problem = build_problem(load_config(overrides=SYSTEMS[request.param]))
    rollouts = 40 if request.param == "arm" else 30
    learner = LeastSquares(problem, LeastSquaresConfig(rounds=2, rollouts_per_round=rollouts))
    learner.learn()
    return learner


def test_normal_equations_fed_in_batches_give_refits_theta(fitted):
    stored = fitted.stored_transitions()
    T = fitted.num_transitions
    p = fitted.problem.parameterization
    rls = RecursiveLeastSquares(p.num_design, fitted.problem.num_inputs)
    a_all, target_all = [], []
    for rows in np.array_split(np.arange(T), 5):  # transitions arriving in five batches
        a, target = fitted.relabel_transitions(*(stored[k][rows] for k in ("x", "x_next", "u")))
        rls.add(p.design(stored["x"][rows], a), target)
        a_all.append(a)
        target_all.append(target)
    a, target = np.concatenate(a_all), np.concatenate(target_all)
    # The last refit's held-out split, drawn again from the generator as it found it.
    rng = np.random.default_rng()
    rng.bit_generator.state = fitted.split_state
    cfg = fitted.config
    hold = rng.permutation(T)[: max(1, round(cfg.holdout_fraction * T))]
    grid = ridge_grid(cfg.ridge_min, cfg.ridge_max, cfg.ridge_count)
    result = rls.fit(p.design(stored["x"][hold], a[hold]), target[hold], grid)
    assert rls.num_rows == T
    assert result.ridge == fitted.ridge
    scale = np.linalg.norm(fitted.theta)
    assert np.linalg.norm(result.theta - fitted.theta) <= 1e-9 * scale
    psi = p.design(stored["x"], a)
    weights = fitted.theta.reshape(fitted.problem.num_inputs, -1)
    assert holdout_rms(result.theta, psi, target) == pytest.approx(
        np.sqrt(np.mean((psi @ weights.T - target) ** 2)), rel=1e-9
    )
    # solve: every row at a weight relative to the whole G's mean diagonal.
    unit = np.trace(psi.T @ psi) / p.num_design
    direct = np.linalg.solve(
        psi.T @ psi + fitted.ridge * unit * np.eye(p.num_design), psi.T @ target
    )
    solved = rls.solve(fitted.ridge)
    assert np.linalg.norm(solved - direct.T.ravel()) <= 1e-9 * np.linalg.norm(solved)


def test_incremental_least_squares_fits_the_same_theta_to_round_off(fitted):
    # One round: the same rollouts whatever the fit (theta starts at zero), and the same
    # split (the same generator), so only the sums' round-off differs.
    problem = fitted.problem
    rollouts = fitted.config.rollouts_per_round

    def one_round(incremental: bool) -> LeastSquares:
        config = LeastSquaresConfig(rounds=1, rollouts_per_round=rollouts, incremental=incremental)
        learner = LeastSquares(problem, config, seed=3)
        learner.learn()
        return learner

    direct, incremental = one_round(False), one_round(True)
    assert incremental.ridge == direct.ridge
    scale = np.linalg.norm(direct.theta)
    assert np.linalg.norm(incremental.theta - direct.theta) <= 1e-9 * scale
    assert incremental.normal_equations.num_rows == direct.num_transitions
    assert direct.normal_equations.num_rows == 0  # the default path sums afresh each fit
    psi, target = incremental.relabel()
    np.testing.assert_allclose(
        incremental.normal_equations.gram, psi.T @ psi, rtol=1e-12, atol=1e-9
    )


def test_a_checkpointed_incremental_learner_rebuilds_its_normal_equations(fitted):
    problem = fitted.problem
    config = LeastSquaresConfig(rounds=1, rollouts_per_round=20, incremental=True)
    learner = LeastSquares(problem, config, seed=4)
    learner.learn()
    state = learner.state_dict()
    again = LeastSquares(problem, config, seed=4)
    again.load_state_dict(state)
    assert again.normal_equations.num_rows == 0  # rebuilt from the stored transitions
    again.refit()
    assert again.normal_equations.num_rows == learner.num_transitions
    np.testing.assert_array_equal(again.normal_equations.gram, learner.normal_equations.gram)


def test_holdout_rms_and_the_acceptance_rule():
    design = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    target = np.array([[1.0], [2.0], [3.0]])
    # theta = (1, 2) fits exactly; zeros (the nominal law) leave the targets themselves.
    assert holdout_rms(np.array([1.0, 2.0]), design, target) == 0.0
    assert holdout_rms(np.zeros(2), design, target) == pytest.approx(math.sqrt(14 / 3))
    assert accept_update(0.1, 0.2)
    assert not accept_update(0.2, 0.2)  # a tie keeps the law in use
    assert not accept_update(0.3, 0.2)
    assert not accept_update(math.nan, 0.2)
    assert accept_update(0.3, math.inf)


def test_propose_takes_a_better_fit_and_keeps_an_exact_law():
    rng = np.random.default_rng(7)
    true = rng.standard_normal(2 * 6)
    design = rng.standard_normal((300, 6))
    target = design @ true.reshape(2, 6).T  # noise-free: the true law's residual is 0
    rls = RecursiveLeastSquares(6, 2)
    for rows in np.array_split(np.arange(300), 3):
        rls.add(design[rows], target[rows])
    recent = slice(240, 300)  # the most recent transitions held out
    grid = ridge_grid(1e-12, 1e2, 29)
    fit, current, accept = rls.propose(design[recent], target[recent], grid, np.zeros(12))
    assert accept and current == pytest.approx(
        holdout_rms(np.zeros(12), design[recent], target[recent])
    )
    assert fit.holdout_rms < 1e-4 * current
    np.testing.assert_allclose(fit.theta, true, atol=1e-8)
    _, current, accept = rls.propose(design[recent], target[recent], grid, true)
    assert not accept and current < 1e-12


def test_trust_weight_is_one_then_a_smoothstep_then_zero():
    h = np.array([0.0, 1.0, 2.0, 3.0, 4.0, 10.0])
    np.testing.assert_allclose(trust_weight(h, 1.0, 3.0), [1.0, 1.0, 0.5, 0.0, 0.0, 0.0])
    # C^1: the slope vanishes at both ends.
    d = 1e-6
    for edge in (1.0, 3.0):
        slope = (trust_weight(edge + d, 1.0, 3.0) - trust_weight(edge - d, 1.0, 3.0)) / (2 * d)
        assert abs(slope) < 1e-5
    with pytest.raises(ValueError, match="h0 < h1"):
        trust_weight(h, 2.0, 1.0)


def _covered_correction():
    """A one-input correction linear in theta = (1, 2, 3, 4), the (x, v) of its 400 rows
    uniform in [-1, 1]^2, and their Gram matrix."""
    correction = LinearCorrection(AngleFeatures(1), PolynomialBasis(1, 1), num_inputs=1)
    rng = np.random.default_rng(0)
    x, v = rng.uniform(-1, 1, (400, 1)), rng.uniform(-1, 1, (400, 1))
    coverage = RunningGram(correction)
    coverage.add(x, v)
    theta = np.array([1.0, 2.0, 3.0, 4.0])
    return correction, theta, x, v, coverage


def test_trusted_correction_keeps_the_covered_points_and_drops_the_far_ones():
    correction, theta, x, v, coverage = _covered_correction()
    trusted = TrustedCorrection(lambda x, v: correction.correction(theta, x, v), coverage)
    assert trusted.h0 == pytest.approx(10 * 4 / 400)
    assert trusted.h1 == pytest.approx(100 * 4 / 400)
    # The rows themselves (leverage up to about (1 + 3 + 3 + 9) / N = 4 p / N at the
    # corners) keep the whole correction.
    np.testing.assert_array_equal(trusted.weights(x, v), 1.0)
    np.testing.assert_array_equal(trusted(x, v), correction.correction(theta, x, v))
    # Between h0 and h1 the weight falls; beyond, nothing is left.
    tight = TrustedCorrection(trusted.correction, coverage, low=1.0, high=8.0)
    corner = tight.weights(np.array([[1.0]]), np.array([[1.0]]))[0]
    assert 0 < corner < 1
    far = trusted(np.array([[30.0]]), np.array([[0.5]]))
    assert far.shape == (1, 1) and far[0, 0] == 0.0


def test_outside_x_the_trusted_correction_is_the_nearest_state_in_xs():
    """blend: inside the box the law's correction times its weight; outside it the
    correction and the weight of x clipped into the box, in place of the law's."""
    correction, theta, _, _, coverage = _covered_correction()
    delta = lambda x, v: correction.correction(theta, x, v)  # noqa: E731
    trusted = TrustedCorrection(delta, coverage, box=(np.array([-1.0]), np.array([1.0])))
    plain = TrustedCorrection(delta, coverage)
    u_m = np.array([0.25])  # the nominal law's part of the command
    for point in (np.array([0.3]), np.array([30.0])):
        v_k = np.array([0.5])
        law_correction = delta(point[None], v_k[None])[0]
        u, used, weight = trusted.blend(point, v_k, u_m + law_correction, law_correction)
        nearest = np.clip(point, -1.0, 1.0)
        expected = delta(nearest[None], v_k[None])[0]
        assert weight == trusted.weights(nearest[None], v_k[None])[0] == 1.0
        np.testing.assert_allclose(used, expected)
        np.testing.assert_allclose(u, u_m + expected)
    # Without a box, the far point keeps the nominal law alone.
    far = np.array([30.0])
    far_correction = delta(far[None], v_k[None])[0]
    u, used, weight = plain.blend(far, v_k, u_m + far_correction, far_correction)
    assert weight == 0.0 and used[0] == 0.0
    np.testing.assert_allclose(u, u_m)


def test_with_v_radius_the_trust_is_the_leverage_at_v_scaled_into_vs_ball():
    """Beyond V the weight is that of v scaled onto V's sphere (the correction is affine
    in v); inside V it is v's own. Without v_radius a large v is not trusted at all."""
    correction, theta, _, _, coverage = _covered_correction()
    delta = lambda x, v: correction.correction(theta, x, v)  # noqa: E731
    plain = TrustedCorrection(delta, coverage)
    scaled = TrustedCorrection(delta, coverage, v_radius=1.0)
    x = np.array([[0.2], [0.2], [-0.4]])
    v = np.array([[0.5], [40.0], [-40.0]])
    on_sphere = np.array([[0.5], [1.0], [-1.0]])
    np.testing.assert_array_equal(scaled.weights(x, v), plain.weights(x, on_sphere))
    np.testing.assert_array_equal(scaled.weights(x, v), 1.0)
    np.testing.assert_array_equal(plain.weights(x[1:], v[1:]), 0.0)
    # The correction itself is still the law's at v: only its weight is taken in V.
    np.testing.assert_allclose(scaled(x, v), delta(x, v))
    with pytest.raises(ValueError, match="v_radius"):
        TrustedCorrection(delta, coverage, v_radius=0.0)


def _gain_floor(alpha: np.ndarray, gain: np.ndarray) -> float:
    """The smallest v^T gain v / v^T alpha v over v (symmetric parts): the share of
    alpha's gain that ``gain`` keeps along its worst direction."""
    lower = np.linalg.cholesky(0.5 * (alpha + alpha.T))
    inverse = np.linalg.inv(lower)
    return float(np.linalg.eigvalsh(inverse @ (0.5 * (gain + gain.T)) @ inverse.T)[0])


def test_authority_repair_is_the_smallest_change_that_keeps_the_floor():
    """A slope that makes the law's gain indefinite is repaired by a positive
    semidefinite D that keeps exactly the floor along the law's worst direction (in the
    nominal gain's coordinates), and is the smallest such change in the Frobenius norm:
    the negative part of M = sym(slope) + (1 - floor) sym(alpha), so M + D is positive
    semidefinite and singular, and D is 0 along M's other eigenvectors; a slope that
    keeps the floor, a floor of -inf, or a nominal gain that is not positive definite
    need no repair. The nominal gain spans three orders of magnitude, as the arm's mass
    matrix does; the repair's torque stays of the slope's size, not the floor's share of
    the heaviest joint's inertia."""
    rng = np.random.default_rng(5)
    basis = np.linalg.qr(rng.standard_normal((7, 7)))[0]
    alpha = basis @ np.diag(np.geomspace(3.0, 3e-3, 7)) @ basis.T
    inverse = np.linalg.inv(np.linalg.cholesky(alpha))

    def shares(gain):  # the law's gain over the nominal's, along its eigenvectors
        return np.linalg.eigh(inverse @ (0.5 * (gain + gain.T)) @ inverse.T)

    repaired = 0
    for _ in range(20):
        slope = rng.standard_normal((7, 7)) * 0.01
        before, _ = shares(alpha + slope)
        repair = authority_repair(alpha, slope, 0.25)
        if before[0] >= 0.25:
            assert repair is None
            continue
        repaired += 1
        np.testing.assert_allclose(repair, repair.T, atol=1e-15)
        assert np.linalg.eigvalsh(repair)[0] > -1e-12 * np.abs(repair).max()
        after, _ = shares(alpha + slope + repair)
        assert after[0] == pytest.approx(0.25, abs=1e-9)
        M = 0.5 * (slope + slope.T) + 0.75 * alpha
        values, vectors = np.linalg.eigh(M)
        np.testing.assert_allclose(repair, (vectors * np.maximum(-values, 0)) @ vectors.T)
        assert np.linalg.eigvalsh(M + repair)[0] == pytest.approx(0.0, abs=1e-12)
        # Any smaller change along the repair fails the floor.
        assert shares(alpha + slope + 0.99 * repair)[0][0] < 0.25
        assert np.linalg.norm(repair, 2) <= np.linalg.norm(slope, 2) + 1e-12
        assert authority_repair(alpha, slope, -math.inf) is None
        assert authority_repair(-np.eye(7), slope, 0.25) is None  # not a mass matrix
        assert authority_repair(alpha, slope + repair, 0.2) is None
    assert repaired >= 5
    assert authority_repair(alpha, 0.5 * alpha, 0.25) is None  # a heavier model: kept
    assert authority_repair(alpha, -0.7 * alpha, 0.25) is None  # 0.3 of it kept
    np.testing.assert_allclose(authority_repair(alpha, -0.8 * alpha, 0.25), 0.05 * alpha)
    with pytest.raises(ValueError, match=r"authority_floor must be < 1 \(-inf: none\), got 1.0"):
        TrustedCorrection(lambda x, v: x, _covered_correction()[4], authority_floor=1.0)


def test_with_a_floor_the_trusted_correction_repairs_only_its_gain_in_v():
    """trusted and blend given the nominal gain alpha: where the correction's slope in v
    keeps the floor, the correction is the one without a floor, bit for bit; where it does
    not, only its gain in v is raised (its value at v = 0 is kept), to keep exactly the
    floor, and the command is counted (``floored``)."""
    correction, theta, _, _, coverage = _covered_correction()
    theta = np.array([1.0, 2.0, -3.0, -4.0])  # Delta u = 1 + 2 x - (3 + 4 x) v
    delta = lambda x, v: correction.correction(theta, x, v)  # noqa: E731
    floored = TrustedCorrection(delta, coverage, authority_floor=0.25)
    plain = TrustedCorrection(delta, coverage)
    x, v, u_m = np.array([0.2]), np.array([0.5]), np.array([0.1])
    np.testing.assert_allclose(floored.slope(x, 1), [[-3.8]])
    law = delta(x[None], v[None])[0]
    expected, weight = plain.trusted(x, v)
    assert weight == 1.0
    heavy = np.array([[38.0]])  # 38 - 3.8 keeps 0.9 of the nominal gain
    np.testing.assert_array_equal(floored.trusted(x, v, heavy)[0], expected)
    u, used, _ = floored.blend(x, v, u_m + law, law, heavy)
    np.testing.assert_array_equal(used, expected)
    np.testing.assert_array_equal(u, plain.blend(x, v, u_m + law, law)[0])
    assert floored.floored == 0
    light = np.array([[2.0]])  # 2 - 3.8 < 0: the law would push against v
    kept = 1.0 + 2.0 * 0.2 + (0.25 * 2.0 - 2.0) * 0.5  # the gain 2 + slope raised to 0.5
    got, got_weight = floored.trusted(x, v, light)
    assert got_weight == 1.0
    np.testing.assert_allclose(got, [kept], atol=1e-12)
    u, used, _ = floored.blend(x, v, u_m + law, law, light)
    np.testing.assert_allclose(used, [kept], atol=1e-12)
    np.testing.assert_allclose(u, u_m + kept, atol=1e-12)
    assert floored.floored == 2  # one trusted and one blend, with the light gain
    # Outside the box, the nearest state's correction, floored the same way.
    boxed = TrustedCorrection(delta, coverage, box=(np.array([-1.0]), np.array([1.0])),
                              authority_floor=0.25)  # fmt: skip
    far, near = (
        boxed.trusted(np.array([3.0]), v, light)[0],
        boxed.trusted(np.array([1.0]), v, light)[0],
    )
    np.testing.assert_array_equal(far, near)
    assert boxed.floored == 2
