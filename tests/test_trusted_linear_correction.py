"""TrustedLinearCorrection: one command's trusted correction from blocks of theta and of
the sketch, against the reference (the correction and the sketch's leverage of psi)."""

import math

import numpy as np
import pytest

from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.polynomial_basis import PolynomialBasis
from fbl_drake.learning.online_least_squares import coverage_of
from fbl_drake.learning.recursive_least_squares import TrustedCorrection
from fbl_drake.learning.trusted_linear_correction import TrustedLinearCorrection


@pytest.mark.parametrize("floor", [-math.inf, 0.5])
@pytest.mark.parametrize("v_radius", [None, 1.0])
@pytest.mark.parametrize("tight", [False, True])
def test_the_fast_path_is_the_reference_to_round_off_inside_and_outside_x(tight, v_radius, floor):
    """Random states, a fifth of them outside X, and virtual inputs (with ``v_radius``,
    most of them beyond V's ball), each with a nominal gain alpha: the same trusted
    correction and weight as TrustedCorrection.trusted (the leverage of psi under the same
    sketch, the slope in v from the correction itself), to round-off; with tight trust
    bounds the weights fall between 0 and 1; with an authority floor both scale the same
    commands."""
    rng = np.random.default_rng(3)
    n, m = 4, 2
    parameterization = LinearCorrection(
        AngleFeatures(n, angle_indices=[0]), PolynomialBasis(n + 1, 2), num_inputs=m
    )
    p = parameterization.num_design
    x, v = rng.uniform(-1, 1, (3 * p, n)), rng.uniform(-1, 1, (3 * p, m))
    design = parameterization.design(x, v)
    coverage = coverage_of(parameterization, design.T @ design, len(x), rng)
    theta = rng.standard_normal(parameterization.num_parameters)
    box = (-np.ones(n), np.ones(n))
    bounds = dict(low=0.5, high=2.0, v_radius=v_radius) if tight else {"v_radius": v_radius}
    bounds["authority_floor"] = floor
    fast = TrustedLinearCorrection(parameterization, theta, coverage, box=box, **bounds)
    reference = TrustedCorrection(
        lambda x, v: parameterization.correction(theta, x, v), coverage, box=box, **bounds
    )
    points, virtual = 1.5 * rng.uniform(-1, 1, (200, n)), 2 * rng.uniform(-1, 1, (200, m))
    factors = rng.standard_normal((200, m, m))
    weights = []
    for point, v_k, factor in zip(points, virtual, factors, strict=True):
        alpha = factor @ factor.T + 0.1 * np.eye(m)
        correction, weight = fast.trusted(point, v_k, alpha)
        expected, expected_weight = reference.trusted(point, v_k, alpha)
        np.testing.assert_allclose(correction, expected, rtol=1e-12, atol=1e-12)
        assert weight == pytest.approx(expected_weight, rel=1e-12, abs=1e-12)
        weights.append(weight)
    assert np.any(np.any(np.abs(points) > 1, axis=1))
    if tight:
        assert 0 < np.mean(weights) < 1
    assert fast.floored == reference.floored
    assert (fast.floored > 0) == (floor > -math.inf)
