"""The sampling error of a Gram report: its spectrum over bootstrap resamples of the data.

The samples are cut into contiguous blocks whose Gram sums are kept; a resample draws as
many blocks with replacement and sums theirs, so each resample costs one weighted sum and
one eigendecomposition, not a pass over the data. Contiguous blocks keep consecutive
transitions of a rollout together, so the spread also holds for correlated logged data.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def rank_figures(eigenvalues: np.ndarray, rtol: float) -> tuple[int, float, float, float]:
    """Rank and conditioning of a symmetric matrix from its ascending eigenvalues.

    Parameters
    ----------
    eigenvalues : (D,) array
        Ascending.
    rtol : float
        Eigenvalues at or below rtol * the largest count as zero.

    Returns
    -------
    (int, float, float, float)
        Rank, tolerance, condition number (inf when rank-deficient) and the condition
        number on the numerical range (largest over the smallest one kept).
    """
    top = float(eigenvalues[-1])
    tolerance = rtol * top
    rank = int(np.sum(eigenvalues > tolerance))
    low = float(eigenvalues[0])
    condition = top / low if low > tolerance else math.inf
    smallest_kept = float(eigenvalues[len(eigenvalues) - rank]) if rank else math.nan
    range_condition = top / smallest_kept if rank else math.inf
    return rank, tolerance, condition, range_condition


@dataclass(frozen=True, eq=False)
class BootstrapSpread:
    """How the spectrum varies over resamples of the data: the sampling error of a report.

    The samples are cut into ``num_blocks`` contiguous blocks (consecutive transitions of a
    rollout stay together, so the spread also holds for correlated logged data); each
    resample draws that many blocks with replacement.

    Attributes
    ----------
    num_resamples, num_blocks : int
    rank_range : (int, int)
        Smallest and largest numerical rank over the resamples.
    min_eigenvalue_interval, condition_number_interval, range_condition_number_interval :
        (float, float)
        5 % and 95 % quantiles over the resamples.
    eigenvalue_bands : (2, dimension) array
        5 % and 95 % quantiles of each eigenvalue (ascending order).
    """

    num_resamples: int
    num_blocks: int
    rank_range: tuple[int, int]
    min_eigenvalue_interval: tuple[float, float]
    condition_number_interval: tuple[float, float]
    range_condition_number_interval: tuple[float, float]
    eigenvalue_bands: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        return {
            "num_resamples": self.num_resamples,
            "num_blocks": self.num_blocks,
            "rank_range": list(self.rank_range),
            "min_eigenvalue_interval": list(self.min_eigenvalue_interval),
            "condition_number_interval": list(self.condition_number_interval),
            "range_condition_number_interval": list(self.range_condition_number_interval),
        }


def bootstrap_spread(
    sums: list[np.ndarray],
    counts: list[int],
    rtol: float,
    num_resamples: int,
    rng: np.random.Generator,
) -> BootstrapSpread:
    """The spectrum over ``num_resamples`` resamples of blocks.

    Parameters
    ----------
    sums : list of (D, D) arrays
        Each block's sum of outer products.
    counts : list of int
        Each block's number of samples.
    rtol : float
        The relative rank tolerance of the report.
    num_resamples : int
    rng : numpy.random.Generator
        Draws the resamples.

    Returns
    -------
    BootstrapSpread
    """
    M = len(sums)
    stacked = np.stack(sums)
    counts_ = np.asarray(counts, float)
    spectra, ranks, lows, conditions, range_conditions = [], [], [], [], []
    for _ in range(num_resamples):
        weights = rng.multinomial(M, np.full(M, 1.0 / M)).astype(float)
        gram = np.tensordot(weights, stacked, axes=1) / (weights @ counts_)
        eigenvalues = np.linalg.eigvalsh(gram)
        rank, _, condition, range_condition = rank_figures(eigenvalues, rtol)
        spectra.append(eigenvalues)
        ranks.append(rank)
        lows.append(eigenvalues[0])
        conditions.append(condition)
        range_conditions.append(range_condition)

    def interval(values: list[float]) -> tuple[float, float]:
        lo, hi = np.quantile(np.asarray(values, float), [0.05, 0.95], method="inverted_cdf")
        return float(lo), float(hi)

    return BootstrapSpread(
        num_resamples=num_resamples,
        num_blocks=M,
        rank_range=(int(min(ranks)), int(max(ranks))),
        min_eigenvalue_interval=interval(lows),
        condition_number_interval=interval(conditions),
        range_condition_number_interval=interval(range_conditions),
        eigenvalue_bands=np.quantile(
            np.stack(spectra), [0.05, 0.95], axis=0, method="inverted_cdf"
        ),
    )
