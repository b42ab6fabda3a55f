"""RunningGram against closed forms and brute-force numpy: G, the log-det gains (the
determinant lemma), the E-optimal estimate, leverage, and rank and lambda_min against
excitation_report on the same data."""

import math

import numpy as np
import pytest

from fbl_drake.analysis import RunningGram, excitation_report
from fbl_drake.bases import AngleFeatures, LinearCorrection, PolynomialBasis


@pytest.fixture
def tiny() -> LinearCorrection:
    # One basis function (the constant) and q = 2: psi(x, v) = (1, v_1, v_2), p = 3.
    return LinearCorrection(AngleFeatures(1), PolynomialBasis(1, 0), num_inputs=2)


@pytest.fixture
def quadratic() -> LinearCorrection:
    # Two states, polynomials of degree 2 (6 functions), q = 2: p = 18.
    return LinearCorrection(AngleFeatures(2), PolynomialBasis(2, 2), num_inputs=2)


def random_points(rng, num, num_states=1):
    return rng.uniform(-1, 1, (num, num_states)), rng.uniform(-1, 1, (num, 2))


def direct_d_gain(running, candidate) -> float:
    """log det(G_eps + C^T C) - log det(G_eps) by slogdet, G_eps the running Gram matrix
    plus its eps I."""
    g_eps = running.gram + running.eps * np.eye(running.gram.shape[0])
    return np.linalg.slogdet(g_eps + candidate.T @ candidate)[1] - np.linalg.slogdet(g_eps)[1]


def test_gram_of_hand_points_is_the_sum_of_outer_products(tiny):
    x = np.zeros((3, 1))
    v = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, -1.0]])
    running = RunningGram(tiny)
    running.add(x[:2], v[:2])
    running.add(x[2:], v[2:])
    # psi = (1, 1, 0), (1, 0, 2), (1, 1, -1): G by hand.
    expected = np.array([[3.0, 2.0, 1.0], [2.0, 2.0, -1.0], [1.0, -1.0, 5.0]])
    np.testing.assert_array_equal(running.gram, expected)
    assert running.num_samples == 3
    assert running.eps == pytest.approx(1e-8 * 10.0 / 3.0)


def test_d_gain_is_the_log_det_ratio_by_hand_and_by_slogdet(tiny):
    # A diagonal G (given whole: rows of this basis all have psi_0 = 1).
    running = RunningGram.from_gram(tiny, np.diag([2.0, 1.0, 4.0]), 7, ridge=1e-12)
    row = np.array([[1.0, 1.0, 2.0]])
    # One row: det lemma with G diagonal: 1 + sum psi_i^2 / g_i = 1 + 1/2 + 1 + 1.
    assert running.d_gain(row) == pytest.approx(math.log(3.5), rel=1e-10)
    rng = np.random.default_rng(0)
    x, v = random_points(rng, 50)
    running = RunningGram(tiny, ridge=1e-6)
    running.add(x, v)
    candidate = tiny.design(*random_points(rng, 4))
    assert running.d_gain(candidate) == pytest.approx(direct_d_gain(running, candidate), rel=1e-12)


def test_determinant_lemma_holds_on_a_larger_basis_and_rank_deficient_g(quadratic):
    rng = np.random.default_rng(1)
    running = RunningGram(quadratic, ridge=1e-6)
    running.add(*random_points(rng, 10, 2))  # 10 rows for p = 18: rank 10
    assert running.report().rank == 10
    candidate = quadratic.design(*random_points(rng, 5, 2))
    assert running.d_gain(candidate) == pytest.approx(direct_d_gain(running, candidate), rel=1e-9)


def test_leverage_matches_a_direct_solve(quadratic):
    rng = np.random.default_rng(2)
    running = RunningGram(quadratic, ridge=1e-4)
    running.add(*random_points(rng, 200, 2))
    x, v = random_points(rng, 30, 2)
    x[0] *= 5.0  # far outside the data: a large leverage
    psi = quadratic.design(x, v)
    g_eps = running.gram + running.eps * np.eye(18)
    direct = np.einsum("ij,ji->i", psi, np.linalg.solve(g_eps, psi.T))
    h = running.leverage(x, v)
    np.testing.assert_allclose(h, direct, rtol=1e-10)
    assert h[0] > 50 * np.median(h)


def test_leverages_of_the_rows_themselves_sum_to_the_effective_rank(quadratic):
    rng = np.random.default_rng(3)
    x, v = random_points(rng, 400, 2)
    running = RunningGram(quadratic, ridge=1e-10)
    running.add(x, v)
    # trace(G G_eps^-1) = p when eps is negligible: the average leverage is p / N.
    assert running.leverage(x, v).sum() == pytest.approx(18.0, rel=1e-6)


def test_rank_and_lambda_min_agree_with_excitation_report(quadratic):
    rng = np.random.default_rng(4)
    x, v = random_points(rng, 500, 2)
    running = RunningGram(quadratic)
    for rows in np.array_split(np.arange(500), 7):
        running.add(x[rows], v[rows])
    report = excitation_report(quadratic, x, v)
    figures = running.report()
    assert figures.rank == report.rank == 18
    assert figures.rtol == report.rtol
    assert figures.tolerance_reason == report.tolerance_reason
    # G here is the sum: eigenvalues 500 times the report's mean ones.
    assert figures.min_eigenvalue == pytest.approx(500 * report.min_eigenvalue, rel=1e-9)
    assert figures.max_eigenvalue == pytest.approx(500 * report.max_eigenvalue, rel=1e-9)
    assert figures.condition_number == pytest.approx(report.condition_number, rel=1e-9)
    assert figures.seconds >= 0


