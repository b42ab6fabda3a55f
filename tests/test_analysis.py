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


# Named dependencies, tolerance, verdict and sampling error ---------------------------------


@pytest.fixture
def trig_correction() -> LinearCorrection:
    # One angle x0, unscaled features z = (sin x0, cos x0), all monomials up to degree 2:
    # phi = (1, cos, sin, cos², sin cos, sin²), where sin² + cos² = 1 is one dependency.
    return LinearCorrection(AngleFeatures(1, (0,)), PolynomialBasis(2, 2), num_inputs=1)


def equispaced_samples(num_angles: int = 16, num_inputs: int = 4):
    """A tensor grid with exact moments: angles 2 pi k / m (E sin^4 = E cos^4 = 3/8) and a
    symmetric grid of v."""
    angles = 2 * np.pi * np.arange(num_angles) / num_angles
    v = np.linspace(-0.75, 0.75, num_inputs)
    A, V = np.meshgrid(angles, v, indexing="ij")
    return A.reshape(-1, 1), V.reshape(-1, 1)


def test_a_dependency_costs_one_rank_per_design_block_and_is_named(trig_correction):
    x, v = equispaced_samples()
    report = excitation_report(trig_correction, x, v)
    assert report.dimension == 12 and report.rank == 10  # one dependency in phi and in phi v
    assert report.num_near_dependencies == 2 and report.num_dependent_functions == 2
    pivots = [d.pivot for d in report.dependencies]
    assert pivots == ["(sin x[0])^2", "(sin x[0])^2 * v1"]
    # sin² = 1 - cos², in units of sin²'s RMS: 1 / sqrt(3/8) and -1 (E sin^4 = E cos^4).
    terms = dict(report.dependencies[0].terms)
    assert set(terms) == {"1", "(cos x[0])^2"}
    assert terms["1"] == pytest.approx(1 / np.sqrt(3 / 8), rel=1e-9)
    assert terms["(cos x[0])^2"] == pytest.approx(-1.0, rel=1e-9)
    assert report.dependencies[0].relative_residual < 1e-7
    assert dict(report.dependencies[1].terms).keys() == {"v1", "(cos x[0])^2 * v1"}
    assert not report.persistently_exciting
    assert report.verdict.startswith("convex but not strongly convex")
    assert "(sin x[0])^2 ~ +1.63 [1] -1 [(cos x[0])^2]" in report.describe()


def test_duplicated_basis_function_is_named_with_its_twin():
    centres = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    correction = LinearCorrection(AngleFeatures(2), GaussianRbfBasis(centres, 0.7), num_inputs=1)
    rng = np.random.default_rng(0)
    report = excitation_of_distribution(correction, StateBox((-2.0, -2.0), (2.0, 2.0)), 500, rng)
    assert [d.pivot for d in report.dependencies] == [
        "rbf 2 at (x[0]=1, x[1]=0)",
        "rbf 2 at (x[0]=1, x[1]=0) * v1",
    ]
    assert report.dependencies[0].terms == (("rbf 1", pytest.approx(1.0, abs=1e-12)),)
    assert report.dependencies[1].terms[0][0] == "rbf 1 * v1"


def test_state_names_and_angle_centres_name_rbfs():
    # An RBF centred at the features of x = (2.5 rad, 0.3) is named by that state.
    features = AngleFeatures(2, (0,))
    centre = features(np.array([[2.5, 0.3]]))
    correction = LinearCorrection(features, GaussianRbfBasis(centre, 1.0), num_inputs=1)
    from fbl_drake.analysis import basis_function_names, parameter_names

    assert basis_function_names(correction, ["q", "w"], detail=True) == ["rbf 0 at (q=2.5, w=0.3)"]
    assert parameter_names(correction, ["q", "w"]) == ["du1: rbf 0", "du1: rbf 0 * v1"]


def symmetric_samples():
    """A tensor grid of x and v, each symmetric: E[psi psi^T] = diag(1, Ex², Ev², Ex² Ev²)
    for psi = (1, x, v, x v), exactly."""
    X, V = np.meshgrid(np.linspace(-0.9, 0.9, 6), np.linspace(-0.75, 0.75, 4), indexing="ij")
    return X.reshape(-1, 1), V.reshape(-1, 1)


