"""Least squares updated as transitions arrive: incremental normal equations, the ridge
chosen on held-out transitions, an acceptance rule, and trust from coverage.

:class:`RecursiveLeastSquares` accumulates G = sum psi psi^T and R = sum psi y^T of the
relabelled transitions (design rows psi(x_k, a_k), targets y_k = u_k - u_m(x_k, a_k)) and
solves on demand with the ridge choice of :class:`~fbl_drake.learning.least_squares.LeastSquares`
(:func:`choose_ridge`): given the held-out rows (which are among those added), the training
sums are G - G_hold and R - R_hold, each ridge weight of the grid is relative to the mean
diagonal of the training Gram matrix, one eigendecomposition serves the whole grid, the
weight with the least mean squared held-out residual is kept and theta is refitted on
every transition at that weight. A transition costs p^2 flops to add (p the design's
size) and a solve p^3, whatever the number of transitions so far.

:func:`accept_update` is the acceptance rule of an online learner: a candidate is taken
only if its RMS residual on the held-out transitions, in input units, is below the law in
use's on the same transitions. :class:`TrustedCorrection` blends a correction toward zero
where its coverage is poor: Delta u_trusted = w(h) Delta u with h(x, v) the leverage of
(x, v) under the Gram matrix of the fit's transitions.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fbl_drake import checks
from fbl_drake.learning.rollout_requests import scaled_into_ball


@dataclass(frozen=True)
class RidgeFit:
    """One ridge fit of the normal equations.

    Attributes:
        theta: the fitted parameters, (m p,), stored input by input (as
            ``LinearCorrection`` does).
        ridge: the chosen ridge weight, relative to the mean diagonal of the training Gram
            matrix.
        holdout_rms: RMS residual on the held-out rows of the fit on the training rows at
            that weight (input units): the candidate's honest loss.
        holdout_errors: the mean squared held-out residual at every weight of the grid.
        scale: the mean diagonal of the training Gram matrix (the ridge's unit).
    """

    theta: np.ndarray
    ridge: float
    holdout_rms: float
    holdout_errors: np.ndarray
    scale: float


def ridge_grid(ridge_min: float, ridge_max: float, ridge_count: int) -> np.ndarray:
    """The log-spaced grid of relative ridge weights (``LeastSquaresConfig``'s)."""
    return np.geomspace(ridge_min, ridge_max, ridge_count)


def choose_ridge(
    train_gram: np.ndarray,
    train_rhs: np.ndarray,
    hold_design: np.ndarray,
    hold_target: np.ndarray,
    grid: np.ndarray,
) -> tuple[float, float, np.ndarray]:
    """The relative ridge weight whose fit on the training rows predicts the held-out
    rows best (``LeastSquares``' choice).

    Each weight of ``grid`` is relative to the mean diagonal of the training Gram matrix;
    one symmetric eigendecomposition serves the whole grid.

    Args:
        train_gram: (p, p) sum of psi psi^T over the training rows.
        train_rhs: (p, m) sum of psi y^T over them.
        hold_design: (H, p) the held-out rows' psi (H >= 1).
        hold_target: (H, m) their targets.
        grid: relative ridge weights tried.

    Returns:
        (ridge, scale, errors): the chosen relative weight, the mean diagonal of
        ``train_gram`` (the weight's unit) and the mean squared held-out residual at every
        weight of the grid.
    """
    scale = np.trace(train_gram) / len(train_gram)
    eigenvalues, V = np.linalg.eigh(train_gram)
    Vt_rhs = V.T @ train_rhs
    errors = []
    for lam in grid:
        w = V @ (Vt_rhs / (eigenvalues + lam * scale)[:, None])
        errors.append(np.mean((hold_design @ w - hold_target) ** 2))
    best = int(np.argmin(errors))
    return float(grid[best]), float(scale), np.asarray(errors)


def ridge_fit(
    gram: np.ndarray,
    rhs: np.ndarray,
    train_gram: np.ndarray,
    train_rhs: np.ndarray,
    hold_design: np.ndarray,
    hold_target: np.ndarray,
    grid: np.ndarray,
) -> RidgeFit:
    """The ridge chosen on held-out rows (:func:`choose_ridge`), then theta solved from
    ``gram + ridge * scale * I`` and ``rhs``, the sums over every row.

    Args:
        gram, rhs: (p, p) and (p, m) sums over every row, held-out ones included.
        train_gram, train_rhs: the same sums over the training rows only.
        hold_design, hold_target, grid: as :func:`choose_ridge`.

    Returns:
        The :class:`RidgeFit`.
    """
    ridge, scale, errors = choose_ridge(train_gram, train_rhs, hold_design, hold_target, grid)
    w = np.linalg.solve(gram + ridge * scale * np.eye(len(gram)), rhs)
    best = int(np.argmin(errors))
    return RidgeFit(w.T.ravel(), ridge, float(np.sqrt(errors[best])), errors, scale)


def holdout_rms(theta: np.ndarray, design: np.ndarray, target: np.ndarray) -> float:
    """RMS residual of a law's correction on relabelled rows, in input units.

    Args:
        theta: (m p,) parameters, input by input (zeros: the nominal law).
        design: (H, p) rows psi(x_k, a_k).
        target: (H, m) targets u_k - u_m(x_k, a_k).

    Returns:
        sqrt(mean over rows and inputs of (psi theta_i - y_i)^2): what
        :attr:`RidgeFit.holdout_rms` measures for a candidate.
    """
    weights = np.reshape(theta, (target.shape[1], design.shape[1]))
    return float(np.sqrt(np.mean((design @ weights.T - target) ** 2)))


def accept_update(candidate_rms: float, current_rms: float) -> bool:
    """The acceptance rule: take a candidate only if it beats the law in use.

    Both losses are the RMS residual of the relabelled fit on the same most recent
    held-out transitions (:func:`holdout_rms`, input units; the candidate's is its
    :attr:`RidgeFit.holdout_rms`, fitted without those rows). Ties and non-finite candidate
    losses keep the law in use.

    Args:
        candidate_rms: the candidate's held-out RMS residual.
        current_rms: the law in use's on the same rows.

    Returns:
        True to take the candidate.
    """
    if not math.isfinite(candidate_rms):
        return False
    return not math.isfinite(current_rms) or candidate_rms < current_rms


class RecursiveLeastSquares:
    """Normal equations of a linear-in-theta correction, updated as rows arrive.

    Holds G = sum psi psi^T (p x p), R = sum psi y^T (p x m) and the number of rows, in
    float64; :meth:`fit` solves them with :func:`ridge_fit`. Memory is p (p + m)
    numbers, whatever the number of rows.

    Args:
        num_design: p, the size of psi (``LinearCorrection.num_design``).
        num_inputs: m, the size of a target (plant inputs).
    """

    def __init__(self, num_design: int, num_inputs: int):
        if num_design < 1 or num_inputs < 1:
            raise ValueError(
                f"need num_design >= 1 and num_inputs >= 1, got {num_design}, {num_inputs}"
            )
        self.num_design = int(num_design)
        self.num_inputs = int(num_inputs)
        self.gram = np.zeros((num_design, num_design))
        self.rhs = np.zeros((num_design, num_inputs))
        self.num_rows = 0

    def add(self, design: np.ndarray, target: np.ndarray) -> None:
        """Add rows: design (T, p) psi(x_k, a_k), target (T, m) u_k - u_m(x_k, a_k).

        Raises:
            ValueError: for the wrong shapes or non-finite values.
        """
        design = np.atleast_2d(np.asarray(design, float))
        target = np.atleast_2d(np.asarray(target, float))
        if design.shape[1] != self.num_design or target.shape != (len(design), self.num_inputs):
            raise ValueError(
                f"need design (T, {self.num_design}) and target (T, {self.num_inputs}), got "
                f"{design.shape} and {target.shape}"
            )
        if not (np.all(np.isfinite(design)) and np.all(np.isfinite(target))):
            raise ValueError("rows to add must be finite")
        self.gram += design.T @ design
        self.rhs += design.T @ target
        self.num_rows += len(design)

    def fit(self, hold_design: np.ndarray, hold_target: np.ndarray, grid: np.ndarray) -> RidgeFit:
        """Choose the ridge on held-out rows (already added) and solve on every row.

        Args:
            hold_design: (H, p) the held-out rows' psi, H >= 1.
            hold_target: (H, m) their targets.
            grid: relative ridge weights (:func:`ridge_grid`).

        Returns:
            The :class:`RidgeFit`.

        Raises:
            ValueError: with fewer than two rows, or no held-out row.
        """
        if self.num_rows < 2 or len(hold_design) < 1:
            raise ValueError(
                f"a fit needs >= 2 rows and >= 1 held out, got {self.num_rows} and "
                f"{len(hold_design)}"
            )
        train_gram = self.gram - hold_design.T @ hold_design
        train_rhs = self.rhs - hold_design.T @ hold_target
        return ridge_fit(self.gram, self.rhs, train_gram, train_rhs, hold_design, hold_target, grid)

    def propose(
        self,
        hold_design: np.ndarray,
        hold_target: np.ndarray,
        grid: np.ndarray,
        theta_in_use: np.ndarray,
    ) -> tuple[RidgeFit, float, bool]:
        """A candidate fit and whether to take it (:func:`accept_update`).

        The held-out rows are the most recent transitions (already added); the candidate
        is scored by its fit without them (:attr:`RidgeFit.holdout_rms`), the law in use
        by its own residual on them (:func:`holdout_rms`). Taking it means using
        ``fit.theta``, the fit on every row at the chosen weight.

        Args:
            hold_design, hold_target, grid: as :meth:`fit`.
            theta_in_use: the parameters of the law in use (zeros: the nominal law).

        Returns:
            (the candidate fit, the law in use's held-out RMS, accept).
        """
        fit = self.fit(hold_design, hold_target, grid)
        current = holdout_rms(theta_in_use, hold_design, hold_target)
        return fit, current, accept_update(fit.holdout_rms, current)

    def solve(self, ridge: float) -> np.ndarray:
        """theta from every row at a relative ridge weight (unit: G's mean diagonal)."""
        scale = float(np.trace(self.gram)) / self.num_design
        weights = np.linalg.solve(self.gram + ridge * scale * np.eye(self.num_design), self.rhs)
        return weights.T.ravel()


class Coverage(Protocol):
    """What :class:`TrustedCorrection` needs of a Gram matrix of visited (x, v): the
    leverage of points and the number of rows behind it (``fbl_drake.analysis.RunningGram``
    is one)."""

    num_samples: int
    num_design: int

    def leverage(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """h(x, v) = psi^T (G + lambda I)^-1 psi at each of N points, shape (N,)."""
        ...


def trust_weight(h: np.ndarray, h0: float, h1: float) -> np.ndarray:
    """w(h): 1 for h <= h0, 0 for h >= h1, a cubic smoothstep in between (C^1).

    Args:
        h: leverages.
        h0, h1: where the weight starts to fall and where it reaches 0 (0 <= h0 < h1).

    Returns:
        Weights in [0, 1], the shape of ``h``.
    """
    if not 0 <= h0 < h1:
        raise ValueError(f"need 0 <= h0 < h1, got {h0}, {h1}")
    s = np.clip((np.asarray(h, float) - h0) / (h1 - h0), 0.0, 1.0)
    return 1.0 - s * s * (3.0 - 2.0 * s)


def authority_repair(alpha: np.ndarray, slope: np.ndarray, floor: float) -> np.ndarray | None:
    """The smallest change D of the correction's gain in v that makes the law
    u = beta + alpha v + (c + (``slope`` + D) v) keep, along every v, at least ``floor`` of
    the nominal law's input gain alpha: v^T (alpha + slope + D) v >= floor v^T alpha v
    for all v; None when ``slope`` already keeps it.

    With y = q, alpha is the nominal model's mass matrix and slope the learned correction's
    v-part, so alpha + slope is the law's model of the inertia. A least-squares fit can
    make it indefinite where its data are few (measured on the stand-in arm: on 1.5 % of
    the states a run visited, with the law it ended with; in process, on none): there the
    law pushes a joint against the v it is asked for, and the motion's feedback asks for
    more.

    D is the smallest such change in N m per rad/s^2 (in the Frobenius norm): the negative
    part of M = sym(slope) + (1 - floor) sym(alpha), with sign changed, so that M + D is
    positive semidefinite. It is symmetric and positive semidefinite, its eigenvectors
    M's. Measured along a stand-in arm's run (a law of 14,000 transitions, 1,000 commands),
    the largest torque D v gave was 1.0 N m on the four heavy joints and 1.3 N m on the
    wrist's three. The same floor kept in the coordinates where alpha is I instead (the
    law's eigenvalues there raised to the floor) gave up to 47 N m on the shoulder, and at
    one state a correction of 35 N m on the base joint, whose nominal torque there was
    3 N m: the wrist's slope, many times its small inertia along a direction that mixes
    it with the heavy joints, was raised along that whole direction, and the arm's rates
    flipped sign from one hold to the next.

    Args:
        alpha: the nominal law's gain (m, m) at x.
        slope: the correction's gain in v at x (m, m), any trust weight included.
        floor: the share kept (< 1; -inf: none).

    Returns:
        D (m, m), or None: when ``slope`` keeps the floor (one Cholesky factorisation, the
        common case), for a floor of -inf, or when alpha's symmetric part is not positive
        definite (a gain that is not a mass matrix: nothing to keep).
    """
    if floor == -math.inf:
        return None
    gain, added = alpha + alpha.T, slope + slope.T
    needed = (1.0 - floor) * gain + added  # 2 M
    try:
        np.linalg.cholesky(needed)
        return None
    except np.linalg.LinAlgError:
        pass
    try:
        np.linalg.cholesky(gain)
    except np.linalg.LinAlgError:
        return None
    values, vectors = np.linalg.eigh(0.5 * needed)
    raise_by = np.maximum(-values, 0.0)
    if not raise_by.any():
        return None
    return (vectors * raise_by) @ vectors.T


class TrustedCorrection:
    """A correction trusted where the fit's transitions cover (x, v), blended away
    elsewhere: Delta u_trusted = w(h(x, v)) Delta u(x, v).

    h is the leverage under the coverage's Gram matrix G of N rows, psi^T (G + lambda I)^-1
    psi, lambda the ridge the correction was fitted with (``control``'s trust,
    ``run_trust``) or a small eps (the robot's collection, more cautious): over the N rows
    themselves it averages (effective degrees of freedom) / N <= p / N, and for a new point
    it grows with the squared distance from the rows along the directions they excite less
    than lambda does, which is where the fit's prediction is noise rather than shrunk to
    zero: a ridge fit's prediction at psi has variance sigma^2 psi^T (G + lambda I)^-1 G
    (G + lambda I)^-1 psi <= sigma^2 h for rows of noise variance sigma^2. The weight is 1 up to
    h0 = ``low`` p / N and 0 from h1 = ``high`` p / N, a smoothstep between. The defaults,
    10 and 100, are measured on the arm at the fit's own ridge (``bench/online.py``:
    p = 1,968, N = 2,000 along a narrow distribution): a fit with N close to p nearly
    interpolates its rows, so fresh
    transitions of the same narrow distribution already have leverage around 16 p / N
    (the rows' own median is 0.6 p / N), while points of X x V sit near 3e4 p / N. The
    usual high-leverage mark of regression diagnostics, 2 p / N, would blend away most of
    the correction where the data are (it is meant for N much larger than p).

    Outside X (``box``) the correction and its weight are those of the nearest state in X
    (:meth:`blend`): the basis is fitted inside X, and beyond it both the fit's
    extrapolation and the leverage grow without bound, so an arm that left X would get the
    nominal law alone exactly where it needs the correction to come back (measured on the
    stand-in: the light wrist, its Coulomb friction unknown to the nominal model, stalled
    0.2 rad outside X for 35 s of robot time at a time, until the fallback took over).

    With ``v_radius`` the leverage is taken at v scaled into V's ball of that radius
    (v itself inside it). The correction is affine in v by the linearizing law's own
    structure, Delta u = alpha(x) + beta(x) v (exact for a control-affine plant), so
    beyond V it extends along a line the fit already has, not into what the basis has not
    seen. Without it, a law whose model is wrong locks itself out: the motion asks for
    the large v the nominal law needs to move the arm (on the stand-in 5-8 rad/s^2 of
    offset on three joints, against V's radius 3), the fit's rows hold the virtual inputs
    actually achieved (near 0 +- 2), and measured on a run's log the leverage at the
    commanded v blended the whole correction away for 90-100 % of the commands of the
    first 10,000 transitions, so the motion went on needing the large v.

    With ``authority_floor`` and the nominal law's gain alpha(x) given to :meth:`trusted`
    or :meth:`blend`, the correction's gain in v is raised, along the directions where it
    would take the law's gain below that share of the nominal's, to that share
    (:func:`authority_repair`; counted, ``floored``): the fit's line in v may slope the
    wrong way, and beyond V it is followed far (measured on the stand-in: with the law's
    gain indefinite, the wrist's joint 6 got -2.3 N m for v = +8 rad/s^2 and the motion's
    feedback asked for |v| = 17).

    Args:
        correction: Delta u(x, v) for arrays of N points, shape (N, m), affine in v.
        coverage: the Gram matrix of the fit's (x, v) (:class:`Coverage`).
        low, high: h0 and h1 in multiples of p / N.
        box: X's (low, high) bounds of x (None: the leverage at x itself, everywhere).
        v_radius: V's radius (None: the leverage at v itself).
        authority_floor: the share of the nominal law's gain the law keeps along every v
            (< 1; -inf: none).
    """

    def __init__(
        self,
        correction: Callable[[np.ndarray, np.ndarray], np.ndarray],
        coverage: Coverage,
        low: float = 10.0,
        high: float = 100.0,
        box: tuple[np.ndarray, np.ndarray] | None = None,
        v_radius: float | None = None,
        authority_floor: float = -math.inf,
    ):
        if coverage.num_samples < 1:
            raise ValueError("the coverage holds no rows: nothing is trusted yet")
        average = coverage.num_design / coverage.num_samples
        self.correction = correction
        self.coverage = coverage
        self.h0 = low * average
        self.h1 = high * average
        trust_weight(np.zeros(1), self.h0, self.h1)  # checks low < high
        self.box = None if box is None else (np.asarray(box[0], float), np.asarray(box[1], float))
        self.v_radius = None if v_radius is None else checks.positive("v_radius", v_radius)
        if not (isinstance(authority_floor, int | float) and authority_floor < 1):
            raise ValueError(f"authority_floor must be < 1 (-inf: none), got {authority_floor!r}")
        self.authority_floor = float(authority_floor)
        #: Commands whose correction's gain in v the floor raised.
        self.floored = 0

    def weights(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """w(h(x, v)) at N points (v scaled into V's ball with ``v_radius``), shape (N,)."""
        if self.v_radius is not None:
            v = scaled_into_ball(np.atleast_2d(v), self.v_radius)
        return trust_weight(self.coverage.leverage(x, v), self.h0, self.h1)

    def blend(
        self,
        x: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        correction: np.ndarray,
        alpha: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """One command's law with its correction trusted: ``u`` the law's output at
        (x, v) with ``correction`` its Delta u; returns (u with the trusted correction in
        place of Delta u, the trusted correction, w). Outside ``box``, Delta u and w are
        those of x clipped into it. The trusted correction is w Delta u, its gain in v
        raised where needed to keep ``authority_floor`` of the nominal law's gain ``alpha``
        (given)."""
        if self.box is not None:
            inside = np.clip(x, *self.box)
            if not np.array_equal(inside, x):
                trusted, weight = self.trusted(inside, v, alpha)
                return u - correction + trusted, trusted, weight
        weight = float(self.weights(x[None], v[None])[0])
        scaled = weight * correction
        trusted = self._floored(x, v, scaled, weight, alpha)
        u = u - (1.0 - weight) * correction
        return (u if trusted is scaled else u - scaled + trusted), trusted, weight

    def trusted(
        self, x: np.ndarray, v: np.ndarray, alpha: np.ndarray | None = None
    ) -> tuple[np.ndarray, float]:
        """One command's trusted correction at (x, v) and its weight w: w Delta u, its gain
        in v raised where needed to keep ``authority_floor`` of the nominal law's gain
        ``alpha`` (given); outside ``box``, those of x clipped into it (as :meth:`blend`)."""
        if self.box is not None:
            x = np.clip(x, *self.box)
        weight = float(self.weights(x[None], v[None])[0])
        trusted = weight * self.correction(x[None], v[None])[0]
        return self._floored(x, v, trusted, weight, alpha), weight

    def slope(self, x: np.ndarray, num_inputs: int) -> np.ndarray:
        """The correction's gain in v at one state x, (m, q): Delta u(x, e_j) - Delta u(x, 0)
        (exact: the correction is affine in v)."""
        rows = self.correction(
            np.repeat(np.asarray(x, float)[None], num_inputs + 1, axis=0),
            np.vstack([np.zeros(num_inputs), np.eye(num_inputs)]),
        )
        return (rows[1:] - rows[0]).T

    def _floored(
        self,
        x: np.ndarray,
        v: np.ndarray,
        trusted: np.ndarray,
        weight: float,
        alpha: np.ndarray | None,
        slope: np.ndarray | None = None,
    ) -> np.ndarray:
        """``trusted`` = w Delta u(x, v), whose gain in v is w ``slope``, with that gain
        repaired by :func:`authority_repair` (``slope`` computed here if not given);
        ``trusted`` itself where the floor keeps it whole."""
        if alpha is None or self.authority_floor == -math.inf or weight == 0.0:
            return trusted
        slope = self.slope(x, len(v)) if slope is None else slope
        repair = authority_repair(alpha, weight * slope, self.authority_floor)
        if repair is None:
            return trusted
        self.floored += 1
        return trusted + repair @ v

    def __call__(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The blended correction w(h) Delta u at N points, shape (N, m)."""
        x, v = np.atleast_2d(x), np.atleast_2d(v)
        return self.weights(x, v)[:, None] * self.correction(x, v)