def test_a_rank_deficient_gram_reports_lambda_min_on_its_range(tiny):
    # v_2 always 0: psi = (1, v_1, 0), rank 2 of 3.
    x = np.zeros((20, 1))
    v = np.column_stack([np.linspace(-1, 1, 20), np.zeros(20)])
    running = RunningGram(tiny)
    running.add(x, v)
    figures = running.report()
    report = excitation_report(tiny, x, v)
    assert figures.rank == report.rank == 2
    assert figures.condition_number == math.inf
    eigenvalues = np.linalg.eigvalsh(running.gram)
    assert figures.min_range_eigenvalue == pytest.approx(eigenvalues[1], rel=1e-12)
    assert figures.range_condition_number == pytest.approx(report.range_condition_number)


def test_e_score_bounds_the_new_lambda_min_and_is_exact_in_the_weak_subspace(tiny):
    rng = np.random.default_rng(5)
    running = RunningGram(tiny, e_subspace=1)
    x, v = random_points(rng, 40)
    v[:, 1] *= 0.05  # v_2 hardly excited: the weakest direction is about e_3
    running.add(x, v)
    candidate = tiny.design(*random_points(rng, 3))
    exact = np.linalg.eigvalsh(running.gram + candidate.T @ candidate)[0]
    estimate = running.e_score(candidate)
    assert estimate >= exact - 1e-12
    assert estimate >= np.linalg.eigvalsh(running.gram)[0]
    # A row along G's weakest eigenvector u: exact, as long as it stays the weakest.
    values, vectors = np.linalg.eigh(running.gram)
    small = 0.5 * math.sqrt(values[1] - values[0]) * vectors[:, :1].T
    exact = np.linalg.eigvalsh(running.gram + small.T @ small)[0]
    assert running.e_score(small) == pytest.approx(exact, rel=1e-10)
    # The whole space as the subspace: the exact new lambda_min for any candidate.
    full = RunningGram(tiny, e_subspace=3)
    full.add(x, v)
    exact = np.linalg.eigvalsh(full.gram + candidate.T @ candidate)[0]
    assert full.e_score(candidate) == pytest.approx(exact, rel=1e-10)


def test_best_candidate_prefers_the_unseen_direction(tiny):
    x = np.zeros((30, 1))
    v = np.column_stack([np.linspace(-1, 1, 30), np.zeros(30)])  # v_2 never moves
    running = RunningGram(tiny, ridge=1e-6)
    running.add(x, v)
    along_seen = (np.zeros((4, 1)), np.column_stack([np.linspace(-1, 1, 4), np.zeros(4)]))
    along_unseen = (np.zeros((4, 1)), np.column_stack([np.zeros(4), np.linspace(-1, 1, 4)]))
    for criterion in ("d", "e"):
        index, scores = running.best_candidate([along_seen, along_unseen], criterion)
        assert index == 1 and scores[1] > scores[0]
    _, d_scores = running.best_candidate([along_seen, along_unseen])
    psi = tiny.design(*along_seen)
    g_eps = running.gram + running.eps * np.eye(3)
    direct = np.linalg.slogdet(g_eps + psi.T @ psi)[1] - np.linalg.slogdet(g_eps)[1]
    assert d_scores[0] == pytest.approx(direct, rel=1e-9)


def test_factor_is_refreshed_when_g_changes(tiny):
    rng = np.random.default_rng(6)
    running = RunningGram(tiny)
    running.add(*random_points(rng, 10))
    point = random_points(rng, 1)
    before = running.leverage(*point)[0]
    assert running.leverage(*point)[0] == before  # the cached factor
    running.add(*random_points(rng, 10))
    g_eps = running.gram + running.eps * np.eye(3)
    psi = tiny.design(*point)[0]
    assert running.leverage(*point)[0] == pytest.approx(psi @ np.linalg.solve(g_eps, psi))
    assert running.leverage(*point)[0] < before


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda r: r.add_design(np.ones((2, 4))), "3 entries"),
        (lambda r: r.add_design(np.array([[1.0, np.nan, 0.0]])), "finite"),
        (lambda r: r.best_candidate([]), "no candidates"),
        (lambda r: r.best_candidate([(np.zeros((1, 1)), np.zeros((1, 2)))], "a"), "criterion"),
    ],
)
def test_bad_input_gets_a_clear_error(tiny, call, message):
    with pytest.raises(ValueError, match=message):
        call(RunningGram(tiny))


def test_the_leverage_sketch_is_unbiased_and_close_and_follows_its_seed(quadratic):
    from fbl_drake.analysis.running_gram import LeverageSketch

    rng = np.random.default_rng(0)
    running = RunningGram(quadratic)
    running.add(*random_points(rng, 200, 2))
    x, v = random_points(rng, 50, 2)
    x[25:] *= 3  # half the points far from the data: leverages over orders of magnitude
    exact = running.leverage(x, v)
    sketch = LeverageSketch(running, 512, np.random.default_rng(1))
    estimate = sketch.leverage(x, v)
    # Relative standard deviation sqrt(2 / 512) = 0.0625 per point.
    assert np.all(np.abs(estimate / exact - 1) < 0.35)
    assert abs(np.mean(estimate / exact) - 1) < 0.05
    assert np.median(exact[25:]) > 10 * np.median(exact[:25])
    again = LeverageSketch(running, 512, np.random.default_rng(1)).leverage(x, v)
    np.testing.assert_array_equal(estimate, again)
    assert (sketch.num_samples, sketch.num_design) == (200, running.num_design)
