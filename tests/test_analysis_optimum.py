"""The continuous problem P and its optimum: closed forms on a scalar plant, agreement with a
generic optimiser, the double pendulum's exact correction, and clear errors."""

import numpy as np
import pytest
import scipy.optimize

from fbl_drake.analysis import (
    PlantSamples,
    compare_with_optimum,
    continuous_loss,
    loss_quadratic,
    plant_samples,
    problem_optimum,
    sample_plant,
    weighted_excitation_report,
    weighted_gram,
)
from fbl_drake.analysis.theorem_one import EXACT_MONOMIALS, ideal_input_error, unscaled_correction
from fbl_drake.bases import AngleFeatures, LinearCorrection, PolynomialBasis
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.rollout_requests import RolloutRequests

GAIN, NOMINAL_GAIN = 2.0, 0.5  # the plant x'' = a u and its model x'' = a_m u


def scalar_plant_samples() -> PlantSamples:
    """x'' = a u sampled on a tensor grid of 2-point Gauss-Legendre nodes in x and v: the
    grid's means equal the uniform distribution's for polynomials up to degree 3."""
    node = 1 / np.sqrt(3)
    X, V = np.meshgrid([-node, node], [-node, node], indexing="ij")
    x, v = X.reshape(-1, 1), V.reshape(-1, 1)
    N = len(x)
    return PlantSamples(
        x=x,
        v=v,
        a_p=np.full((N, 1, 1), GAIN),
        b_p=np.zeros((N, 1)),
        u_nominal=v / NOMINAL_GAIN,  # the model's linearizing law
    )


@pytest.fixture
def affine_correction() -> LinearCorrection:
    # phi = (1, x) on the unscaled state; psi = (1, x, v, x v).
    return LinearCorrection(AngleFeatures(1), PolynomialBasis(1, 1), num_inputs=1)


def test_scalar_plant_w_f_d_in_closed_form(affine_correction):
    # W = a² E[psi psi^T] = a² diag(1, 1/3, 1/3, 1/9) for x, v ~ U(-1, 1); the exact
    # correction is Delta* = (1/a - 1/a_m) v, so F = a² E[psi Delta*] and d = a² E[Delta*²].
    samples = scalar_plant_samples()
    quadratic = loss_quadratic(affine_correction, samples)
    np.testing.assert_allclose(quadratic.W, GAIN**2 * np.diag([1, 1 / 3, 1 / 3, 1 / 9]), atol=1e-15)
    c = 1 / GAIN - 1 / NOMINAL_GAIN
    np.testing.assert_allclose(quadratic.F, GAIN**2 * np.array([0, 0, c / 3, 0]), atol=1e-15)
    assert quadratic.d == pytest.approx(GAIN**2 * c**2 / 3, rel=1e-14)
    np.testing.assert_allclose(weighted_gram(affine_correction, samples), quadratic.W)
    report = weighted_excitation_report(affine_correction, samples)
    assert report.rank == 4 and report.condition_number == pytest.approx(9.0, rel=1e-13)


def test_scalar_plant_optimum_is_the_exact_correction(affine_correction):
    samples = scalar_plant_samples()
    optimum = problem_optimum(affine_correction, samples)
    np.testing.assert_allclose(optimum.theta, [0, 0, 1 / GAIN - 1 / NOMINAL_GAIN, 0], atol=1e-14)
    assert optimum.loss < 1e-28
    assert optimum.nominal_loss == pytest.approx(GAIN**2 * (1 / GAIN - 1 / NOMINAL_GAIN) ** 2 / 3)
    assert optimum.max_correction_error < 1e-14
    # L at theta* + e_1 is W_11 = a² above the minimum: the loss is the quadratic form.
    theta = optimum.theta + np.array([1.0, 0, 0, 0])
    assert continuous_loss(affine_correction, theta, samples) == pytest.approx(GAIN**2)


@pytest.fixture(scope="module")
def pendulum():
    """The double pendulum with a small polynomial basis (degree 1: 7 functions, 42 theta)."""
    config = load_config(overrides=["basis=polynomial", "basis.degree=1"])
    problem = build_problem(config)
    rng = np.random.default_rng(11)
    return config, problem, sample_plant(problem, rng, 600), sample_plant(problem, rng, 300)


