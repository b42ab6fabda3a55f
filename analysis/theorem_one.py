"""Theorem 1 of the paper in practice, on the double pendulum.

Theorem 1: if some theta* makes u_hat_theta* equal the plant's linearizing controller and
the basis is linearly independent, theta* is the unique minimiser of P. Three checks:

(a) A basis whose span holds the true correction recovers it. For point masses,
    u = M(q) v + C(q, q') q' - tau_g(q) + friction, and the nominal model (masses and
    lengths scaled) has the same friction, so Delta u = u_p - u_m is spanned by
    phi = {1, cos q2, sin q1, sin q1 cos q2, cos q1 sin q2, sin q2 q1'^2, sin q2 q1' q2',
    sin q2 q2'^2} (and phi v_j for alpha). theta* of P on that basis reproduces the ideal
    controller's u to round-off, W has full rank, and so theta* is unique. The degree-3
    polynomials in (sin q, cos q, q') hold the same span but also the identities
    sin² + cos² = 1 (times every monomial of degree <= 1): they reproduce u too, with a
    rank-deficient W (theta* not unique; the u it gives is).
(b) The paper's 150 Gaussian RBFs do not hold Delta u: theta* reaches the basis's
    approximation floor, L(theta*) > 0, the same on held-out samples and with twice the
    fitting samples (a floor of the basis, not of the sample).
(c) A basis made dependent on purpose (the exact basis plus sin² q1 and cos² q1; it holds
    the constant already) is reported rank-deficient by exactly one dependency per design
    block, with the functions named.

    python -m fbl_drake.analysis.theorem_one [--quick]

prints one ``name: value`` per line.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import numpy as np

from fbl_drake.analysis.continuous_problem import PlantSamples, sample_plant
from fbl_drake.analysis.persistency_of_excitation import weighted_excitation_report
from fbl_drake.analysis.problem_optimum import problem_optimum
from fbl_drake.bases.angle_features import AngleFeatures
from fbl_drake.bases.basis import Basis
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.make_parameterization import make_parameterization
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.plants.double_pendulum import DoublePendulumFactory

#: Exponents of (sin q1, sin q2, cos q1, cos q2, q1', q2') of the exact correction's span.
EXACT_MONOMIALS = (
    (0, 0, 0, 0, 0, 0),  # 1             (alpha: M_p - M_m)
    (0, 0, 0, 1, 0, 0),  # cos q2        (alpha)
    (1, 0, 0, 0, 0, 0),  # sin q1        (gravity)
    (1, 0, 0, 1, 0, 0),  # sin q1 cos q2 (gravity, sin(q1 + q2))
    (0, 1, 1, 0, 0, 0),  # cos q1 sin q2 (gravity, sin(q1 + q2))
    (0, 1, 0, 0, 2, 0),  # sin q2 q1'^2  (Coriolis)
    (0, 1, 0, 0, 1, 1),  # sin q2 q1' q2'
    (0, 1, 0, 0, 0, 2),  # sin q2 q2'^2
)
#: The double pendulum's states, for the names in reports.
STATE_NAMES = ("q1", "q2", "q1dot", "q2dot")
#: Two more: with the constant above, sin² q1 + cos² q1 = 1 is one dependency.
DEPENDENT_EXTRA = ((2, 0, 0, 0, 0, 0), (0, 0, 2, 0, 0, 0))


class SelectedMonomials(Basis):
    """The monomials z^alpha of the features for a chosen list of exponents (named like a
    polynomial basis's in reports, through its ``exponents``)."""

    def __init__(self, num_features: int, exponents: Sequence[Sequence[int]]):
        exponents = np.array(exponents, dtype=int)
        if exponents.ndim != 2 or exponents.shape[1] != num_features or (exponents < 0).any():
            raise ValueError(
                f"exponents must be non-negative, one row of {num_features} per monomial"
            )
        self.num_features = int(num_features)
        self.exponents = exponents
        self.num_functions = len(exponents)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = self._check(z)
        return np.prod(z[..., None, :] ** self.exponents, axis=-1)


def unscaled_correction(monomials: Sequence[Sequence[int]]) -> LinearCorrection:
    """A linear correction of the double pendulum on chosen monomials of the unscaled
    features (sin q1, sin q2, cos q1, cos q2, q1', q2')."""
    features = AngleFeatures(4, (0, 1))
    return LinearCorrection(features, SelectedMonomials(features.num_features, monomials), 2)


def ideal_input_error(
    correction: LinearCorrection, theta: np.ndarray, samples: PlantSamples
) -> float:
    """max |u_m + Delta u_theta - u_p| over the samples (u_p: the true plant's law)."""
    u = samples.u_nominal + correction.correction(theta, samples.x, samples.v)
    u_plant = np.linalg.solve(samples.a_p, (samples.v - samples.b_p)[..., None])[..., 0]
    return float(np.max(np.abs(u - u_plant)))


def theorem_one_in_practice(
    num_samples: int, num_heldout: int, rng: np.random.Generator, num_rbf: int = 150
) -> dict[str, float | int]:
    """Run checks (a), (b) and (c); returns their figures by name.

    Parameters
    ----------
    num_samples : int
        Fitting samples of X x V for each basis (twice as many for the floor check).
    num_heldout : int
        Held-out samples.
    rng : numpy.random.Generator
    num_rbf : int
        RBFs of check (b) (the paper: 150).

    Returns
    -------
    dict
    """
    factory = DoublePendulumFactory()
    box = factory.default_state_box()
    exact = unscaled_correction(EXACT_MONOMIALS)
    problem = LinearizationProblem(factory, 0.5, 0.05, 5, exact, state_box=box)
    samples = sample_plant(problem, rng, num_samples)
    heldout = sample_plant(problem, rng, num_heldout)
    figures = _span_figures("exact_basis", exact, samples, heldout, unique=True)
    rng_basis = np.random.default_rng(rng.integers(2**32))
    state_samples = box.sample(rng_basis, 4096)
    cubic = make_parameterization(
        "polynomial",
        state_samples,
        factory.angle_indices,
        2,
        rng_basis,
        degree=3,
        cos_degree=None,
    )
    figures |= _span_figures("cubic", cubic, samples, heldout, unique=False)
    rbf = make_parameterization(
        "rbf", state_samples, factory.angle_indices, 2, rng_basis, num_functions=num_rbf
    )
    more = sample_plant(problem, rng, num_samples)
    figures |= _rbf_floor_figures(rbf, samples, more, heldout)
    figures |= _dependent_figures(unscaled_correction(EXACT_MONOMIALS + DEPENDENT_EXTRA), samples)
    return figures


def _span_figures(
    name: str,
    correction: LinearCorrection,
    samples: PlantSamples,
    heldout: PlantSamples,
    unique: bool,
) -> dict[str, float | int]:
    """(a) a basis holding the exact correction's span: theta* reproduces u to round-off;
    for the exact basis (``unique``) W is well conditioned and theta* unique, so its
    condition number and loss are reported too."""
    optimum = problem_optimum(correction, samples, heldout)
    report = weighted_excitation_report(correction, samples)
    figures: dict[str, float | int] = {
        f"{name}_dimension": report.dimension,
        f"{name}_rank": report.rank,
    }
    if unique:
        figures[f"{name}_condition"] = report.condition_number
    figures[f"{name}_max_input_error"] = ideal_input_error(correction, optimum.theta, heldout)
    if unique:
        figures[f"{name}_normalised_loss"] = optimum.normalised_loss
    return figures


def _rbf_floor_figures(
    rbf: LinearCorrection, samples: PlantSamples, more: PlantSamples, heldout: PlantSamples
) -> dict[str, float | int]:
    """(b) the paper's RBFs: a floor, the same with twice the samples and held out."""
    first = problem_optimum(rbf, samples, heldout)
    both = problem_optimum(rbf, _joined(samples, more), heldout)
    return {
        "rbf_normalised_loss_fitted": first.loss / first.nominal_loss,
        "rbf_normalised_loss_heldout": first.normalised_loss,
        "rbf_normalised_loss_heldout_twice_the_samples": both.normalised_loss,
        "rbf_max_input_error": ideal_input_error(rbf, first.theta, heldout),
    }


def _dependent_figures(
    dependent: LinearCorrection, samples: PlantSamples
) -> dict[str, float | int | str]:
    """(c) dependent on purpose: one dependency in phi, so 1 + q in G and q (1 + q) in W."""
    report = weighted_excitation_report(dependent, samples, state_names=STATE_NAMES)
    named = {d.pivot.split(": ", 1)[1].split(" * ")[0] for d in report.dependencies}
    return {
        "dependent_dimension": report.dimension,
        "dependent_rank": report.rank,
        "dependent_deficiency": report.dimension - report.rank,
        "dependent_named_functions": report.num_dependent_functions,
        "dependent_pivots_named": ",".join(sorted(n.replace(" ", "") for n in named)),
    }


def _joined(first: PlantSamples, second: PlantSamples) -> PlantSamples:
    """The samples of both, ``first``'s before ``second``'s."""
    return PlantSamples(
        np.concatenate([first.x, second.x]),
        np.concatenate([first.v, second.v]),
        np.concatenate([first.a_p, second.a_p]),
        np.concatenate([first.b_p, second.b_p]),
        np.concatenate([first.u_nominal, second.u_nominal]),
    )


def main(argv: Sequence[str] | None = None) -> None:
    """Run the script (``python -m fbl_drake.analysis.theorem_one [--quick] [--seed N]``)
    and print its figures as ``name: value`` lines."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", "--smoke", action="store_true", help="few samples and RBFs")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    if args.quick:
        figures = theorem_one_in_practice(1500, 500, rng, num_rbf=20)
    else:
        figures = theorem_one_in_practice(20_000, 5000, rng)
    for name, value in figures.items():
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"{name}: {text}", flush=True)


if __name__ == "__main__":
    main()