def test_tolerance_is_reported_with_its_reason(affine_correction):
    x, v = symmetric_samples()
    report = excitation_report(affine_correction, x, v)
    assert report.rtol == 4 * np.finfo(float).eps
    assert report.tolerance == pytest.approx(report.rtol * report.max_eigenvalue)
    assert "dimension * machine epsilon" in report.tolerance_reason
    given = excitation_report(affine_correction, x, v, rtol=0.5)
    assert given.rtol == 0.5 and "as given by the caller" in given.tolerance_reason
    ex2, ev2 = np.mean(np.unique(x) ** 2), np.mean(np.unique(v) ** 2)  # 0.378, 0.3125
    expected = sorted([1.0, ex2, ev2, ex2 * ev2])
    np.testing.assert_allclose(report.eigenvalues, expected, rtol=1e-14, atol=1e-15)
    assert report.condition_number == pytest.approx(1 / (ex2 * ev2), rel=1e-13)
    assert given.rank == 1  # only the eigenvalue 1 is above half the largest


def test_ill_conditioned_but_full_rank_gets_its_own_verdict(affine_correction):
    # Scale the virtual inputs down: still full rank, but the v columns shrink by 1e-6.
    x, v = symmetric_samples()
    report = excitation_report(affine_correction, x, 1e-6 * v, condition_limit=1e8)
    assert report.persistently_exciting
    assert report.verdict.startswith("strongly convex in exact arithmetic but ill-conditioned")
    assert report.num_near_dependencies == 2
    well = excitation_report(affine_correction, x, v)
    assert well.verdict.startswith("strongly convex: G = E[psi psi^T] is positive definite")


def test_too_few_samples_are_called_out(trig_correction):
    x, v = equispaced_samples(num_angles=2, num_inputs=2)  # 4 samples, dimension 12
    assert "only 4 samples for dimension 12" in excitation_report(trig_correction, x, v).verdict


def test_bootstrap_is_seeded_and_brackets_the_spectrum(affine_correction):
    box = StateBox((-1.0,), (1.0,))
    first = excitation_of_distribution(
        affine_correction, box, 4000, np.random.default_rng(5), num_bootstrap=30
    )
    again = excitation_of_distribution(
        affine_correction, box, 4000, np.random.default_rng(5), num_bootstrap=30
    )
    spread = first.bootstrap
    assert spread.num_resamples == 30 and spread.num_blocks == 20
    assert spread.rank_range == (4, 4)
    assert spread.min_eigenvalue_interval == again.bootstrap.min_eigenvalue_interval
    lo, hi = spread.min_eigenvalue_interval
    assert 0 < lo <= hi and lo < 1 / 9 < hi * 1.2  # E: 1/9, resamples scatter around it
    assert spread.eigenvalue_bands.shape == (2, 4)
    assert np.all(spread.eigenvalue_bands[0] <= spread.eigenvalue_bands[1])


def test_report_converts_to_strict_json(trig_correction):
    import json

    from fbl_drake.experiments.json_files import dumps_strict

    x, v = equispaced_samples()
    report = excitation_report(trig_correction, x, v, num_bootstrap=5, rng=np.random.default_rng(0))
    document = json.loads(dumps_strict(report.to_dict()), parse_constant=pytest.fail)
    assert document["condition"] is None  # inf: rank-deficient
    assert document["rank"] == 10 and len(document["eigenvalues"]) == 12
    assert document["dependencies"][0]["pivot"] == "(sin x[0])^2"
    assert report.figures()["gram_bootstrap_rank_min"] == 10


@pytest.mark.parametrize(
    ("x", "v", "options", "message"),
    [
        (np.zeros((0, 1)), np.zeros((0, 1)), {}, "equally many"),
        (np.zeros((3, 1)), np.zeros((3, 1)), {"num_bootstrap": 2}, "needs rng"),
        (np.zeros((3, 1)), np.zeros((3, 1)), {"num_bootstrap": -1}, "num_bootstrap"),
        (np.array([[0.0], [np.nan], [1.0]]), np.zeros((3, 1)), {}, "not finite at sample 1"),
        (np.zeros((3, 1)), np.zeros((3, 1)), {"rtol": 2.0}, "rtol"),
        (np.zeros((3, 1)), np.zeros((3, 1)), {"condition_limit": 0.5}, "condition_limit"),
    ],
)
def test_bad_input_gets_a_clear_error(affine_correction, x, v, options, message):
    with pytest.raises(ValueError, match=message):
        excitation_report(affine_correction, x, v, **options)


