"""Exact-value checks of the reference chains and their exact discretisation."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy.linalg import block_diag, expm

from fbl_drake.linearization import ReferenceModel, brunovsky_matrices, discretize_exactly

DT = 0.05


@pytest.fixture(scope="module")
def double_integrators() -> ReferenceModel:
    return ReferenceModel((2, 2), DT)


def test_double_integrator_pair_is_exact(double_integrators):
    ref = double_integrators
    a1 = np.array([[1.0, DT], [0.0, 1.0]])
    b1 = np.array([[DT**2 / 2], [DT]])
    np.testing.assert_allclose(ref.Abar, block_diag(a1, a1), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(ref.Bbar, block_diag(b1, b1), rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(ref.A, block_diag([[0.0, 1.0], [0.0, 0.0]], [[0, 1], [0, 0]]))
    np.testing.assert_array_equal(ref.B, block_diag([[0.0], [1.0]], [[0.0], [1.0]]))
    assert (ref.num_xi, ref.num_inputs, ref.dt, ref.relative_degree) == (4, 2, DT, (2, 2))


def test_triple_integrator_is_exact():
    dt = 0.2
    ref = ReferenceModel((3,), dt)
    abar = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    bbar = np.array([[dt**3 / 6], [dt**2 / 2], [dt]])
    np.testing.assert_allclose(ref.Abar, abar, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(ref.Bbar, bbar, rtol=1e-13, atol=1e-15)


def test_mixed_relative_degree_shapes():
    ref = ReferenceModel((4, 4, 4, 2), 0.1)
    assert ref.A.shape == ref.Abar.shape == (14, 14)
    assert ref.B.shape == ref.Bbar.shape == (14, 4)
    assert ref.Bbar_pinv.shape == (4, 14)
    # Each input drives only the last state of its own chain.
    ends = [3, 7, 11, 13]
    np.testing.assert_array_equal(ref.B[ends], np.eye(4))
    np.testing.assert_array_equal(np.delete(ref.B, ends, axis=0), 0.0)


@pytest.mark.parametrize("gamma", [(2, 2), (3,), (4, 4, 4, 2), (1, 3)])
def test_abar_is_the_matrix_exponential(gamma):
    ref = ReferenceModel(gamma, DT)
    np.testing.assert_allclose(ref.Abar, expm(ref.A * DT), rtol=1e-13, atol=1e-15)


def test_bbar_is_the_integral_of_the_exponential():
    """Bbar = int_0^dt e^{A s} B ds, here by a fine Simpson rule."""
    ref = ReferenceModel((3, 1), DT)
    s = np.linspace(0.0, DT, 201)
    integrand = np.stack([expm(ref.A * si) @ ref.B for si in s])
    h = s[1] - s[0]
    weights = np.ones(s.size)
    weights[1:-1:2], weights[2:-1:2] = 4.0, 2.0
    simpson = h / 3 * np.tensordot(weights, integrand, axes=1)
    np.testing.assert_allclose(ref.Bbar, simpson, rtol=1e-10, atol=1e-14)


def test_matrices_are_read_only(double_integrators):
    with pytest.raises(ValueError):
        double_integrators.Abar[0, 0] = 2.0


def test_loss_on_hand_numbers(double_integrators):
    ref = double_integrators
    xi = np.array([1.0, 2.0, -1.0, 0.5])
    v = np.array([4.0, -2.0])
    xi_next = np.array([1.2, 2.1, -0.9, 0.4])
    # Abar xi = (1 + 0.05 * 2, 2, -1 + 0.05 * 0.5, 0.5); Bbar v = (0.005, 0.2, -0.0025, -0.1).
    predicted = np.array([1.1 + 0.005, 2.2, -0.975 - 0.0025, 0.4])
    expected = np.sum((predicted - xi_next) ** 2)
    np.testing.assert_allclose(ref.loss(xi, xi_next, v), expected, rtol=1e-12)
    np.testing.assert_allclose(expected, 0.095**2 + 0.1**2 + 0.0775**2, rtol=1e-12)


def test_loss_is_zero_on_the_reference_and_vectorised(double_integrators):
    ref = double_integrators
    rng = np.random.default_rng(7)
    xi = rng.normal(size=(3, 5, 4))
    v = rng.normal(size=(3, 5, 2))
    xi_next = xi @ ref.Abar.T + v @ ref.Bbar.T
    losses = ref.loss(xi, xi_next, v)
    assert losses.shape == (3, 5)
    np.testing.assert_allclose(losses, 0.0, atol=1e-28)
    shifted = ref.loss(xi, xi_next + np.array([0.0, 0.3, 0.0, -0.4]), v)
    np.testing.assert_allclose(shifted, 0.25, rtol=1e-12)


def test_achieved_input_recovers_v(double_integrators):
    ref = double_integrators
    rng = np.random.default_rng(11)
    xi = rng.normal(size=(10, 4))
    v = rng.uniform(-1.0, 1.0, size=(10, 2))
    xi_next = xi @ ref.Abar.T + v @ ref.Bbar.T
    np.testing.assert_allclose(ref.achieved_input(xi, xi_next), v, rtol=1e-10, atol=1e-12)


def test_achieved_input_on_hand_numbers(double_integrators):
    """Least squares over one chain: a = (dt²/2 r_1 + dt r_2) / (dt⁴/4 + dt²)."""
    ref = double_integrators
    xi = np.zeros(4)
    xi_next = np.array([0.01, 0.1, 0.0, 0.0])
    b = np.array([DT**2 / 2, DT])
    expected = (b @ xi_next[:2]) / (b @ b)
    np.testing.assert_allclose(ref.achieved_input(xi, xi_next), [expected, 0.0], rtol=1e-12)


@pytest.mark.parametrize("gamma", [(), (0,), (2, -1), (2.5,)])
def test_invalid_relative_degree(gamma):
    with pytest.raises(ValueError, match=r"relative degree .*" + re.escape(str(tuple(gamma)))):
        ReferenceModel(gamma, DT)
    with pytest.raises(ValueError, match="relative degree"):
        brunovsky_matrices(gamma)


@pytest.mark.parametrize("dt", [0, -0.1, math.nan, math.inf])
def test_invalid_sample_period(dt):
    with pytest.raises(ValueError, match=re.escape(f"dt must be a finite number > 0, got {dt!r}")):
        ReferenceModel((2, 2), dt)
    a, b = brunovsky_matrices((2,))
    with pytest.raises(ValueError, match="dt"):
        discretize_exactly(a, b, dt)


def test_repr(double_integrators):
    assert repr(double_integrators) == "ReferenceModel(relative_degree=(2, 2), dt=0.05)"


def test_loss_of_one_step_equals_the_batched_loss(double_integrators):
    ref = double_integrators
    rng = np.random.default_rng(8)
    xi, xi_next = rng.normal(size=(2, 6, 4))
    v = rng.normal(size=(6, 2))
    batched = ref.loss(xi, xi_next, v)
    for k in range(6):
        one = ref.loss(xi[k], xi_next[k], v[k])
        assert np.ndim(one) == 0
        np.testing.assert_allclose(one, batched[k], rtol=1e-13)
