"""Persistency-of-excitation reports: exact values on a hand-checkable basis."""

import numpy as np
import pytest

from fbl_drake.analysis import (
    design_gram,
    excitation_of_batch,
    excitation_of_distribution,
    excitation_report,
)
from fbl_drake.bases import AngleFeatures, GaussianRbfBasis, LinearCorrection, PolynomialBasis
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.plants import StateBox


@pytest.fixture
def affine_correction() -> LinearCorrection:
    # One state, no angles, unscaled features; phi = (1, z); psi = (1, z, v, z v).
    return LinearCorrection(AngleFeatures(1), PolynomialBasis(1, 1), num_inputs=1)


def test_gram_of_hand_points_is_exact(affine_correction):
    x = np.array([[1.0], [-1.0], [2.0]])
    v = np.array([[0.5], [1.0], [-1.0]])
    psi = np.array([[1, 1, 0.5, 0.5], [1, -1, 1, -1], [1, 2, -1, -2]])
    np.testing.assert_allclose(design_gram(affine_correction, x, v), psi.T @ psi / 3)


def test_uniform_distribution_gives_the_closed_form_gram(affine_correction):
    # x ~ U(-1, 1), v ~ U(-1, 1) (the unit ball in 1-D): E[psi psi^T] = diag(1, 1/3, 1/3, 1/9).
    rng = np.random.default_rng(3)
    report = excitation_of_distribution(affine_correction, StateBox((-1.0,), (1.0,)), 200_000, rng)
    assert report.persistently_exciting
    assert report.dimension == 4 and report.rank == 4
    assert report.min_eigenvalue == pytest.approx(1 / 9, rel=0.03)
    assert report.max_eigenvalue == pytest.approx(1.0, rel=0.03)
    assert report.condition_number == pytest.approx(9.0, rel=0.06)


def test_constant_virtual_input_is_not_exciting(affine_correction):
    # With v = 0 always, the alpha part of the correction is never excited: rank 2 of 4.
    x = np.linspace(-1, 1, 50)[:, None]
    report = excitation_report(affine_correction, x, np.zeros((50, 1)))
    assert report.rank == 2
    assert not report.persistently_exciting
    assert report.condition_number == float("inf")


def test_duplicate_rbf_centres_lose_rank():
    centres = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    correction = LinearCorrection(AngleFeatures(2), GaussianRbfBasis(centres, 0.7), num_inputs=1)
    rng = np.random.default_rng(0)
    report = excitation_of_distribution(correction, StateBox((-2.0, -2.0), (2.0, 2.0)), 2000, rng)
    assert report.dimension == 6
    assert report.rank == 4


def test_batch_report_uses_only_valid_transitions(affine_correction):
    x = np.array([[[0.0], [0.5], [np.nan]]])
    batch = RolloutBatch(
        x=x,
        v=np.array([[[1.0], [np.nan]]]),
        u_hat=np.zeros((1, 2, 1)),
        u=np.zeros((1, 2, 1)),
        loss=np.array([[0.1, 100.0]]),
        valid=np.array([[True, False]]),
        scored=np.array([[True, True]]),
        diverged=np.array([True]),
        regularized=np.zeros((1, 2), bool),
    )
    report = excitation_of_batch(affine_correction, batch)
    assert report.num_samples == 1
    assert report.rank == 1


def test_mismatched_samples_are_rejected(affine_correction):
    with pytest.raises(ValueError, match="equally many"):
        design_gram(affine_correction, np.zeros((3, 1)), np.zeros((2, 1)))