def test_plant_samples_are_consistent_with_the_controllers(pendulum):
    _, problem, samples, _ = pendulum
    ideal, nominal = problem.make_controller("ideal"), problem.make_controller("nominal")
    x, v = samples.x[:20], samples.v[:20]
    u_ideal = np.array([ideal.CalcControl(a, b) for a, b in zip(x, v, strict=True)])
    u_nominal = np.array([nominal.CalcControl(a, b) for a, b in zip(x, v, strict=True)])
    # The true plant under the ideal controller gives y'' = v: A_p u_ideal + b_p = v.
    first = samples.subset(slice(0, 20))
    achieved = np.einsum("nij,nj->ni", first.a_p, u_ideal) + first.b_p
    np.testing.assert_allclose(achieved, v, atol=1e-10)
    np.testing.assert_allclose(first.u_nominal, u_nominal, atol=1e-10)
    np.testing.assert_allclose(first.target_correction, u_ideal - u_nominal, atol=1e-9)


def test_closed_form_optimum_equals_a_generic_optimiser(pendulum):
    _, problem, samples, _ = pendulum
    parameterization = problem.parameterization
    optimum = problem_optimum(parameterization, samples)
    quadratic = loss_quadratic(parameterization, samples)
    found = scipy.optimize.minimize(
        lambda t: continuous_loss(parameterization, t, samples),
        parameterization.initial_parameters(),
        jac=lambda t: 2 * (quadratic.W @ t - quadratic.F),
        method="BFGS",
        options={"gtol": 1e-12, "maxiter": 5000},
    )
    assert found.fun == pytest.approx(optimum.loss, rel=1e-8)
    assert optimum.loss <= found.fun * (1 + 1e-12)
    np.testing.assert_allclose(found.x, optimum.theta, rtol=1e-4, atol=1e-6)


def test_exact_basis_reproduces_the_ideal_controller_to_round_off(pendulum):
    # Theorem 1 (a): the span of EXACT_MONOMIALS holds u_p - u_m of the double pendulum.
    _, problem, samples, heldout = pendulum
    correction = unscaled_correction(EXACT_MONOMIALS)
    optimum = problem_optimum(correction, samples, heldout)
    assert optimum.rank == optimum.dimension == 2 * 8 * 3  # independent: theta* unique
    assert ideal_input_error(correction, optimum.theta, heldout) < 1e-8
    assert optimum.normalised_loss < 1e-20
    # The paper's kind of basis does not hold it: a positive floor (degree-1 polynomial).
    floor = problem_optimum(problem.parameterization, samples, heldout)
    assert 1e-3 < floor.normalised_loss < 1


def test_comparison_puts_learners_beside_the_optimum(pendulum):
    config, problem, samples, heldout = pendulum
    optimum = problem_optimum(problem.parameterization, samples, heldout)
    requests = RolloutRequests.sample(
        np.random.default_rng(0), problem.state_box, 30, 1, problem.num_inputs
    )
    zero = problem.parameterization.initial_parameters()
    comparison = compare_with_optimum(problem, optimum, heldout, requests, {"zero": zero})
    # A zero correction is the nominal controller, on P and on l-bar.
    assert comparison.discrete["zero"] == pytest.approx(comparison.discrete["nominal"])
    assert comparison.continuous["zero"] == comparison.continuous["nominal"]
    assert comparison.continuous["optimum"] == pytest.approx(optimum.heldout_loss)
    assert comparison.normalised("optimum") < 1 and comparison.gap("zero") > 1
    assert comparison.discrete["ideal"] < comparison.discrete["nominal"]
    figures = comparison.figures()
    assert figures["zero_gap_to_optimum"] == pytest.approx(comparison.gap("zero"))
    assert comparison.to_dict() == {"figures": figures}
    assert "optimum of P" in comparison.describe()
    with pytest.raises(ValueError, match="reserved"):
        compare_with_optimum(problem, optimum, heldout, requests, {"ideal": zero})


def test_bad_input_gets_a_clear_error(pendulum, affine_correction):
    _, problem, samples, _ = pendulum
    with pytest.raises(ValueError, match="ridges"):
        problem_optimum(problem.parameterization, samples, ridges=(-1.0,))
    with pytest.raises(ValueError, match="inputs"):
        problem_optimum(affine_correction, samples)  # one input, the samples have two
    with pytest.raises(ValueError, match="equally many"):
        plant_samples(problem, np.zeros((3, 4)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        plant_samples(problem, np.full((1, 4), np.nan), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="unknown model"):
        plant_samples(problem, np.zeros((1, 4)), np.zeros((1, 2)), model="true")
    with pytest.raises(ValueError, match="a_p has shape"):
        PlantSamples(np.zeros((2, 1)), np.zeros((2, 1)), np.zeros((2, 2)), np.zeros((2, 1)),
                     np.zeros((2, 1)))  # fmt: skip
    with pytest.raises(ValueError, match="theta"):
        continuous_loss(problem.parameterization, np.zeros(3), samples)
