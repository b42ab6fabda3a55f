"""The Gram matrix of the visited (x, v), kept as transitions arrive, and input design on it.

On a robot the arm's own motion decides which (x, v) the fit sees, and the Gram matrix
G = sum psi(x, v) psi(x, v)^T of a linear-in-theta correction says what it has seen: its
numerical rank and smallest eigenvalues are the persistency of excitation of the data so
far (as :func:`~fbl_drake.analysis.persistency_of_excitation.excitation_report` reports it
for a finished batch; G here is the sum, not the mean, so its eigenvalues are N times
the report's and the rank and condition numbers the same). :class:`RunningGram` keeps G,
reports it, and scores what a candidate batch of transitions would add:

- the D-optimal gain log det(G_eps + Psi_c^T Psi_c) - log det(G_eps)
  = log det(I_k + Psi_c G_eps^-1 Psi_c^T) with G_eps = G + eps I (the matrix determinant
  lemma), from one Cholesky factor of G_eps, refactorised only when G has changed: a
  triangular solve with the k rows and a k x k Cholesky per candidate;
- an E-optimal score, the Rayleigh-Ritz estimate of the new smallest eigenvalue
  lambda_min(G + Psi_c^T Psi_c) on the r weakest eigendirections of G (an upper bound on
  it, exact when the candidate's rows lie in those directions and lift them no higher
  than the (r + 1)-th eigenvalue);
- the leverage h(x, v) = psi^T G_eps^-1 psi of points: how far they lie outside what G
  has seen (N h is the squared Mahalanobis distance of psi from the data).

Costs measured on this 2-core machine (one BLAS thread, p = 1,968, the arm's degree-2
polynomials; ``docs/analysis.md``): a report (``eigvalsh``) 0.4-0.5 s; the Cholesky
factor 0.05 s; the D-gain of a candidate of k = 40 rows 5 ms once psi is known; the
E-score's eigenvectors (r = 80 of them) once per change of G, then under 1 ms a
candidate.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from fbl_drake.analysis.continuous_problem import check_linear, finite_design, paired_samples
from fbl_drake.analysis.gram_bootstrap import rank_figures
from fbl_drake.analysis.persistency_of_excitation import (
    add_outer_products,
    relative_tolerance,
    symmetric_from_upper,
)
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.online_least_squares import log_det_gain

#: Rows of psi evaluated and solved at once by :meth:`RunningGram.leverage` and
#: :meth:`RunningGram.add` (bounds their memory: 2,048 x 1,968 doubles are 32 MB).
CHUNK = 2048
#: The default relative regularisation of G_eps = G + eps I (see :class:`RunningGram`).
DEFAULT_RIDGE = 1e-8
#: The default number of G's weakest eigendirections the E-optimal score works in.
DEFAULT_E_SUBSPACE = 80


@dataclass(frozen=True)
class GramFigures:
    """Rank and conditioning of the running G = sum psi psi^T.

    Attributes
    ----------
    num_samples, dimension : int
        Rows added so far; p.
    rank : int
        Numerical rank: eigenvalues above ``tolerance`` = ``rtol`` * lambda_max, rtol =
        p * machine epsilon by default, the tolerance of ``excitation_report``.
    tolerance, rtol : float
    tolerance_reason : str
        Why that tolerance (``excitation_report``'s sentence).
    min_eigenvalue : float
        lambda_min of G (at round-off, possibly negative, when G is rank-deficient).
    min_range_eigenvalue : float
        The smallest eigenvalue above the tolerance: lambda_min on the numerical range.
    max_eigenvalue : float
    condition_number : float
        lambda_max / lambda_min (inf when rank-deficient).
    range_condition_number : float
        lambda_max / ``min_range_eigenvalue``.
    seconds : float
        Wall time of the eigenvalue computation.
    """

    num_samples: int
    dimension: int
    rank: int
    tolerance: float
    rtol: float
    tolerance_reason: str
    min_eigenvalue: float
    min_range_eigenvalue: float
    max_eigenvalue: float
    condition_number: float
    range_condition_number: float
    seconds: float

    def figures(self, prefix: str = "running_gram") -> dict[str, float | int]:
        """The figures as ``{prefix}_{name}: value`` (for printing and JSON)."""
        names = ("num_samples", "dimension", "rank", "tolerance", "rtol", "min_eigenvalue")
        names += ("min_range_eigenvalue", "max_eigenvalue", "condition_number")
        names += ("range_condition_number", "seconds")
        return {f"{prefix}_{n}" if prefix else n: getattr(self, n) for n in names}


class RunningGram:
    """G = sum psi(x, v) psi(x, v)^T (float64) of a :class:`LinearCorrection`, as batches
    of (x, v) arrive; its report, the leverage of points and the scores of candidates.

    The regularised G_eps = G + eps I behind the Cholesky factor, the D-gain and the
    leverage has eps = ``ridge`` * the mean diagonal of G (``ridge`` alone while G is
    zero): the unit ``LeastSquares`` gives its ridge weights, so ``ridge`` = a fit's chosen
    weight makes h the leverage of that fit. The default 1e-8 keeps G_eps positive definite
    in double precision: G's round-off reaches p * machine epsilon * lambda_max (the rank
    tolerance) and lambda_max <= p * the mean diagonal, so eps must exceed p^2 * machine
    epsilon * the mean diagonal = 8.6e-10 of it for p = 1,968.

    Parameters
    ----------
    parameterization : LinearCorrection
        Whose design psi(x, v) (``LinearCorrection.design``) is accumulated.
    ridge : float
        Relative eps (see above).
    rtol : float, optional
        The rank's relative tolerance (default p * machine epsilon, as
        ``excitation_report``).
    e_subspace : int
        r, the weakest eigendirections of G the E-optimal score works in.
    """

    def __init__(
        self,
        parameterization: LinearCorrection,
        ridge: float = DEFAULT_RIDGE,
        rtol: float | None = None,
        e_subspace: int = DEFAULT_E_SUBSPACE,
    ):
        check_linear(parameterization, parameterization.num_inputs)
        if not (math.isfinite(ridge) and ridge > 0):
            raise ValueError(f"ridge must be finite and > 0, got {ridge}")
        if e_subspace < 1:
            raise ValueError(f"e_subspace must be >= 1, got {e_subspace}")
        self.parameterization = parameterization
        self.num_design = parameterization.num_design
        self.ridge = float(ridge)
        self.rtol, self.tolerance_reason = relative_tolerance(rtol, self.num_design)
        self.e_subspace = min(int(e_subspace), self.num_design)
        self.num_samples = 0
        self._upper = np.zeros((self.num_design, self.num_design), order="F")
        self._version = 0
        self._cache: dict[str, tuple[int, object]] = {}

    @classmethod
    def from_gram(
        cls, parameterization: LinearCorrection, gram: np.ndarray, num_samples: int, **options
    ) -> RunningGram:
        """A RunningGram holding an existing sum G of ``num_samples`` rows (e.g. the normal
        equations of a ``RecursiveLeastSquares``, ``normal_equations.gram``)."""
        running = cls(parameterization, **options)
        gram = np.asarray(gram, float)
        if gram.shape != (running.num_design,) * 2 or not np.all(np.isfinite(gram)):
            raise ValueError(
                f"gram must be a finite ({running.num_design}, {running.num_design}) array, "
                f"got shape {gram.shape}"
            )
        running._upper = np.asfortranarray(np.triu(gram))
        running.num_samples = int(num_samples)
        return running

    @property
    def gram(self) -> np.ndarray:
        """G, symmetric (a new array)."""
        return symmetric_from_upper(self._upper)

    @property
    def eps(self) -> float:
        """eps of G_eps = G + eps I: ``ridge`` * G's mean diagonal (``ridge`` if G is 0)."""
        mean_diagonal = float(np.trace(self._upper)) / self.num_design
        return self.ridge * (mean_diagonal if mean_diagonal > 0 else 1.0)

    def add(self, x: np.ndarray, v: np.ndarray) -> None:
        """Add the rows psi(x_i, v_i) of a batch: x (N, n), v (N, q).

        Raises
        ------
        ValueError
            For mismatched or empty arrays, or a non-finite design (naming the sample).
        """
        x, v = paired_samples(x, v)
        for start in range(0, len(x), CHUNK):
            rows = slice(start, start + CHUNK)
            self.add_design(finite_design(self.parameterization, x[rows], v[rows], start))

    def add_design(self, design: np.ndarray) -> None:
        """Add rows psi already computed: design (N, p), finite."""
        design = self._check_design(design)
        self._upper = add_outer_products(self._upper, design)
        self.num_samples += len(design)
        self._version += 1

    def report(self) -> GramFigures:
        """Rank (``excitation_report``'s tolerance), lambda_min overall and on the range,
        conditioning; one ``eigvalsh`` of G, cached until G changes."""
        return self._cached("report", self._compute_report)

    def leverage(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """h(x_i, v_i) = psi_i^T G_eps^-1 psi_i at N points, shape (N,)."""
        x, v = paired_samples(x, v)
        out = np.empty(len(x))
        for start in range(0, len(x), CHUNK):
            rows = slice(start, start + CHUNK)
            design = finite_design(self.parameterization, x[rows], v[rows], start)
            out[rows] = self.leverage_of_design(design)
        return out

    def leverage_of_design(self, design: np.ndarray) -> np.ndarray:
        """h = psi^T G_eps^-1 psi of rows psi (N, p): ||L^-1 psi||^2, L L^T = G_eps."""
        z = self._whiten(self._check_design(design))
        return np.einsum("ij,ij->j", z, z)

    def d_gain(self, design: np.ndarray) -> float:
        """log det(G_eps + Psi_c^T Psi_c) - log det(G_eps) of candidate rows Psi_c (k, p),
        as log det(I_k + Z^T Z), Z = L^-1 Psi_c^T (the matrix determinant lemma)."""
        return log_det_gain(self._whiten(self._check_design(design)).T)

    def e_score(self, design: np.ndarray) -> float:
        """The Rayleigh-Ritz estimate of lambda_min(G + Psi_c^T Psi_c) on the span of the
        r = ``e_subspace`` weakest eigenvectors U of G: lambda_min(diag(lambda_U) +
        (Psi_c U)^T (Psi_c U)).

        An upper bound on the new lambda_min (Courant-Fischer: the minimum over a subspace
        is at least the minimum over all directions), at least G's own lambda_min, and
        exact when the rows lie in span(U) and the estimate is at most the (r + 1)-th
        eigenvalue of G. A candidate of k rows lifts at most k directions, so r > k plus
        G's rank deficiency keeps the directions that decide it in span(U).
        """
        values, vectors = self._cached("weakest", self._weakest_directions)
        projected = self._check_design(design) @ vectors
        return float(np.linalg.eigvalsh(np.diag(values) + projected.T @ projected)[0])

    def best_candidate(
        self, candidates: Sequence[tuple[np.ndarray, np.ndarray]], criterion: str = "d"
    ) -> tuple[int, np.ndarray]:
        """The candidate batch that adds most: ``criterion`` "d" (:meth:`d_gain`) or "e"
        (:meth:`e_score`).

        Parameters
        ----------
        candidates : sequence of tuple
            Each a pair of arrays ``(x, v)``: a batch of k_j points, x of shape (k_j, n)
            and v of shape (k_j, q).
        criterion : {"d", "e"}

        Returns
        -------
        (int, (J,) array)
            The index of the best candidate (the first of equals) and every score.
        """
        if criterion not in ("d", "e"):
            raise ValueError(f'criterion must be "d" or "e", got {criterion!r}')
        if not candidates:
            raise ValueError("no candidates to choose from")
        score = self.d_gain if criterion == "d" else self.e_score
        scores = np.array([score(self._design_of(x, v)) for x, v in candidates])
        return int(np.argmax(scores)), scores

    # Internals ----------------------------------------------------------------------------

    def _design_of(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        x, v = paired_samples(x, v)
        return finite_design(self.parameterization, x, v)

    def _check_design(self, design: np.ndarray) -> np.ndarray:
        design = np.atleast_2d(np.asarray(design, float))
        if design.ndim != 2 or design.shape[1] != self.num_design:
            raise ValueError(f"design rows must have {self.num_design} entries, got {design.shape}")
        if not np.all(np.isfinite(design)):
            raise ValueError("design rows must be finite")
        return design

    def _cached(self, name: str, compute):
        version, value = self._cache.get(name, (-1, None))
        if version != self._version:
            value = compute()
            self._cache[name] = (self._version, value)
        return value

    def _cholesky(self) -> np.ndarray:
        gram = self.gram
        gram[np.diag_indices_from(gram)] += self.eps
        try:
            return scipy.linalg.cholesky(gram, lower=True, check_finite=False)
        except np.linalg.LinAlgError as error:
            raise ValueError(
                f"G + eps I is not positive definite in double precision at ridge "
                f"{self.ridge:g}: raise the ridge"
            ) from error

    def _whiten(self, design: np.ndarray) -> np.ndarray:
        """Z = L^-1 design^T, (p, N), L the Cholesky factor of G_eps (refactorised only
        when G changed)."""
        factor = self._cached("cholesky", self._cholesky)
        return scipy.linalg.solve_triangular(factor, design.T, lower=True, check_finite=False)

    def _weakest_directions(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.e_subspace
        return scipy.linalg.eigh(self.gram, subset_by_index=[0, r - 1], driver="evr")

    def _compute_report(self) -> GramFigures:
        start = time.perf_counter()
        eigenvalues = np.linalg.eigvalsh(self.gram)
        seconds = time.perf_counter() - start
        rank, tolerance, condition, range_condition = rank_figures(eigenvalues, self.rtol)
        top = float(eigenvalues[-1])
        return GramFigures(
            num_samples=self.num_samples,
            dimension=self.num_design,
            rank=rank,
            tolerance=float(tolerance),
            rtol=self.rtol,
            tolerance_reason=self.tolerance_reason,
            min_eigenvalue=float(eigenvalues[0]),
            min_range_eigenvalue=float(eigenvalues[-rank]) if rank else math.nan,
            max_eigenvalue=top,
            condition_number=condition,
            range_condition_number=range_condition,
            seconds=seconds,
        )


class LeverageSketch:
    """The leverage h = psi^T G_eps^-1 psi of a :class:`RunningGram`, estimated at a
    fraction of its cost: h = ||L^-1 psi||^2 (L L^T = G_eps) is estimated by
    ||S L^-1 psi||^2 / k with S a k x p matrix of standard normal entries (a
    Johnson-Lindenstrauss sketch), so each point costs k p multiply-adds instead of the
    p^2 / 2 of a triangular solve: for the arm's p = 1,968 and k = 128, about 40 us
    against 0.75 ms, which is what a robot's command can afford. The estimate is unbiased
    with a relative standard deviation of sqrt(2 / k) (0.125 at k = 128): enough for a
    trust weight that falls over a factor of 10 in h.

    Attributes ``num_samples`` and ``num_design`` are the Gram matrix's, so the sketch
    stands in for it wherever only leverages are asked (``TrustedCorrection``).

    Parameters
    ----------
    gram : RunningGram
        The Gram matrix, as it is now (later rows do not reach the sketch).
    size : int
        k, the sketch's rows (>= 1).
    rng : numpy.random.Generator
        Draws S.
    """

    def __init__(self, gram: RunningGram, size: int = 128, rng: np.random.Generator | None = None):
        if size < 1:
            raise ValueError(f"size must be >= 1, got {size}")
        rng = np.random.default_rng(0) if rng is None else rng
        self.parameterization = gram.parameterization
        self.num_samples, self.num_design = gram.num_samples, gram.num_design
        factor = gram._cached("cholesky", gram._cholesky)
        sketch = rng.standard_normal((size, gram.num_design))
        # M = S L^-1, from L^T M^T = S^T.
        self._matrix = scipy.linalg.solve_triangular(
            factor, sketch.T, lower=True, trans="T", check_finite=False
        ).T / np.sqrt(size)

    def leverage(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The estimated h(x_i, v_i) at N points, shape (N,)."""
        x, v = paired_samples(x, v)
        z = finite_design(self.parameterization, x, v, 0) @ self._matrix.T
        return np.einsum("ij,ij->i", z, z)
