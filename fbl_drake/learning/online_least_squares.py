"""Least squares learned as transitions arrive: each transition relabelled once, the normal
equations updated in blocks, a candidate law proposed every ``update_every`` transitions
and taken only if it beats the law in use on the most recent ones, and the coverage of
what was learned from, for trusting the correction and for choosing where to go next."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.recursive_least_squares import RecursiveLeastSquares, RidgeFit

#: Relative regularisation of G_eps = G + eps I behind the coverage (``RunningGram``'s).
COVERAGE_RIDGE = 1e-8
#: Rows of the leverage sketch (``Coverage.sketch``).
SKETCH_SIZE = 128


def log_det_gain(z: np.ndarray) -> float:
    """log det(I_k + Z Z^T) of k rows Z (one k x k Cholesky): the D-optimal gain of
    candidate rows Psi once whitened, Z = Psi W with G_eps^-1 = W W^T (the matrix
    determinant lemma)."""
    inner = np.eye(len(z)) + z @ z.T
    return 2.0 * float(np.sum(np.log(np.diag(np.linalg.cholesky(inner)))))


@dataclass(frozen=True)
class Coverage:
    """What the normal equations' Gram matrix G = sum psi(x_k, a_k) psi^T says at one moment.

    The leverage h(psi) = psi^T G_eps^-1 psi = ||W^T psi||^2, G_eps^-1 = W W^T (``factor``),
    and its estimate ||M psi||^2 from a sketch M = S W^T / sqrt(k) with S a k x p matrix of
    standard normal entries (unbiased, relative standard deviation sqrt(2 / k); k p
    multiply-adds a point instead of p^2: about 50 us for the arm at k = 128, what a
    robot's command can afford); and G's spectrum: its numerical rank at p * machine
    epsilon * lambda_max (the tolerance of ``excitation_report``), lambda_min and the
    condition on that range.

    ``leverage``, ``num_samples`` and ``num_design`` make it the coverage of a
    :class:`~fbl_drake.learning.recursive_least_squares.TrustedCorrection`.

    Attributes:
        parameterization: whose design psi(x, v) the rows are.
        factor: W, (p, p), lower triangular.
        sketch: M, (k, p).
        num_samples: rows behind G.
        rank, min_eigenvalue, condition: G's numerical rank, lambda_min on its range and
            lambda_max / that.
    """

    parameterization: object
    factor: np.ndarray
    sketch: np.ndarray
    num_samples: int
    rank: int
    min_eigenvalue: float
    condition: float

    @property
    def num_design(self) -> int:
        return len(self.factor)

    def leverage(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The sketch's estimate of h(x_i, v_i) at N points, shape (N,)."""
        z = self.parameterization.design(np.atleast_2d(x), np.atleast_2d(v)) @ self.sketch.T
        return np.einsum("ij,ij->i", z, z)

    def d_gain(self, design: np.ndarray) -> float:
        """log det(G_eps + Psi^T Psi) - log det(G_eps) of candidate rows Psi (k, p): the
        D-optimal gain, log det(I_k + Z Z^T) with Z = Psi W (the matrix determinant lemma)."""
        return log_det_gain(np.atleast_2d(design) @ self.factor)

    def sketched_d_gain(self, design: np.ndarray) -> float:
        """The D-optimal gain with Z = Psi M^T (the sketch) in place of Psi W: k rows cost
        k p 128 multiply-adds instead of k p^2 (3 ms instead of 60 for 48 rows of the
        arm's basis), with the sketch's error in each entry of Z Z^T."""
        return log_det_gain(np.atleast_2d(design) @ self.sketch.T)

    def figures(self) -> dict[str, float]:
        """``visited_rank``, ``visited_rank_deficit``, ``visited_lambda_min`` and
        ``visited_condition`` (on G's range), as a robot run's metrics name them."""
        return {
            "visited_rank": self.rank,
            "visited_rank_deficit": self.num_design - self.rank,
            "visited_lambda_min": self.min_eigenvalue,
            "visited_condition": self.condition,
        }


def coverage_of(
    parameterization,
    gram: np.ndarray,
    num_samples: int,
    rng: np.random.Generator,
    sketch_size: int = SKETCH_SIZE,
    ridge: float = COVERAGE_RIDGE,
) -> Coverage:
    """The :class:`Coverage` of a Gram matrix G of ``num_samples`` rows, with G_eps = G +
    eps I, eps = ``ridge`` * G's mean diagonal.

    Only numpy's LAPACK is used, which releases Python's global interpreter lock: a thread
    computing this (about 0.7 s for p = 1,968) does not stall a real-time loop beside it,
    whereas scipy's Cholesky and triangular solves hold the lock (measured: a 1 ms loop
    stalled 44 ms by one Cholesky of that size).
    """
    p = len(gram)
    eigenvalues = np.linalg.eigvalsh(gram)
    top = float(eigenvalues[-1])
    tolerance = p * np.finfo(float).eps * top
    rank = int(np.sum(eigenvalues > tolerance))
    low = float(eigenvalues[-rank]) if rank else math.nan
    mean_diagonal = float(np.trace(gram)) / p
    eps = ridge * (mean_diagonal if mean_diagonal > 0 else 1.0)
    inverse = np.linalg.inv(gram + eps * np.eye(p))
    factor = np.linalg.cholesky(0.5 * (inverse + inverse.T))
    sketch = rng.standard_normal((sketch_size, p)) @ factor.T / np.sqrt(sketch_size)
    condition = top / low if rank else math.inf
    return Coverage(parameterization, factor, sketch, int(num_samples), rank, low, condition)


@dataclass(frozen=True)
class UpdateRecord:
    """One proposal: at ``transitions`` learned from, the candidate's held-out RMS residual
    (input units, fitted without the most recent ``holdout`` transitions) against the law
    in use's on them, whether it was taken, and the ridge chosen."""

    transitions: int
    holdout: int
    candidate_rms: float
    current_rms: float
    accepted: bool
    ridge: float

    def as_dict(self) -> dict[str, float | int | bool]:
        return dict(self.__dict__)


class OnlineLeastSquares:
    """Least squares whose law changes as transitions arrive (the robot's collection calls
    it at every transition; an in-process learner can feed it batches).

    - :meth:`observe` relabels a transition (x_k, u_k, x_{k+1}) as ``LeastSquares`` does
      (a_k = Bbar^+ (xi_{k+1} - Abar xi_k), target u_k - u_m(x_k, a_k), design row
      psi(x_k, a_k)): about 30 us for the arm.
    - :meth:`absorb` adds the rows observed so far to the normal equations
      (:class:`RecursiveLeastSquares`: p^2 flops a row, in blocks).
    - :meth:`propose`, due every ``update_every`` transitions, fits the normal equations
      with the most recent ``holdout`` transitions held out to choose the ridge (the grid
      of ``LeastSquares``) and takes the fit only if its held-out RMS residual beats the
      law in use's on the same transitions (:func:`accept_update`).

    The calls that cost p^3 (:meth:`propose`, :func:`coverage_of`) use numpy's LAPACK, which
    runs without Python's global interpreter lock, so they can run in a thread beside a
    real-time loop; :meth:`observe` and :meth:`take_rows` belong to the loop's thread,
    :meth:`absorb` and :meth:`propose` to the other one.

    Args:
        problem: the learning problem (its nominal model relabels; its correction is
            linear in theta).
        update_every: transitions between proposals (>= 2).
        holdout: the most recent transitions a proposal is judged on (1 <= holdout <
            update_every).
        grid: the relative ridge weights tried.
        theta: the law in use's parameters (None: the nominal law, zeros).
    """

    def __init__(
        self,
        problem: LinearizationProblem,
        update_every: int,
        holdout: int,
        grid: np.ndarray,
        theta: np.ndarray | None = None,
    ):
        if update_every < 2 or not 1 <= holdout < update_every:
            raise ValueError(
                f"need update_every >= 2 and 1 <= holdout < update_every, got {update_every} "
                f"and {holdout}"
            )
        self.problem = problem
        par = problem.parameterization
        self.update_every, self.holdout = int(update_every), int(holdout)
        self.grid = np.asarray(grid, float)
        self.normal_equations = RecursiveLeastSquares(par.num_design, problem.num_inputs)
        self.theta = np.zeros(par.num_parameters) if theta is None else np.asarray(theta, float)
        self._nominal = problem.make_controller("nominal")
        self._rows: list[np.ndarray] = []
        self._targets: list[np.ndarray] = []
        self._recent: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.holdout)
        self.observed = 0
        self._since = 0
        self.history: list[UpdateRecord] = []

    def relabel(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray):
        """(psi(x, a), u - u_m(x, a)) of one transition."""
        p = self.problem
        a = p.reference.achieved_input(p.xi(x), p.xi(x_next))
        target = np.asarray(u, float) - np.asarray(self._nominal.CalcControl(x, a), float)
        return p.parameterization.design(x[None], a[None])[0], target

    def observe(self, x: np.ndarray, u: np.ndarray, x_next: np.ndarray) -> None:
        """One valid transition (x_k, u_k as applied, x_{k+1})."""
        row, target = self.relabel(np.asarray(x, float), u, np.asarray(x_next, float))
        if not (np.all(np.isfinite(row)) and np.all(np.isfinite(target))):
            return  # a state the design cannot take is not learned from
        self._rows.append(row)
        self._targets.append(target)
        self._recent.append((row, target))
        self.observed += 1
        self._since += 1

    @property
    def update_due(self) -> bool:
        return self._since >= self.update_every

    def take_rows(self) -> tuple[np.ndarray, np.ndarray]:
        """The rows observed since the last call, (T, p) and (T, m), and forget them."""
        p, m = self.normal_equations.num_design, self.normal_equations.num_inputs
        design = np.array(self._rows).reshape(-1, p)
        target = np.array(self._targets).reshape(-1, m)
        self._rows, self._targets = [], []
        return design, target

    def take_holdout(self) -> tuple[np.ndarray, np.ndarray]:
        """The most recent ``holdout`` rows, and start counting toward the next proposal."""
        self._since = 0
        rows, targets = zip(*self._recent, strict=True)
        return np.array(rows), np.array(targets)

    def absorb(self, design: np.ndarray, target: np.ndarray) -> None:
        """Add rows to the normal equations."""
        if len(design):
            self.normal_equations.add(design, target)

    def propose(
        self, hold_design: np.ndarray, hold_target: np.ndarray, theta_in_use: np.ndarray
    ) -> tuple[RidgeFit | None, UpdateRecord]:
        """A candidate fit on every row absorbed, judged on the held-out rows (which must
        be among them) against ``theta_in_use``; the fit (None if it failed) and the record
        (appended to :attr:`history`)."""
        eq = self.normal_equations
        try:
            fit, current, accept = eq.propose(hold_design, hold_target, self.grid, theta_in_use)
        except np.linalg.LinAlgError:
            fit, current, accept = None, math.nan, False
        record = UpdateRecord(
            transitions=eq.num_rows,
            holdout=len(hold_design),
            candidate_rms=math.nan if fit is None else fit.holdout_rms,
            current_rms=current,
            accepted=accept,
            ridge=math.nan if fit is None else fit.ridge,
        )
        self.history.append(record)
        return (fit if accept else None), record

    def coverage(self, rng: np.random.Generator) -> Coverage:
        """The :class:`Coverage` of the rows absorbed so far (``rng`` draws its sketch)."""
        eq = self.normal_equations
        return coverage_of(self.problem.parameterization, eq.gram, eq.num_rows, rng)


def replay(
    online: OnlineLeastSquares,
    x: np.ndarray,
    u: np.ndarray,
    x_next: np.ndarray,
    rng: np.random.Generator,
) -> list[dict[str, float | int | bool]]:
    """Feed logged transitions (in the order they were collected) through ``online``
    as a robot's collection does, in this thread: every ``update_every`` a proposal,
    taken or not, and the coverage after it. The rows of a robot run's ``online.jsonl``
    for any source of transitions (an in-process run's log, ``record_transitions``).

    Args:
        online: the fit, fresh or not.
        x, u, x_next: (T, n), (T, m), (T, n) valid transitions.
        rng: draws the coverages' sketches.

    Returns:
        One row per proposal: :class:`UpdateRecord`'s fields and :meth:`Coverage.figures`.
    """
    rows = []
    for xk, uk, xk_next in zip(x, u, x_next, strict=True):
        online.observe(xk, uk, xk_next)
        if online.update_due:
            online.absorb(*online.take_rows())
            fit, record = online.propose(*online.take_holdout(), online.theta)
            if fit is not None:
                online.theta = fit.theta
            rows.append({**record.as_dict(), **online.coverage(rng).figures()})
    return rows
