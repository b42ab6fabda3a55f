"""Name the (near-)dependencies of a Gram matrix: which functions the others reproduce.

Eigenvectors of a repeated or nearly repeated small eigenvalue are an arbitrary rotation of
the near-null space, so they do not say which functions to drop. A Cholesky factorisation
in the design's own order (constant and low degrees first, beta's block before alpha's,
input channel 1 before 2) instead skips every function that the earlier kept ones
reproduce: each skipped function is one dependency, written in terms of the earlier ones.
Where those are independent the expression is unique, so an exact identity comes out as
itself (``(cos x)^2 ~ 1 - (sin x)^2``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class NearDependency:
    """One (near-)linear dependency among the design's functions, on the samples.

    On the samples, ``pivot ~ sum_k coefficient_k f_k``, each f_k scaled to the pivot's
    RMS: the pivot is reproduced by the others, and removing it (one function per
    dependency) removes the dependency.

    Attributes
    ----------
    pivot : str
        The function that the others reproduce (a candidate to drop).
    terms : tuple of (str, float)
        The other functions taking part, largest share first (at most ten), with their
        coefficients in units of the pivot's RMS.
    num_functions : int
        How many functions besides the pivot carry 99 % of the combination's weight.
    relative_residual : float
        RMS of the combination over RMS of the pivot: how nearly the others reproduce it
        (``nan`` when the pivot itself vanishes on the samples).
    curvature : float
        c^T G c / c^T c for the combination's coefficients c: the Gram matrix's
        eigenvalue-like size along it (0 for an exact dependency, up to round-off).
    """

    pivot: str
    terms: tuple[tuple[str, float], ...]
    num_functions: int
    relative_residual: float
    curvature: float

    def describe(self) -> str:
        """One line in words: ``pivot ~ +1.63 [1] -0.993 [(sin x[0])^2] ...``."""
        if not math.isfinite(self.relative_residual):
            return f"{self.pivot} vanishes on every sample (it is never excited)"
        shown = " ".join(f"{c:+.3g} [{name}]" for name, c in self.terms[:6])
        more = " ..." if self.num_functions > 6 else ""
        return (
            f"{self.pivot} ~ {shown}{more} ({self.num_functions} other function(s) take "
            f"part; relative RMS error {self.relative_residual:.2g})"
        )

    def to_dict(self) -> dict:
        return {
            "pivot": self.pivot,
            "terms": [[name, c] for name, c in self.terms],
            "num_functions": self.num_functions,
            "relative_residual": self.relative_residual,
            "curvature": self.curvature,
        }


def name_dependencies(
    gram: np.ndarray,
    relative_threshold: float,
    max_count: int,
    names: list[str],
    short_names: list[str],
    tolerance: float,
) -> tuple[int, tuple[NearDependency, ...]]:
    """The functions that earlier ones reproduce, in the order of the Gram matrix.

    Parameters
    ----------
    gram : (D, D) array
    relative_threshold : float
        A function whose mean square left unexplained by the earlier kept ones is at most
        this fraction of its own is dependent.
    max_count : int
        Name at most this many (the first).
    names, short_names : list of str
        Each function's name for the pivot and for the terms.
    tolerance : float
        A function with mean square at or below it vanishes on the samples.

    Returns
    -------
    (int, tuple of NearDependency)
        How many functions are dependent, and the first ``max_count`` of them, named.
    """
    D = len(gram)
    diagonal = np.diag(gram).copy()
    factor, keep, residuals = _cholesky_skipping(gram, diagonal, relative_threshold, tolerance)
    dependent = np.flatnonzero(~keep)
    dependencies: list[NearDependency] = []
    for k in dependent[:max_count]:
        if diagonal[k] <= tolerance:
            dependencies.append(NearDependency(names[k], (), 0, math.nan, 0.0))
            continue
        kept = np.flatnonzero(keep[:k])
        y = factor[k, kept]  # the pivot's row of the factor: its coordinates in the kept ones
        coefficients = scipy.linalg.solve_triangular(
            factor[np.ix_(kept, kept)].T, y, lower=False, check_finite=False
        )
        rms = np.sqrt(np.maximum(diagonal[kept], 0.0))
        share = coefficients * rms / math.sqrt(diagonal[k])  # f_k ~ sum share_j f_j rms_k/rms_j
        order = np.argsort(-np.abs(share))
        weight = share[order] ** 2
        carried = int(np.searchsorted(np.cumsum(weight), 0.99 * weight.sum()) + 1)
        terms = tuple((short_names[kept[j]], float(share[j])) for j in order[: min(10, carried)])
        combination = np.zeros(D)
        combination[k] = 1.0
        combination[kept] = -coefficients
        curvature = float(combination @ gram @ combination) / float(combination @ combination)
        dependencies.append(
            NearDependency(
                names[k],
                terms,
                carried,
                math.sqrt(max(residuals[k], 0.0) / diagonal[k]),
                curvature,
            )
        )
    count = int(dependent.size)
    return count, tuple(dependencies)


#: Columns factorised together before the rest of the matrix is updated (one matrix
#: product per block instead of one triangular solve per column).
_BLOCK = 128


def _cholesky_skipping(
    gram: np.ndarray, diagonal: np.ndarray, relative_threshold: float, tolerance: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cholesky factor of ``gram`` in its own order, skipping each function that the kept
    earlier ones reproduce: blocked and right-looking, so the work is matrix products.

    Function k is kept when its mean square exceeds ``tolerance`` and the part of it the
    earlier kept functions leave unexplained (the residual, its Schur complement) exceeds
    ``relative_threshold`` times its mean square.

    Returns
    -------
    (factor, keep, residuals)
        The lower-triangular factor, whose column k is zero for a skipped function (so
        row k, restricted to the kept columns before k, gives k's coordinates in them); the
        kept mask; each function's residual when it was reached.
    """
    D = len(gram)
    schur = np.array(gram, dtype=float, order="F")  # updated by the kept columns so far
    factor = np.zeros((D, D), order="F")
    keep = np.zeros(D, dtype=bool)
    residuals = np.zeros(D)
    for start in range(0, D, _BLOCK):
        stop = min(start + _BLOCK, D)
        for k in range(start, stop):
            residual = residuals[k] = schur[k, k]
            if not (diagonal[k] > tolerance and residual > relative_threshold * diagonal[k]):
                continue
            keep[k] = True
            column = schur[k:, k] / math.sqrt(residual)
            factor[k:, k] = column
            # The rest of this block's columns, on every row below k.
            schur[k + 1 :, k + 1 : stop] -= np.outer(column[1:], column[1 : stop - k])
        kept = np.flatnonzero(keep[start:stop]) + start
        if kept.size and stop < D:
            below = factor[stop:, kept]
            schur[stop:, stop:] -= below @ below.T
    return factor, keep, residuals
