"""Persistency of excitation: is the learning problem strongly convex for these data?

For a correction linear in theta, u_hat_theta = u_m + Psi(x, v) theta, and the loss of the
continuous problem P is a quadratic in theta whose Hessian is an expectation of
Psi^T A_p^T A_p Psi (Lemma 2 of the paper). With A_p invertible on D, that Hessian is
positive definite exactly when the Gram matrix G = E[psi psi^T] of the design vector
psi(x, v) = (phi(x), phi(x) v_1, ..., phi(x) v_q) is: the basis is excited by X and V.
"""

from dataclasses import dataclass

import numpy as np

from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import sample_unit_ball
from fbl_drake.plants.plant_factory import StateBox


@dataclass(frozen=True)
class ExcitationReport:
    """The spectrum of the design Gram matrix G = E[psi psi^T] (one output's block).

    Attributes:
        num_samples: samples the expectation was estimated from.
        dimension: length of psi, K (1 + q).
        rank: numerical rank of G at tolerance ``tolerance``.
        min_eigenvalue, max_eigenvalue: extreme eigenvalues of G.
        condition_number: max / min eigenvalue (inf when singular).
        range_condition_number: max eigenvalue / the smallest one above ``tolerance``: the
            conditioning on the numerical range (finite unless G is zero).
        tolerance: eigenvalues at or below it count as zero.
    """

    num_samples: int
    dimension: int
    rank: int
    min_eigenvalue: float
    max_eigenvalue: float
    condition_number: float
    range_condition_number: float
    tolerance: float

    @property
    def persistently_exciting(self) -> bool:
        """True when G has full rank: the problem is strongly convex on these data."""
        return self.rank == self.dimension


def design_gram(parameterization: LinearCorrection, x: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The sample Gram matrix (1/N) sum psi(x_i, v_i) psi(x_i, v_i)^T.

    Parameters
    ----------
    parameterization : LinearCorrection
        The linear-in-theta correction.
    x : (N, n) array
        States.
    v : (N, q) array
        Virtual inputs.

    Returns
    -------
    (K (1 + q), K (1 + q)) array

    Raises
    ------
    ValueError
        If ``x`` and ``v`` hold different numbers of samples or none.
    """
    x, v = np.atleast_2d(x), np.atleast_2d(v)
    if len(x) != len(v) or len(x) == 0:
        raise ValueError(
            f"need equally many states and virtual inputs (> 0), got {len(x)} and {len(v)}"
        )
    psi = parameterization.design(x, v)
    return psi.T @ psi / len(psi)


def excitation_report(
    parameterization: LinearCorrection, x: np.ndarray, v: np.ndarray, rtol: float | None = None
) -> ExcitationReport:
    """Rank and conditioning of the design Gram matrix of samples (x_i, v_i).

    Parameters
    ----------
    rtol : float, optional
        Relative tolerance of the rank: eigenvalues <= rtol * max eigenvalue are zero.
        Default: dimension times machine epsilon, as ``numpy.linalg.matrix_rank``.

    Examples
    --------
    >>> report = excitation_report(correction, x, v)  # doctest: +SKIP
    >>> report.persistently_exciting  # doctest: +SKIP
    True
    """
    gram = design_gram(parameterization, x, v)
    eigenvalues = np.linalg.eigvalsh(gram)
    top = float(eigenvalues[-1])
    rtol = len(gram) * np.finfo(float).eps if rtol is None else float(rtol)
    tolerance = rtol * top
    rank = int(np.sum(eigenvalues > tolerance))
    rank_start = len(eigenvalues) - rank  # eigenvalues are ascending
    low = float(eigenvalues[0])
    return ExcitationReport(
        num_samples=len(np.atleast_2d(x)),
        dimension=len(gram),
        rank=rank,
        min_eigenvalue=low,
        max_eigenvalue=top,
        condition_number=top / low if low > tolerance else float("inf"),
        range_condition_number=top / float(eigenvalues[rank_start]) if rank else float("inf"),
        tolerance=float(tolerance),
    )


def excitation_of_distribution(
    parameterization: LinearCorrection,
    state_box: StateBox,
    num_samples: int,
    rng: np.random.Generator,
    rtol: float | None = None,
) -> ExcitationReport:
    """The report for x ~ X (uniform on ``state_box``) and v uniform on the unit ball."""
    x = state_box.sample(rng, num_samples)
    v = sample_unit_ball(rng, (num_samples,), parameterization.num_inputs)
    return excitation_report(parameterization, x, v, rtol)


def excitation_of_batch(
    parameterization: LinearCorrection, batch: RolloutBatch, rtol: float | None = None
) -> ExcitationReport:
    """The report for the logged transitions (x_k, v_k) of a rollout batch."""
    t = batch.transitions()
    return excitation_report(parameterization, t["x"], t["v"], rtol)