def test_a_bootstrap_too_large_for_memory_is_refused_before_any_work(
    affine_correction, monkeypatch
):
    from fbl_drake.analysis import persistency_of_excitation

    # 2 copies x 20 blocks x 4 x 4 doubles = 5,120 bytes, over a limit of 5,000.
    monkeypatch.setattr(persistency_of_excitation, "MAX_BOOTSTRAP_BYTES", 5000)
    x, v = np.zeros((40, 1)), np.zeros((40, 1))
    with pytest.raises(ValueError, match=r"4 x 4 matrix over 20 blocks .* --bootstrap 0"):
        excitation_report(affine_correction, x, v, num_bootstrap=2, rng=np.random.default_rng(0))
    # Without the bootstrap the same call runs.
    assert excitation_report(affine_correction, x, v).dimension == 4


def test_batch_without_valid_transitions_is_rejected(affine_correction):
    batch = RolloutBatch(
        x=np.full((1, 2, 1), np.nan),
        v=np.zeros((1, 1, 1)),
        u_hat=np.zeros((1, 1, 1)),
        u=np.zeros((1, 1, 1)),
        loss=np.array([[100.0]]),
        valid=np.array([[False]]),
        scored=np.array([[True]]),
        diverged=np.array([True]),
        regularized=np.zeros((1, 1), bool),
    )
    with pytest.raises(ValueError, match="equally many"):
        excitation_of_batch(affine_correction, batch)


@pytest.mark.parametrize(
    ("system", "first", "last"),
    [
        ("double-pendulum", "joint1_q", "joint2_w"),
        ("quadrotor", "x", "p"),
        ("arm", "right_s0_q", "right_w2_w"),
        ("cart-pole", "cart_x", "pole_w"),
        ("acrobot", "theta1", "theta2dot"),
    ],
)
def test_every_plant_family_names_its_states(system, first, last):
    from fbl_drake.plants import PLANT_FACTORIES

    factory = PLANT_FACTORIES[system]()
    names = factory.state_names()
    assert len(names) == factory.num_states == len(set(names))
    assert (names[0], names[-1]) == (first, last)


def test_capping_cos_powers_keeps_the_span_and_gives_a_full_rank_gram():
    # The double pendulum's default polynomials of degree 4 on (sin q, cos q, q'): the
    # identities sin² + cos² = 1 leave flat directions; cos_degree=1 drops exactly those
    # monomials, spans the same functions, and G is positive definite.
    from fbl_drake.bases.make_parameterization import make_parameterization
    from fbl_drake.plants import DoublePendulumFactory

    factory = DoublePendulumFactory()
    box = factory.default_state_box()
    samples = box.sample(np.random.default_rng(0), 4096)
    bases = {
        cos: make_parameterization(
            "polynomial",
            samples,
            factory.angle_indices,
            2,
            np.random.default_rng(1),
            degree=4,
            cos_degree=cos,
        )
        for cos in (None, 1)
    }
    rng = np.random.default_rng(2)
    full = excitation_of_distribution(bases[None], box, 20 * bases[None].num_design, rng)
    capped = excitation_of_distribution(bases[1], box, 20 * bases[1].num_design, rng)
    assert capped.dimension == capped.rank == full.rank < full.dimension
    assert capped.persistently_exciting and not full.persistently_exciting
    assert capped.num_near_dependencies == 0
    # Every function of the full basis is a combination of the capped basis's.
    x = box.sample(rng, 3000)
    v = rng.uniform(-1.0, 1.0, (3000, 2))
    phi_full, phi_capped = bases[None].design(x, v), bases[1].design(x, v)
    coefficients = np.linalg.lstsq(phi_capped, phi_full, rcond=None)[0]
    residual = np.linalg.norm(phi_capped @ coefficients - phi_full) / np.linalg.norm(phi_full)
    assert residual < 1e-9
    with pytest.raises(ValueError, match="cos_degree must be an integer >= 0 or None"):
        make_parameterization("polynomial", samples, factory.angle_indices, 2, rng, cos_degree=-1)
