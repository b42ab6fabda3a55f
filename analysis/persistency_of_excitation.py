"""Persistency of excitation: is the learning problem strongly convex for these data?

For a correction linear in theta, u_hat_theta = u_m + Psi(x, v) theta, and the loss of the
continuous problem P is a quadratic in theta whose Hessian is 2 W with
W = E[Psi^T A_p^T A_p Psi] (Lemma 2 of the paper and its proof). With A_p invertible on D,
W is positive definite exactly when the Gram matrix G = E[psi psi^T] of the design vector
psi(x, v) = (phi(x), phi(x) v_1, ..., phi(x) v_q) is: the basis is excited by X and V.

The reports here give, for G (from samples of X x V or from logged transitions) or for W
(with a model's A_p): the spectrum, the numerical rank with its tolerance, the condition
numbers, a verdict, the near-dependencies named by basis function, design block and input
channel, and the spread of all of it over bootstrap resamples of the samples.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from fbl_drake.analysis.continuous_problem import (
    CHUNK_ROWS,
    PlantSamples,
    check_linear,
    finite_design,
    loss_quadratic,
    paired_samples,
)
from fbl_drake.analysis.design_names import design_names, parameter_names
from fbl_drake.analysis.gram_bootstrap import BootstrapSpread, bootstrap_spread, rank_figures
from fbl_drake.analysis.near_dependencies import NearDependency, name_dependencies
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.rollout_batch import RolloutBatch
from fbl_drake.learning.rollout_requests import sample_unit_ball
from fbl_drake.plants.plant_factory import StateBox

#: Directions with eigenvalue below max eigenvalue / this count as near-dependencies.
DEFAULT_CONDITION_LIMIT = 1e10
#: The bootstrap keeps one matrix sum per block of samples and stacks them once: at most
#: this many bytes for those 2 x num_blocks matrices (W of the quadrotor's degree-3 basis,
#: 7,280 x 7,280, would take 15.8 GiB with 20 blocks).
MAX_BOOTSTRAP_BYTES = 4 * 2**30

_TOLERANCE_REASON = (
    "eigenvalues at or below rtol * lambda_max count as zero, rtol = dimension * machine "
    "epsilon = {rtol:.3g} (numpy.linalg.matrix_rank's default): the Gram matrix is formed "
    "in double precision, so rounding moves each eigenvalue by up to about that much times "
    "lambda_max and one below it cannot be told from zero; the loss, whose Hessian it is, "
    "has no measurable curvature along it either"
)
_GIVEN_TOLERANCE_REASON = (
    "eigenvalues at or below rtol * lambda_max count as zero, rtol = {rtol:.3g} as given by "
    "the caller (the double-precision floor would be {floor:.3g})"
)


@dataclass(frozen=True, eq=False)
class ExcitationReport:
    """The spectrum of a Gram matrix of the design: G = E[psi psi^T] (one output's block,
    shared by all outputs) or W = E[Psi^T A_p^T A_p Psi] (all of theta).

    Attributes
    ----------
    num_samples : int
        Samples the expectation was estimated from.
    dimension : int
        Size of the matrix: K (1 + q) for G, q K (1 + q) for W.
    rank : int
        Numerical rank at tolerance ``tolerance``.
    min_eigenvalue, max_eigenvalue : float
        Extreme eigenvalues.
    condition_number : float
        max / min eigenvalue (inf when the rank is deficient).
    range_condition_number : float
        max eigenvalue / the smallest one above ``tolerance``: the conditioning on the
        numerical range (finite unless the matrix is zero).
    tolerance : float
        Eigenvalues at or below it count as zero (``rtol * max_eigenvalue``).
    rtol : float
        The relative tolerance.
    tolerance_reason : str
        Why that tolerance.
    eigenvalues : (dimension,) array
        The spectrum, ascending.
    matrix : str
        ``G`` or ``W``.
    condition_limit : float
        Directions with eigenvalue below max eigenvalue / condition_limit are reported as
        near-dependencies.
    num_near_dependencies : int
        How many eigenvalues fall below max(tolerance, max eigenvalue / condition_limit).
    num_dependent_functions : int
        How many functions, taken in the design's order, the earlier ones reproduce to a
        mean square at most ``dependency_threshold`` of their own (for exact dependencies
        this equals the rank deficiency).
    dependency_threshold : float
        max(rtol, 1 / condition_limit), loosened by decades (up to 1e-2) until at least
        as many functions are named as the rank lacks.
    dependencies : tuple of NearDependency
        The first of those functions (at most ``max_dependencies`` of the call), each
        written in terms of earlier ones.
    bootstrap : BootstrapSpread or None
        The sampling error, when resamples were asked for.
    """

    num_samples: int
    dimension: int
    rank: int
    min_eigenvalue: float
    max_eigenvalue: float
    condition_number: float
    range_condition_number: float
    tolerance: float
    rtol: float = math.nan
    tolerance_reason: str = ""
    eigenvalues: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    matrix: str = "G"
    condition_limit: float = DEFAULT_CONDITION_LIMIT
    num_near_dependencies: int = 0
    num_dependent_functions: int = 0
    dependency_threshold: float = math.nan
    dependencies: tuple[NearDependency, ...] = ()
    bootstrap: BootstrapSpread | None = None

    @property
    def persistently_exciting(self) -> bool:
        """True when the matrix has full numerical rank: strongly convex on these data."""
        return self.rank == self.dimension

    @property
    def verdict(self) -> str:
        """The strong-convexity verdict in one sentence, with its caveats."""
        name = "G = E[psi psi^T]" if self.matrix == "G" else "W = E[Psi^T A_p^T A_p Psi]"
        deficiency = self.dimension - self.rank
        if deficiency:
            text = (
                f"convex but not strongly convex: {name} has numerical rank {self.rank} of "
                f"{self.dimension}, so the loss is flat along {deficiency} direction(s) and "
                "its minimiser is not unique"
            )
        elif self.condition_number > self.condition_limit:
            text = (
                f"strongly convex in exact arithmetic but ill-conditioned: {name} has full "
                f"rank with condition number {self.condition_number:.3g} > "
                f"{self.condition_limit:.3g}; {self.num_near_dependencies} direction(s) are "
                "nearly flat, so gradient methods crawl along them and fits lean on a ridge"
            )
        else:
            text = (
                f"strongly convex: {name} is positive definite, condition number "
                f"{self.condition_number:.3g}"
            )
        if self.matrix == "G":
            text += " (for W the same holds where A_p is invertible)"
        if self.num_samples < self.dimension:
            text += (
                f"; only {self.num_samples} samples for dimension {self.dimension}: the "
                "sample matrix cannot have full rank, draw more"
            )
        spread = self.bootstrap
        if spread is not None and spread.rank_range[0] != spread.rank_range[1]:
            text += (
                f"; the rank varies over bootstrap resamples ({spread.rank_range[0]}.."
                f"{spread.rank_range[1]}): eigenvalues sit at the tolerance, so the number "
                "of flat directions is uncertain by that much"
            )
        return text

    def figures(self, prefix: str = "gram") -> dict[str, float | int]:
        """The report's figures as ``{prefix}_{name}: value`` (for printing and JSON)."""
        figures: dict[str, float | int] = {
            "num_samples": self.num_samples,
            "dimension": self.dimension,
            "rank": self.rank,
            "lambda_min": self.min_eigenvalue,
            "lambda_max": self.max_eigenvalue,
            "condition": self.condition_number,
            "condition_range": self.range_condition_number,
            "rtol": self.rtol,
            "tolerance": self.tolerance,
            "near_dependencies": self.num_near_dependencies,
            "dependent_functions": self.num_dependent_functions,
            "dependency_threshold": self.dependency_threshold,
        }
        spread = self.bootstrap
        if spread is not None:
            figures |= {
                "bootstrap_resamples": spread.num_resamples,
                "bootstrap_rank_min": spread.rank_range[0],
                "bootstrap_rank_max": spread.rank_range[1],
                "bootstrap_lambda_min_p05": spread.min_eigenvalue_interval[0],
                "bootstrap_lambda_min_p95": spread.min_eigenvalue_interval[1],
                "bootstrap_condition_range_p05": spread.range_condition_number_interval[0],
                "bootstrap_condition_range_p95": spread.range_condition_number_interval[1],
            }
        return {f"{prefix}_{name}" if prefix else name: value for name, value in figures.items()}

    def describe(self) -> str:
        """The report as text: verdict, figures, tolerance and the named dependencies."""
        lines = [f"{self.matrix}: {self.verdict}."]
        lines.append(
            f"  {self.num_samples} samples, dimension {self.dimension}, rank {self.rank}; "
            f"lambda_min {self.min_eigenvalue:.3g}, lambda_max {self.max_eigenvalue:.3g}; "
            f"condition {self.condition_number:.3g} (on the range: "
            f"{self.range_condition_number:.3g})"
        )
        lines.append(f"  tolerance {self.tolerance:.3g}: {self.tolerance_reason}")
        spread = self.bootstrap
        if spread is not None:
            lo, hi = spread.min_eigenvalue_interval
            clo, chi = spread.range_condition_number_interval
            lines.append(
                f"  sampling error over {spread.num_resamples} bootstrap resamples of "
                f"{spread.num_blocks} blocks: rank {spread.rank_range[0]}..{spread.rank_range[1]}, "
                f"lambda_min {lo:.3g}..{hi:.3g}, condition on the range {clo:.3g}..{chi:.3g} "
                "(5-95 %)"
            )
        if self.num_near_dependencies or self.num_dependent_functions:
            lines.append(
                f"  {self.num_near_dependencies} eigenvalue(s) below max(tolerance, "
                f"lambda_max / {self.condition_limit:.3g}); taken in the design's order, "
                f"{self.num_dependent_functions} function(s) are reproduced by earlier ones "
                f"to a relative RMS error <= {math.sqrt(self.dependency_threshold):.2g} "
                "(each shown as a combination of them, coefficients in units of its RMS)"
                + (":" if self.dependencies else ".")
            )
            lines += [f"    - {d.describe()}" for d in self.dependencies]
            hidden = self.num_dependent_functions - len(self.dependencies)
            if hidden > 0:
                lines.append(f"    ... and {hidden} more (raise max_dependencies to list them)")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """Plain data (for JSON; non-finite numbers are left to the writer)."""
        return {
            "matrix": self.matrix,
            "verdict": self.verdict,
            "strongly_convex": self.persistently_exciting,
            **self.figures(prefix=""),
            "tolerance_reason": self.tolerance_reason,
            "condition_limit": self.condition_limit,
            "eigenvalues": [float(e) for e in self.eigenvalues],
            "dependencies": [d.to_dict() for d in self.dependencies],
            "bootstrap": None if self.bootstrap is None else self.bootstrap.to_dict(),
        }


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
        If ``x`` and ``v`` hold different numbers of samples or none, or the design is
        not finite at some sample.

    Examples
    --------
    >>> design_gram(correction, x, v).shape  # doctest: +SKIP
    (450, 450)
    """
    x, v = _check_samples(parameterization, x, v)
    sums, counts = _design_block_sums(parameterization, x, v, num_blocks=1)
    return sums[0] / counts[0]


def excitation_report(
    parameterization: LinearCorrection,
    x: np.ndarray,
    v: np.ndarray,
    rtol: float | None = None,
    *,
    num_bootstrap: int = 0,
    num_blocks: int = 20,
    rng: np.random.Generator | None = None,
    condition_limit: float = DEFAULT_CONDITION_LIMIT,
    max_dependencies: int = 20,
    state_names: Sequence[str] | None = None,
) -> ExcitationReport:
    """Rank, conditioning and named near-dependencies of G = E[psi psi^T] on (x_i, v_i).

    Parameters
    ----------
    parameterization : LinearCorrection
    x : (N, n) array
        States, in the order they were collected (blocks of the bootstrap are contiguous).
    v : (N, q) array
        Virtual inputs.
    rtol : float, optional
        Relative tolerance of the rank: eigenvalues <= rtol * max eigenvalue are zero.
        Default: dimension times machine epsilon, as ``numpy.linalg.matrix_rank``.
    num_bootstrap : int
        Bootstrap resamples for the sampling error (0: none).
    num_blocks : int
        Blocks the samples are cut into for the bootstrap (>= 2).
    rng : numpy.random.Generator, optional
        Draws the resamples; required when ``num_bootstrap`` > 0.
    condition_limit : float
        Directions below max eigenvalue / condition_limit are near-dependencies.
    max_dependencies : int
        At most this many dependent functions are named (the first in the design's order).
    state_names : sequence of str, optional
        Names of the states in the named dependencies (default ``x[i]``).

    Returns
    -------
    ExcitationReport

    Raises
    ------
    ValueError
        For mismatched or empty samples, a non-finite design, or bad settings.

    Examples
    --------
    >>> report = excitation_report(correction, x, v)  # doctest: +SKIP
    >>> report.persistently_exciting  # doctest: +SKIP
    True
    >>> print(report.describe())  # doctest: +SKIP
    """
    x, v = _check_samples(parameterization, x, v)
    settings = _ReportSettings(
        rtol, num_bootstrap, num_blocks, rng, condition_limit, max_dependencies, state_names
    )
    return _gram_report(
        parameterization,
        "G",
        len(x),
        lambda num: _design_block_sums(parameterization, x, v, num),
        settings,
    )


def weighted_excitation_report(
    parameterization: LinearCorrection,
    samples: PlantSamples,
    rtol: float | None = None,
    *,
    num_bootstrap: int = 0,
    num_blocks: int = 20,
    rng: np.random.Generator | None = None,
    condition_limit: float = DEFAULT_CONDITION_LIMIT,
    max_dependencies: int = 20,
    state_names: Sequence[str] | None = None,
) -> ExcitationReport:
    """The report of W = E[Psi^T A_p^T A_p Psi], the Hessian / 2 of the loss of P.

    With Delta u = Psi theta, Psi = I_m (x) psi^T (theta stored input by input), W has
    blocks W_ij = E[(A_p^T A_p)_ij psi psi^T]; its dependencies are named by the input
    channel of the correction (``du1: ...``) as well.

    Parameters
    ----------
    parameterization : LinearCorrection
    samples : PlantSamples
        (x, v) with A_p of a model (:func:`~fbl_drake.analysis.continuous_problem.sample_plant`).
    rtol, num_bootstrap, num_blocks, rng, condition_limit, max_dependencies, state_names
        As :func:`excitation_report`.

    Returns
    -------
    ExcitationReport
        With ``matrix == "W"`` and dimension m K (1 + q) (m = q for a square plant).

    Raises
    ------
    ValueError
        As :func:`excitation_report`.

    Examples
    --------
    >>> samples = sample_plant(problem, np.random.default_rng(0), 10_000)  # doctest: +SKIP
    >>> weighted_excitation_report(problem.parameterization, samples).rank  # doctest: +SKIP
    """
    x, v = _check_samples(parameterization, samples.x, samples.v)
    settings = _ReportSettings(
        rtol, num_bootstrap, num_blocks, rng, condition_limit, max_dependencies, state_names
    )
    return _gram_report(
        parameterization,
        "W",
        len(x),
        lambda num: _weighted_block_sums(parameterization, samples, num),
        settings,
    )


def weighted_gram(parameterization: LinearCorrection, samples: PlantSamples) -> np.ndarray:
    """W = (1/N) sum Psi_i^T A_p,i^T A_p,i Psi_i, shape (m K (1 + q), m K (1 + q)).

    Parameters
    ----------
    parameterization : LinearCorrection
    samples : PlantSamples

    Returns
    -------
    array

    Raises
    ------
    ValueError
        If the design is not finite at some sample.
    """
    _check_samples(parameterization, samples.x, samples.v)
    return loss_quadratic(parameterization, samples).W


def excitation_of_distribution(
    parameterization: LinearCorrection,
    state_box: StateBox,
    num_samples: int,
    rng: np.random.Generator,
    rtol: float | None = None,
    v_radius: float = 1.0,
    **options,
) -> ExcitationReport:
    """The report of G for x ~ X (uniform on ``state_box``) and v uniform on the ball of
    radius ``v_radius`` (V; the problem's ``virtual_input_radius``).

    Parameters
    ----------
    parameterization : LinearCorrection
    state_box : StateBox
        The distribution X.
    num_samples : int
    rng : numpy.random.Generator
        Draws the samples (and the bootstrap resamples, if asked for).
    rtol : float, optional
    v_radius : float, optional
        The radius of V (default 1, the unit ball).
    **options
        Passed to :func:`excitation_report` (``num_bootstrap``, ``state_names``, ...).

    Returns
    -------
    ExcitationReport

    Raises
    ------
    ValueError
        As :func:`excitation_report`, or if ``num_samples`` < 1.
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    x = state_box.sample(rng, num_samples)
    v = v_radius * sample_unit_ball(rng, (num_samples,), parameterization.num_outputs)
    options.setdefault("rng", rng)
    return excitation_report(parameterization, x, v, rtol, **options)


def excitation_of_batch(
    parameterization: LinearCorrection, batch: RolloutBatch, rtol: float | None = None, **options
) -> ExcitationReport:
    """The report of G for the logged transitions (x_k, v_k) of a rollout batch.

    Parameters
    ----------
    parameterization : LinearCorrection
    batch : RolloutBatch
        Only its valid transitions count.
    rtol : float, optional
    **options
        Passed to :func:`excitation_report`.

    Returns
    -------
    ExcitationReport

    Raises
    ------
    ValueError
        If the batch holds no valid transition (and as :func:`excitation_report`).
    """
    t = batch.transitions()
    return excitation_report(parameterization, t["x"], t["v"], rtol, **options)


# Internals --------------------------------------------------------------------------------


def _check_samples(
    parameterization: LinearCorrection, x: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    check_linear(parameterization, parameterization.num_inputs)
    return paired_samples(x, v)


def _check_bootstrap(
    num_bootstrap: int,
    num_blocks: int,
    rng: np.random.Generator | None,
    num_samples: int,
    dimension: int,
) -> None:
    if num_bootstrap < 0:
        raise ValueError(f"num_bootstrap must be >= 0, got {num_bootstrap}")
    if num_bootstrap == 0:
        return
    if rng is None:
        raise ValueError("num_bootstrap > 0 needs rng, a seeded numpy.random.Generator")
    if not 2 <= num_blocks <= num_samples:
        raise ValueError(
            f"num_blocks must be in [2, number of samples = {num_samples}], got {num_blocks}"
        )
    needed = 2 * num_blocks * dimension**2 * np.dtype(float).itemsize
    if needed > MAX_BOOTSTRAP_BYTES:
        raise ValueError(
            f"the bootstrap of a {dimension} x {dimension} matrix over {num_blocks} blocks "
            f"needs {needed / 2**30:.1f} GiB for its block sums, more than the "
            f"{MAX_BOOTSTRAP_BYTES / 2**30:g} GiB allowed (MAX_BOOTSTRAP_BYTES): set "
            "num_bootstrap=0 (analyse gram --bootstrap 0), fewer blocks, or a smaller basis"
        )


def _blocks(num_samples: int, num_blocks: int) -> list[slice]:
    edges = np.linspace(0, num_samples, num_blocks + 1).round().astype(int)
    return [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _chunks(rows: slice) -> Iterator[slice]:
    for start in range(rows.start, rows.stop, CHUNK_ROWS):
        yield slice(start, min(start + CHUNK_ROWS, rows.stop))


#: Per block of samples, the sum of the block's matrix terms and the block's count.
BlockSums = tuple[list[np.ndarray], list[int]]


def _design_block_sums(
    parameterization: LinearCorrection, x: np.ndarray, v: np.ndarray, num_blocks: int
) -> BlockSums:
    """Per block of samples, sum psi psi^T (evaluated in chunks) and the block's count."""
    sums, counts = [], []
    D = parameterization.num_design
    for rows in _blocks(len(x), num_blocks):
        upper = np.zeros((D, D), order="F")
        for chunk in _chunks(rows):
            psi = finite_design(parameterization, x[chunk], v[chunk], chunk.start)
            upper = add_outer_products(upper, psi)
        sums.append(symmetric_from_upper(upper))
        counts.append(rows.stop - rows.start)
    return sums, counts


def add_outer_products(upper: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``upper`` + rows^T rows in its upper triangle (BLAS dsyrk: half the work of
    rows.T @ rows); the lower triangle is left as it was.

    Parameters
    ----------
    upper : (D, D) array, Fortran order
        The running sum (updated in place when its layout allows).
    rows : (N, D) array

    Returns
    -------
    (D, D) array
        The sum; read it through :func:`symmetric_from_upper`.
    """
    return scipy.linalg.blas.dsyrk(1.0, rows.T, beta=1.0, c=upper, trans=0, overwrite_c=True)


def symmetric_from_upper(upper: np.ndarray) -> np.ndarray:
    """The symmetric matrix whose upper triangle is ``upper``'s."""
    return np.triu(upper) + np.triu(upper, 1).T


def _weighted_block_sums(
    parameterization: LinearCorrection, samples: PlantSamples, num_blocks: int
) -> BlockSums:
    """Per block of samples, N_block * W of the block and the block's count N_block."""
    sums, counts = [], []
    for rows in _blocks(samples.num_samples, num_blocks):
        quadratic = loss_quadratic(parameterization, samples.subset(rows))
        sums.append(quadratic.W * quadratic.num_samples)
        counts.append(rows.stop - rows.start)
    return sums, counts


@dataclass(frozen=True)
class _ReportSettings:
    """The settings :func:`excitation_report` and :func:`weighted_excitation_report` share
    (checked here, except the bootstrap's, which need the matrix's dimension)."""

    rtol: float | None
    num_bootstrap: int
    num_blocks: int
    rng: np.random.Generator | None
    condition_limit: float
    max_dependencies: int
    state_names: Sequence[str] | None

    def __post_init__(self) -> None:
        condition_limit, rtol = self.condition_limit, self.rtol
        if not (math.isfinite(condition_limit) and condition_limit > 1):
            raise ValueError(f"condition_limit must be finite and > 1, got {condition_limit}")
        if self.max_dependencies < 0:
            raise ValueError(f"max_dependencies must be >= 0, got {self.max_dependencies}")
        if rtol is not None and not (math.isfinite(rtol) and 0 <= rtol < 1):
            raise ValueError(f"rtol must be in [0, 1), got {rtol}")


def _gram_report(
    parameterization: LinearCorrection,
    matrix: str,
    num_samples: int,
    block_sums: Callable[[int], BlockSums],
    settings: _ReportSettings,
) -> ExcitationReport:
    """The report of G (``matrix="G"``, named by design entry) or W (by parameter), from
    ``block_sums(number of blocks)``: one block, or ``num_blocks`` for the bootstrap."""
    dimension = parameterization.num_design
    if matrix == "W":
        dimension *= parameterization.num_inputs
    num_bootstrap, rng = settings.num_bootstrap, settings.rng
    _check_bootstrap(num_bootstrap, settings.num_blocks, rng, num_samples, dimension)
    namer = design_names if matrix == "G" else parameter_names
    names = namer(parameterization, settings.state_names, detail=True)
    short_names = namer(parameterization, settings.state_names)
    sums, counts = block_sums(settings.num_blocks if num_bootstrap else 1)
    gram = sum(sums) / num_samples
    rtol, reason = relative_tolerance(settings.rtol, len(gram))
    eigenvalues = np.linalg.eigvalsh(gram)
    rank, tolerance, condition, range_condition = rank_figures(eigenvalues, rtol)
    condition_limit = settings.condition_limit
    threshold = max(tolerance, float(eigenvalues[-1]) / condition_limit)
    dependent, dependencies, relative_threshold = _named_dependencies(
        gram, rank, tolerance, rtol, settings, names, short_names
    )
    bootstrap = None
    if num_bootstrap:
        bootstrap = bootstrap_spread(sums, counts, rtol, num_bootstrap, rng)
    return ExcitationReport(
        num_samples=num_samples,
        dimension=len(gram),
        rank=rank,
        min_eigenvalue=float(eigenvalues[0]),
        max_eigenvalue=float(eigenvalues[-1]),
        condition_number=condition,
        range_condition_number=range_condition,
        tolerance=float(tolerance),
        rtol=rtol,
        tolerance_reason=reason,
        eigenvalues=eigenvalues,
        matrix=matrix,
        condition_limit=float(condition_limit),
        num_near_dependencies=int(np.sum(eigenvalues <= threshold)),
        num_dependent_functions=dependent,
        dependency_threshold=relative_threshold,
        dependencies=dependencies,
        bootstrap=bootstrap,
    )


def relative_tolerance(rtol: float | None, dimension: int) -> tuple[float, str]:
    """The rank's relative tolerance (default: the double-precision floor) and why.

    Parameters
    ----------
    rtol : float or None
        A tolerance the caller gives, or None for dimension * machine epsilon.
    dimension : int
        The matrix's size.

    Returns
    -------
    (float, str)
        The relative tolerance and the sentence saying why.
    """
    floor = dimension * np.finfo(float).eps
    if rtol is None:
        return floor, _TOLERANCE_REASON.format(rtol=floor)
    rtol = float(rtol)
    return rtol, _GIVEN_TOLERANCE_REASON.format(rtol=rtol, floor=floor)


def _named_dependencies(
    gram: np.ndarray,
    rank: int,
    tolerance: float,
    rtol: float,
    settings: _ReportSettings,
    names: list[str],
    short_names: list[str],
) -> tuple[int, tuple[NearDependency, ...], float]:
    """The dependent functions, the first of them named, and the relative threshold used.

    Names at least as many dependent functions as the rank lacks: starts at the
    near-dependency level and loosens by decades (up to 1e-2) until they account for it.
    """
    relative_threshold = max(rtol, 1.0 / settings.condition_limit)
    while True:
        dependent, dependencies = name_dependencies(
            gram, relative_threshold, settings.max_dependencies, names, short_names, tolerance
        )
        if dependent >= len(gram) - rank or relative_threshold >= 1e-2:
            return dependent, dependencies, relative_threshold
        relative_threshold *= 10.0
