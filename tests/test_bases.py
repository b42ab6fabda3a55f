"""Feature maps, bases and the linear correction, checked against hand computations."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.spatial.distance import pdist

from fbl_drake.bases import AngleFeatures, GaussianRbfBasis, LinearCorrection, PolynomialBasis
from fbl_drake.plants import DoublePendulumFactory


@pytest.fixture(scope="module")
def state_samples() -> np.ndarray:
    return DoublePendulumFactory().default_state_box().sample(np.random.default_rng(0), 2000)


@pytest.fixture(scope="module")
def features(state_samples) -> AngleFeatures:
    return AngleFeatures(4, (0, 1), state_samples)


@pytest.fixture(scope="module")
def rbf(features, state_samples) -> GaussianRbfBasis:
    return GaussianRbfBasis.from_samples(features(state_samples), 12, 1.0, np.random.default_rng(1))


@pytest.fixture(scope="module")
def correction(features, rbf) -> LinearCorrection:
    return LinearCorrection(features, rbf, 2)


# --- AngleFeatures -------------------------------------------------------------------------


def test_angle_features_unscaled_are_sin_cos_then_other_states():
    features = AngleFeatures(4, (0, 1))
    x = np.array([0.3, -1.2, 0.7, -0.4])
    expected = [math.sin(0.3), math.sin(-1.2), math.cos(0.3), math.cos(-1.2), 0.7, -0.4]
    assert features.num_features == 6
    np.testing.assert_allclose(features(x), expected, rtol=1e-15)


def test_angle_features_are_periodic_in_angles():
    features = AngleFeatures(3, (1,))
    x = np.array([0.5, 0.2, -0.3])
    np.testing.assert_allclose(features(x + [0.0, 2 * math.pi, 0.0]), features(x), atol=1e-14)


def test_angle_features_standardise_their_own_samples(features, state_samples):
    z = features(state_samples)
    assert z.shape == (2000, 6)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z.std(axis=0), 1.0, rtol=1e-12)


def test_angle_features_standardisation_is_affine(features):
    x = np.array([0.3, -1.2, 0.7, -0.4])
    raw = AngleFeatures(4, (0, 1))(x)
    np.testing.assert_allclose(features(x), (raw - features.mean) / features.scale, rtol=1e-14)


def test_angle_features_constant_feature_keeps_unit_scale():
    samples = np.column_stack([np.zeros(50), np.linspace(-1.0, 1.0, 50)])
    features = AngleFeatures(2, (0,), samples)  # sin 0 and cos 0 are constant
    np.testing.assert_array_equal(features.scale[:2], [1.0, 1.0])
    assert np.all(np.isfinite(features(samples)))


@pytest.mark.parametrize("shape", [(3,), (5,), (7, 3)])
def test_angle_features_reject_wrong_state_length(features, shape):
    with pytest.raises(ValueError, match="length 4"):
        features(np.zeros(shape))


@pytest.mark.parametrize("angles", [(4,), (-1,), (0, 0)])
def test_angle_features_reject_bad_angle_indices(angles):
    with pytest.raises(ValueError, match="angle_indices"):
        AngleFeatures(4, angles)


# --- GaussianRbfBasis ----------------------------------------------------------------------


def test_rbf_is_one_at_its_centres():
    centres = np.array([[0.0, 0.0], [1.0, -2.0], [3.0, 0.5]])
    basis = GaussianRbfBasis(centres, 0.7)
    values = basis(centres)
    assert values.shape == (3, 3)
    np.testing.assert_allclose(np.diag(values), 1.0, rtol=1e-14)


def test_rbf_value_at_a_hand_point():
    centres = np.array([[0.0, 0.0], [1.0, -2.0]])
    width = 0.8
    basis = GaussianRbfBasis(centres, width)
    z = np.array([0.5, 1.0])
    # d² to the centres: 0.25 + 1 = 1.25 and 0.25 + 9 = 9.25.
    expected = np.exp(-np.array([1.25, 9.25]) / (2 * width**2))
    np.testing.assert_allclose(basis(z), expected, rtol=1e-13)
    assert (basis.num_functions, basis.num_features) == (2, 2)


def test_rbf_from_samples_is_seeded(features, state_samples, rbf):
    z = features(state_samples)
    again = GaussianRbfBasis.from_samples(z, 12, 1.0, np.random.default_rng(1))
    np.testing.assert_array_equal(again.centres, rbf.centres)
    assert again.width == rbf.width
    other = GaussianRbfBasis.from_samples(z, 12, 1.0, np.random.default_rng(2))
    assert not np.array_equal(other.centres, rbf.centres)


def test_rbf_from_samples_centres_are_distinct_samples(features, state_samples, rbf):
    z = features(state_samples)
    assert rbf.centres.shape == (12, 6)
    assert len({tuple(c) for c in rbf.centres}) == 12
    for centre in rbf.centres:
        assert np.any(np.all(z == centre, axis=1))


def test_rbf_width_is_scale_times_median_centre_distance(features, state_samples):
    z = features(state_samples)
    basis = GaussianRbfBasis.from_samples(z, 20, 0.5, np.random.default_rng(5))
    median = np.median(pdist(basis.centres))
    np.testing.assert_allclose(basis.width, 0.5 * median, rtol=1e-14)


@pytest.mark.parametrize("width", [0.0, -1.0, math.nan, math.inf])
def test_rbf_rejects_bad_width(width):
    with pytest.raises(ValueError, match="width"):
        GaussianRbfBasis(np.zeros((2, 2)), width)


@pytest.mark.parametrize("centres", [np.zeros(3), np.zeros((0, 2))])
def test_rbf_rejects_bad_centres(centres):
    with pytest.raises(ValueError, match="centres"):
        GaussianRbfBasis(centres, 1.0)


@pytest.mark.parametrize("num_functions", [0, 1, 11])
def test_rbf_from_samples_rejects_bad_num_functions(num_functions):
    samples = np.random.default_rng(0).normal(size=(10, 2))
    with pytest.raises(ValueError, match="num_functions"):
        GaussianRbfBasis.from_samples(samples, num_functions, 1.0, np.random.default_rng(0))


@pytest.mark.parametrize("width_scale", [0.0, -1.0, math.nan])
def test_rbf_from_samples_rejects_bad_width_scale(width_scale):
    samples = np.random.default_rng(0).normal(size=(10, 2))
    with pytest.raises(ValueError, match="width_scale"):
        GaussianRbfBasis.from_samples(samples, 3, width_scale, np.random.default_rng(0))


def test_rbf_rejects_wrong_feature_count(rbf):
    with pytest.raises(ValueError, match="6 features"):
        rbf(np.zeros(5))


# --- PolynomialBasis -----------------------------------------------------------------------


def test_polynomial_two_features_degree_two_is_the_six_monomials():
    basis = PolynomialBasis(2, 2)
    assert basis.num_functions == 6
    z1, z2 = 1.5, -0.7
    values = basis(np.array([z1, z2]))
    expected = [1.0, z1, z2, z1**2, z1 * z2, z2**2]
    np.testing.assert_allclose(np.sort(values), np.sort(expected), rtol=1e-14)
    assert values[0] == 1.0  # the constant first
    assert {tuple(e) for e in basis.exponents} == {(0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2)}


def test_polynomial_order_is_fixed_and_batched():
    basis = PolynomialBasis(2, 2)
    z = np.random.default_rng(4).normal(size=(8, 2))
    values = basis(z)
    assert values.shape == (8, 6)
    manual = np.prod(z[:, None, :] ** basis.exponents[None], axis=-1)
    np.testing.assert_allclose(values, manual, rtol=1e-14)
    np.testing.assert_array_equal(PolynomialBasis(2, 2).exponents, basis.exponents)


@pytest.mark.parametrize(
    ("d", "degree", "caps"), [(1, 0, None), (11, 3, None), (21, 2, None), (4, 3, (3, 1, 3, 1))]
)
def test_polynomial_one_point_path_is_the_batched_one_bit_for_bit(d, degree, caps):
    basis = PolynomialBasis(d, degree, caps)
    z = 3.0 * np.random.default_rng(5).normal(size=(20, d))
    batched = basis(z)
    for k in range(len(z)):
        np.testing.assert_array_equal(basis(z[k]), batched[k])


@pytest.mark.parametrize(("d", "degree"), [(1, 0), (3, 1), (3, 3), (6, 2)])
def test_polynomial_counts(d, degree):
    assert PolynomialBasis(d, degree).num_functions == math.comb(d + degree, degree)


@pytest.mark.parametrize(("d", "degree"), [(1, 3), (4, 4), (6, 3)])
def test_polynomial_order_is_that_of_the_filtered_product(d, degree):
    """The monomials' order (theta's layout, so saved runs) is degree by degree, each in
    ascending lexicographic order: what filtering ``itertools.product`` gives."""
    expected = [
        alpha
        for total in range(degree + 1)
        for alpha in itertools.product(range(total + 1), repeat=d)
        if sum(alpha) == total
    ]
    np.testing.assert_array_equal(PolynomialBasis(d, degree).exponents, np.array(expected))


def test_polynomial_of_many_features_is_built_without_visiting_every_tuple():
    # The arm's 21 features at degree 2: 253 monomials, where (degree + 1)^21 = 1e10 tuples
    # took the old enumeration (filtering itertools.product) hours.
    basis = PolynomialBasis(21, 2)
    assert basis.num_functions == math.comb(23, 2)
    assert (
        np.all(basis.exponents.sum(axis=1) <= 2) and len({tuple(e) for e in basis.exponents}) == 253
    )


@pytest.mark.parametrize("degree", [-1, 1.5, "2"])
def test_polynomial_rejects_bad_degree(degree):
    with pytest.raises(ValueError, match="degree"):
        PolynomialBasis(2, degree)


def test_polynomial_rejects_bad_num_features():
    with pytest.raises(ValueError, match="num_features"):
        PolynomialBasis(0, 2)


# --- LinearCorrection ----------------------------------------------------------------------


def test_linear_correction_sizes(correction):
    k, q = 12, 2
    assert correction.num_parameters == q * k * (1 + q) == 72
    assert correction.num_design == k * (1 + q)
    assert (correction.num_states, correction.num_inputs) == (4, 2)
    assert correction.is_linear
    np.testing.assert_array_equal(correction.initial_parameters(), np.zeros(72))


def test_linear_correction_equals_beta_plus_alpha_v_by_hand(correction, features, rbf):
    rng = np.random.default_rng(21)
    theta = rng.normal(size=correction.num_parameters)
    x = np.array([0.4, -2.0, 0.3, -0.1])
    v = np.array([0.6, -0.8])
    phi = rbf(features(x))
    k = rbf.num_functions
    weights = theta.reshape(2, 3 * k)  # output by output: (beta, alpha_col1, alpha_col2)
    beta = np.array([weights[i, :k] @ phi for i in range(2)])
    alpha = np.array(
        [[weights[i, (j + 1) * k : (j + 2) * k] @ phi for j in range(2)] for i in range(2)]
    )
    np.testing.assert_allclose(correction.correction(theta, x, v), beta + alpha @ v, rtol=1e-12)


def test_linear_correction_is_linear_in_theta(correction):
    rng = np.random.default_rng(22)
    t1, t2 = rng.normal(size=(2, correction.num_parameters))
    x = rng.uniform(-1.0, 1.0, size=(5, 4))
    v = rng.uniform(-1.0, 1.0, size=(5, 2))
    a, b = 1.7, -0.3
    combined = correction.correction(a * t1 + b * t2, x, v)
    separate = a * correction.correction(t1, x, v) + b * correction.correction(t2, x, v)
    assert combined.shape == (5, 2)
    np.testing.assert_allclose(combined, separate, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(correction.correction(np.zeros(72), x, v), 0.0)


def test_correction_torch_matches_numpy_and_its_jacobian_is_the_design(correction):
    rng = np.random.default_rng(23)
    theta_np = rng.normal(size=correction.num_parameters)
    x = np.array([1.0, 0.2, -0.3, 0.4])
    v = np.array([-0.5, 0.9])
    theta = torch.tensor(theta_np, dtype=torch.float64, requires_grad=True)
    xt, vt = torch.tensor(x), torch.tensor(v)
    out = correction.correction_torch(theta, xt, vt)
    np.testing.assert_allclose(
        out.detach().numpy(), correction.correction(theta_np, x, v), rtol=1e-12
    )
    jacobian = torch.autograd.functional.jacobian(
        lambda t: correction.correction_torch(t, xt, vt), theta
    ).numpy()
    psi = correction.design(x, v)
    expected = np.zeros((2, correction.num_parameters))
    expected[0, : psi.size], expected[1, psi.size :] = psi, psi
    np.testing.assert_allclose(jacobian, expected, rtol=1e-14)
    # A scalar loss backpropagates to theta as psi-weighted residuals.
    out.sum().backward()
    np.testing.assert_allclose(theta.grad.numpy(), np.concatenate([psi, psi]), rtol=1e-14)


@pytest.mark.parametrize("v", [np.zeros(1), np.zeros(3), np.zeros((4, 3))])
def test_linear_correction_rejects_wrong_v_length(correction, v):
    with pytest.raises(ValueError, match="v must have 2 entries"):
        correction.correction(np.zeros(72), np.zeros(4), v)


def test_linear_correction_rejects_mismatched_basis(features):
    with pytest.raises(ValueError, match="features"):
        LinearCorrection(features, PolynomialBasis(5, 1), 2)
    with pytest.raises(ValueError, match="num_inputs"):
        LinearCorrection(features, PolynomialBasis(6, 1), 0)


def test_check_parameters(correction):
    with pytest.raises(ValueError, match=r"theta of shape \(72,\)"):
        correction.check_parameters(np.zeros(71))
    with pytest.raises(ValueError, match="non-finite"):
        correction.check_parameters(np.full(72, np.nan))


def test_one_state_fast_paths_equal_the_batched_forms(features, rbf, state_samples):
    # The per-control-step paths (one x, one v) of the features, the RBFs and the linear
    # correction compute the batched forms' values, for RBFs and polynomials alike.
    rng = np.random.default_rng(24)
    x = state_samples[:7]
    v = rng.uniform(-1.0, 1.0, (7, 2))
    z = features(x)
    for k in range(7):
        np.testing.assert_allclose(features(x[k]), z[k], rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(rbf(z[k]), rbf(z)[k], rtol=1e-13, atol=1e-300)
    for basis in (rbf, PolynomialBasis(6, 2)):
        linear = LinearCorrection(features, basis, 2)
        theta = rng.normal(size=linear.num_parameters)
        batched = linear.correction(theta, x, v)
        by_design = linear.design(x, v) @ theta.reshape(2, -1).T
        for k in range(7):
            one = linear.correction(theta, x[k], v[k])
            assert one.shape == (2,)
            np.testing.assert_allclose(one, batched[k], rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(one, by_design[k], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "angles, used", [((0, 1), None), ((2, 0), None), ((1,), (1, 3, 4)), ((3,), (0, 3, 5))]
)
def test_one_state_features_equal_the_batched_form_for_any_index_sets(angles, used):
    # Contiguous index sets are read as slices on the one-state path, others as index
    # arrays; both give the batched form's values exactly.
    rng = np.random.default_rng(26)
    samples = rng.normal(size=(50, 6))
    features = AngleFeatures(6, angles, samples, feature_indices=used)
    x = rng.normal(size=(9, 6))
    batched = features(x)
    for k in range(9):
        np.testing.assert_array_equal(features(x[k]), batched[k])


def test_polynomial_caps_keep_the_order_and_bound_each_power():
    full, capped = PolynomialBasis(3, 3), PolynomialBasis(3, 3, (3, 1, 3))
    kept = [tuple(a) for a in full.exponents if a[1] <= 1]
    assert [tuple(a) for a in capped.exponents] == kept
    assert capped.num_functions == 20 - 4 and capped.max_exponents == (3, 1, 3)
    z = np.random.default_rng(25).normal(size=(5, 3))
    columns = [k for k, a in enumerate(full.exponents) if a[1] <= 1]
    np.testing.assert_allclose(capped(z), full(z)[:, columns], rtol=1e-14)


@pytest.mark.parametrize("caps", [(1, 1), (1, -1, 2), (1, 1.5, 2), (True, 1, 1)])
def test_polynomial_rejects_bad_caps(caps):
    with pytest.raises(ValueError, match="max_exponents must be 3 integers >= 0"):
        PolynomialBasis(3, 2, caps)
