"""The best a basis can do: the optimum of the continuous problem P in closed form.

For a correction linear in theta, the loss of P on samples of X x V is the quadratic
L(theta) = theta^T W theta - 2 theta^T F + d (:func:`~fbl_drake.analysis.continuous_problem.
loss_quadratic`), so its minimiser solves W theta = F: a weighted least-squares problem over
the samples, each weighted by the model's A_p(x). :func:`problem_optimum` solves it,
:func:`compare_with_optimum` scores theta* and any learner's theta both on P and on the
discrete loss l-bar through the training diagram: the gap a learner leaves.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from fbl_drake.analysis.continuous_problem import (
    CHUNK_ROWS,
    LossQuadratic,
    PlantSamples,
    check_linear,
    continuous_loss,
    finite_design,
    loss_quadratic,
)
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import RolloutWorker

#: Ridge weights tried, relative to the mean diagonal of W; 0 is the pseudo-inverse.
DEFAULT_RIDGES = (0.0, 1e-16, 1e-15, 1e-14, 1e-13, 1e-12, 1e-11, 1e-10)


@dataclass(frozen=True, eq=False)
class ProblemOptimum:
    """theta* = argmin L(theta) on samples, and how good it is.

    Attributes
    ----------
    theta : (q D,) array
        The minimiser (output by output, as every theta of the library).
    loss : float
        L(theta*) on the samples it was fitted on.
    nominal_loss : float
        L(0) on the same samples: the nominal controller's loss (a zero correction).
    heldout_loss, heldout_nominal_loss : float
        The same on independent samples (``nan`` when none were given): the fit's
        generalisation, not an artefact of fitting the samples.
    max_correction_error, rms_correction_error : float
        Largest and RMS |Delta u_theta* - Delta*| over the held-out samples (the fitting
        ones when none were given), Delta* = u_p - u_m the exact correction: round-off
        when the basis's span holds Delta*.
    ridge : float
        The ridge weight (relative to the mean diagonal of W) of the solve: the one of
        ``ridges`` with the smallest L on the fitting samples (0: the pseudo-inverse).
    rank : int
        Numerical rank of W (eigenvalues above dimension * epsilon * the largest).
    num_samples, num_heldout, dimension : int
    """

    theta: np.ndarray = field(repr=False)
    loss: float
    nominal_loss: float
    heldout_loss: float
    heldout_nominal_loss: float
    max_correction_error: float
    rms_correction_error: float
    ridge: float
    rank: int
    num_samples: int
    num_heldout: int
    dimension: int

    @property
    def normalised_loss(self) -> float:
        """L(theta*) / L(0), on the held-out samples when there are any."""
        if self.num_heldout:
            return _ratio(self.heldout_loss, self.heldout_nominal_loss)
        return _ratio(self.loss, self.nominal_loss)

    def figures(self, prefix: str = "optimum") -> dict[str, float | int]:
        return {
            f"{prefix}_fitted_continuous_loss": self.loss,
            f"{prefix}_heldout_continuous_loss": self.heldout_loss,
            f"{prefix}_continuous_normalised_loss": self.normalised_loss,
            f"{prefix}_max_correction_error": self.max_correction_error,
            f"{prefix}_rms_correction_error": self.rms_correction_error,
            f"{prefix}_ridge": self.ridge,
            f"{prefix}_rank": self.rank,
            f"{prefix}_dimension": self.dimension,
            f"{prefix}_samples": self.num_samples,
        }


def problem_optimum(
    parameterization: LinearCorrection,
    samples: PlantSamples,
    heldout: PlantSamples | None = None,
    ridges: Sequence[float] = DEFAULT_RIDGES,
) -> ProblemOptimum:
    """Solve P in closed form: the weighted least-squares fit of the exact correction.

    W theta = F is solved through the eigendecomposition of W, once per ridge weight in
    ``ridges`` (a tiny ridge keeps the directions of a nearly singular W that the
    pseudo-inverse's cut-off would drop), and the solution with the smallest loss on the
    samples, evaluated directly rather than through the quadratic form, is kept.

    Parameters
    ----------
    parameterization : LinearCorrection
    samples : PlantSamples
        The samples of X x V, with A_p of the model whose P is solved.
    heldout : PlantSamples, optional
        Independent samples to score theta* on.
    ridges : sequence of float
        Ridge weights relative to the mean diagonal of W (>= 0).

    Returns
    -------
    ProblemOptimum

    Raises
    ------
    ValueError
        For a parameterization that is not linear in theta, mismatched samples, a
        non-finite design, or bad ridge weights.

    Examples
    --------
    >>> samples = sample_plant(problem, np.random.default_rng(0), 20_000)  # doctest: +SKIP
    >>> optimum = problem_optimum(problem.parameterization, samples)  # doctest: +SKIP
    >>> optimum.normalised_loss  # doctest: +SKIP
    5.4e-05
    """
    check_linear(parameterization, samples.num_inputs)
    ridges = tuple(float(r) for r in ridges)
    if not ridges or any(not (math.isfinite(r) and r >= 0) for r in ridges):
        raise ValueError(f"ridges must be finite numbers >= 0, got {ridges}")
    quadratic = loss_quadratic(parameterization, samples)
    eigenvalues, vectors = np.linalg.eigh(quadratic.W)
    top = float(eigenvalues[-1])
    if not top > 0:
        raise ValueError("W is zero on these samples: the basis is never excited")
    cutoff = len(eigenvalues) * np.finfo(float).eps * top
    candidates = _ridge_solutions(quadratic, eigenvalues, vectors, cutoff, ridges)
    losses = _losses(parameterization, np.stack(candidates), samples)
    best = int(np.argmin(losses))
    theta = candidates[best]
    return ProblemOptimum(
        theta=theta,
        loss=float(losses[best]),
        nominal_loss=quadratic.d,
        **_scores(parameterization, theta, samples, heldout),
        ridge=ridges[best],
        rank=int(np.sum(eigenvalues > cutoff)),
        num_samples=samples.num_samples,
        num_heldout=0 if heldout is None else heldout.num_samples,
        dimension=len(eigenvalues),
    )


def _ridge_solutions(
    quadratic: LossQuadratic,
    eigenvalues: np.ndarray,
    vectors: np.ndarray,
    cutoff: float,
    ridges: tuple[float, ...],
) -> list[np.ndarray]:
    """The solution of W theta = F for each ridge weight (0: the pseudo-inverse, which
    drops eigenvalues at or below ``cutoff``), from the eigendecomposition of W."""
    scale = float(np.trace(quadratic.W)) / len(eigenvalues)
    projected = vectors.T @ quadratic.F
    candidates = []
    for ridge in ridges:
        if ridge == 0:
            keep = eigenvalues > cutoff
            coefficients = np.zeros_like(projected)
            coefficients[keep] = projected[keep] / eigenvalues[keep]
        else:
            coefficients = projected / (np.maximum(eigenvalues, 0.0) + ridge * scale)
        candidates.append(vectors @ coefficients)
    return candidates


def _scores(
    parameterization: LinearCorrection,
    theta: np.ndarray,
    samples: PlantSamples,
    heldout: PlantSamples | None,
) -> dict[str, float]:
    """theta*'s held-out losses (nan without held-out samples) and its correction error
    on the held-out samples (the fitting ones without)."""
    scored = heldout if heldout is not None else samples
    error = parameterization.correction(theta, scored.x, scored.v) - scored.target_correction
    nominal = parameterization.initial_parameters()
    return {
        "heldout_loss": math.nan
        if heldout is None
        else continuous_loss(parameterization, theta, heldout),
        "heldout_nominal_loss": (
            math.nan if heldout is None else continuous_loss(parameterization, nominal, heldout)
        ),
        "max_correction_error": float(np.max(np.abs(error))),
        "rms_correction_error": float(np.sqrt(np.mean(error * error))),
    }


def discrete_loss(
    problem: LinearizationProblem,
    requests: RolloutRequests,
    controller: str = "learned",
    theta: np.ndarray | None = None,
    worker: RolloutWorker | None = None,
) -> float:
    """Mean l-bar of a controller over rollout requests, through the training diagram.

    Parameters
    ----------
    problem : LinearizationProblem
    requests : RolloutRequests
        For one-step scores: ``RolloutRequests.sample(rng, box, R, 1, q)``.
    controller : {"learned", "nominal", "ideal"}
    theta : array, optional
        The learned correction's parameters (``learned`` only).
    worker : RolloutWorker, optional
        A worker of ``controller`` to reuse (built from ``problem`` when None).

    Returns
    -------
    float
        The mean over every scored step (a diverged step counts with its penalty).

    Raises
    ------
    ValueError
        If ``theta`` is given for a controller without a correction.
    """
    if theta is not None and controller != "learned":
        raise ValueError(f"theta is only for the learned controller, not {controller!r}")
    worker = worker if worker is not None else problem.make_worker(controller)
    batch = worker.collect(theta, requests)
    return float(np.mean(batch.loss[batch.scored]))


@dataclass(frozen=True, eq=False)
class OptimumComparison:
    """theta*, the baselines and learners side by side, on P and on l-bar.

    Attributes
    ----------
    optimum : ProblemOptimum
    continuous : dict of str to float
        L(theta) on the held-out samples for ``nominal`` (0 correction), ``optimum`` and
        each learner (the ``ideal`` controller has L = 0 by construction).
    discrete : dict of str to float
        Mean one-step l-bar through the training diagram on the requests, for
        ``nominal``, ``ideal``, ``optimum`` and each learner.
    """

    optimum: ProblemOptimum
    continuous: dict[str, float]
    discrete: dict[str, float]

    def normalised(self, name: str) -> float:
        """l-bar of ``name`` over the nominal controller's."""
        return _ratio(self.discrete[name], self.discrete["nominal"])

    def gap(self, name: str) -> float:
        """l-bar of a learner over theta*'s: how far it is from the best of its basis (a
        value below 1 beats theta* in discrete time, which P does not score)."""
        return _ratio(self.discrete[name], self.discrete["optimum"])

    def figures(self) -> dict[str, float | int]:
        figures = dict(self.optimum.figures())
        for name, value in self.continuous.items():
            figures[f"{name}_continuous_loss"] = value
        for name, value in self.discrete.items():
            figures[f"{name}_discrete_loss"] = value
            figures[f"{name}_normalised_loss"] = self.normalised(name)
        for name in self.discrete:
            if name not in ("nominal", "ideal", "optimum"):
                figures[f"{name}_gap_to_optimum"] = self.gap(name)
        return figures

    def describe(self) -> str:
        o = self.optimum
        lines = [
            f"optimum of P: L(theta*) = {o.heldout_loss:.4g} on {o.num_heldout} held-out "
            f"samples ({o.loss:.4g} on the {o.num_samples} fitted), {o.normalised_loss:.3g} "
            f"of the nominal controller's; W rank {o.rank} of {o.dimension}, ridge "
            f"{o.ridge:g}; correction error max {o.max_correction_error:.3g}, RMS "
            f"{o.rms_correction_error:.3g}",
            "one-step l-bar through the training diagram (normalised by the nominal's):",
        ]
        for name, value in self.discrete.items():
            extra = ""
            if name in self.continuous:
                extra = f", L = {self.continuous[name]:.4g}"
            if name not in ("nominal", "ideal", "optimum"):
                extra += f", {self.gap(name):.3g} x theta*'s l-bar"
            lines.append(f"  {name:>14}: {value:.4g} ({self.normalised(name):.3g}{extra})")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """Plain data (for JSON; non-finite numbers are left to the writer): the figures."""
        return {"figures": self.figures()}


def compare_with_optimum(
    problem: LinearizationProblem,
    optimum: ProblemOptimum,
    heldout: PlantSamples,
    requests: RolloutRequests,
    learners: Mapping[str, np.ndarray] | None = None,
) -> OptimumComparison:
    """Score theta*, the nominal and ideal controllers and learners' theta on P and l-bar.

    Parameters
    ----------
    problem : LinearizationProblem
        Its parameterization must be the one ``optimum`` was solved for.
    optimum : ProblemOptimum
    heldout : PlantSamples
        Samples to evaluate L on (A_p of the true plant).
    requests : RolloutRequests
        The rollouts l-bar is scored on (one-step requests without noise score the
        controllers at x ~ X, v ~ V as P does).
    learners : mapping of str to array, optional
        Name -> theta of learned corrections to put beside theta*.

    Returns
    -------
    OptimumComparison

    Raises
    ------
    ValueError
        If a learner is named like a baseline or a theta has the wrong shape.
    """
    learners = dict(learners or {})
    clash = set(learners) & {"nominal", "ideal", "optimum"}
    if clash:
        raise ValueError(f"learner names {sorted(clash)} are reserved; rename them")
    parameterization = problem.parameterization
    zero = parameterization.initial_parameters()
    continuous = {
        "nominal": continuous_loss(parameterization, zero, heldout),
        "optimum": continuous_loss(parameterization, optimum.theta, heldout),
    }
    worker = problem.make_worker("learned")
    discrete = {
        "nominal": discrete_loss(problem, requests, "nominal"),
        "ideal": discrete_loss(problem, requests, "ideal"),
        "optimum": discrete_loss(problem, requests, "learned", optimum.theta, worker),
    }
    for name, theta in learners.items():
        continuous[name] = continuous_loss(parameterization, theta, heldout)
        discrete[name] = discrete_loss(problem, requests, "learned", theta, worker)
    return OptimumComparison(optimum, continuous, discrete)


def _losses(
    parameterization: LinearCorrection, thetas: np.ndarray, samples: PlantSamples
) -> np.ndarray:
    """L of several theta (rows of ``thetas``) in one pass over the samples."""
    q, D = parameterization.num_inputs, parameterization.num_design
    weights = thetas.reshape(len(thetas), q, D)
    target = samples.target_correction
    total = np.zeros(len(thetas))
    for start in range(0, samples.num_samples, CHUNK_ROWS):
        rows = slice(start, min(start + CHUNK_ROWS, samples.num_samples))
        psi = finite_design(parameterization, samples.x[rows], samples.v[rows], start)
        error = np.einsum("nd,cqd->cnq", psi, weights) - target[rows]  # (C, n, q)
        residual = np.einsum("nij,cnj->cni", samples.a_p[rows], error)
        total += np.sum(residual * residual, axis=(1, 2))
    return total / samples.num_samples


def _ratio(numerator: float, denominator: float) -> float:
    return numerator / denominator if denominator > 0 else math.nan
