"""Convexity probes: the loss along random lines and on a 2-D slice through a given theta.

Works for any parameterization (linear bases, networks) through its ``correction`` and
``check_parameters`` only. The loss is any function of theta: the continuous-time loss of P
when a model is given (:func:`continuous_objective`), or the mean l-bar through the
training diagram (:func:`discrete_objective`). Each line and the slice get a least-squares
quadratic fit and its residual: for a correction linear in theta the continuous loss is
exactly quadratic (residual at round-off, constant second differences) and the discrete
one close to it; for a network the probe shows how far from quadratic, or convex, it is.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from fbl_drake.analysis.continuous_problem import (
    PlantSamples,
    continuous_loss,
    paired_samples,
)
from fbl_drake.analysis.problem_optimum import discrete_loss
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import RolloutRequests

#: A loss as a function of theta.
Objective = Callable[[np.ndarray], float]


@dataclass(frozen=True, eq=False)
class LineProbe:
    """The loss along theta0 + t d, t in [-1, 1].

    Attributes
    ----------
    steps : (P,) array
        The t of each point (equally spaced).
    losses : (P,) array
    direction : (num_parameters,) array
        d, scaled so that theta0 + d moves the correction by the probe's ``radius`` (RMS).
    coefficients : (3,) array
        c0, c1, c2 of the least-squares fit c0 + c1 t + c2 t².
    relative_residual : float
        ||loss - fit|| / ||loss - mean(loss)||: 0 for an exact quadratic.
    second_differences : (P - 2,) array
        loss[i+1] - 2 loss[i] + loss[i-1]: constant (2 c2 h²) for an exact quadratic and
        all >= 0 along a convex line.
    """

    steps: np.ndarray
    losses: np.ndarray
    direction: np.ndarray = field(repr=False)
    coefficients: np.ndarray
    relative_residual: float
    second_differences: np.ndarray

    @property
    def second_difference_spread(self) -> float:
        """(max - min) / |mean| of the second differences: round-off for a quadratic."""
        d = self.second_differences
        scale = abs(float(np.mean(d)))
        spread = float(np.max(d) - np.min(d))
        return spread / scale if scale > 0 else (0.0 if spread == 0 else math.inf)

    @property
    def convex(self) -> bool:
        """True when no second difference is negative beyond round-off."""
        slack = 1e-9 * float(np.max(np.abs(self.losses)))
        return bool(np.all(self.second_differences >= -slack))


@dataclass(frozen=True, eq=False)
class SliceProbe:
    """The loss on theta0 + a d1 + b d2 over a grid of (a, b) in [-1, 1]².

    Attributes
    ----------
    a, b : (P,) array
        Grid coordinates (``losses[i, j]`` is at ``a[i], b[j]``).
    losses : (P, P) array
    directions : (2, num_parameters) array
        d1, d2: orthogonal in theta, each scaled like the lines' directions.
    coefficients : (6,) array
        The fit c0 + c1 a + c2 b + c3 a² + c4 a b + c5 b².
    relative_residual : float
        As for lines.
    hessian_eigenvalues : (2,) array
        Of the fit's Hessian [[2 c3, c4], [c4, 2 c5]]: both >= 0 on a convex slice.
    """

    a: np.ndarray
    b: np.ndarray
    losses: np.ndarray
    directions: np.ndarray = field(repr=False)
    coefficients: np.ndarray
    relative_residual: float
    hessian_eigenvalues: np.ndarray


@dataclass(frozen=True, eq=False)
class ConvexityProbe:
    """Lines and a slice of one loss through one theta.

    Attributes
    ----------
    loss_name : str
        What was probed (``continuous`` or ``discrete``, or the caller's name).
    theta : (num_parameters,) array
        The centre theta0.
    radius : float
        RMS change of the correction at t = +-1 (input units).
    lines : tuple of LineProbe
    slice : SliceProbe or None
    """

    loss_name: str
    theta: np.ndarray = field(repr=False)
    radius: float
    lines: tuple[LineProbe, ...]
    slice: SliceProbe | None

    @property
    def max_relative_residual(self) -> float:
        """The worst quadratic-fit residual over the lines and the slice."""
        values = [line.relative_residual for line in self.lines]
        if self.slice is not None:
            values.append(self.slice.relative_residual)
        return float(max(values))

    @property
    def convex_on_probe(self) -> bool:
        """Every line convex and the slice's fitted Hessian positive semi-definite."""
        lines = all(line.convex for line in self.lines)
        if self.slice is None:
            return lines
        top = float(np.max(np.abs(self.slice.hessian_eigenvalues)))
        return lines and bool(np.all(self.slice.hessian_eigenvalues >= -1e-9 * top))

    def figures(self, prefix: str | None = None) -> dict[str, float | int]:
        prefix = prefix or f"probe_{self.loss_name}"
        figures: dict[str, float | int] = {
            "lines": len(self.lines),
            "radius": self.radius,
            "max_relative_residual": self.max_relative_residual,
            "max_second_difference_spread": max(
                line.second_difference_spread for line in self.lines
            ),
            "min_curvature": min(float(line.coefficients[2]) for line in self.lines),
            "convex": int(self.convex_on_probe),
        }
        if self.slice is not None:
            figures["slice_relative_residual"] = self.slice.relative_residual
            figures["slice_hessian_min"] = float(self.slice.hessian_eigenvalues[0])
            figures["slice_hessian_max"] = float(self.slice.hessian_eigenvalues[1])
        return {f"{prefix}_{k}": v for k, v in figures.items()}

    def describe(self) -> str:
        lines = [
            f"{self.loss_name} loss through theta0 along {len(self.lines)} random line(s), the "
            f"correction moved by RMS {self.radius:g} at the ends:"
        ]
        for k, line in enumerate(self.lines):
            c0, c1, c2 = line.coefficients
            lines.append(
                f"  line {k}: fit {c0:.4g} {c1:+.4g} t {c2:+.4g} t^2, relative residual "
                f"{line.relative_residual:.3g}, second differences spread "
                f"{line.second_difference_spread:.3g}, {'convex' if line.convex else 'NOT convex'}"
            )
        if self.slice is not None:
            lo, hi = self.slice.hessian_eigenvalues
            lines.append(
                f"  2-D slice: relative residual {self.slice.relative_residual:.3g}, fitted "
                f"Hessian eigenvalues {lo:.4g}, {hi:.4g}"
            )
        verdict = "convex" if self.convex_on_probe else "NOT convex"
        quadratic = self.max_relative_residual
        lines.append(
            f"  verdict: {verdict} on the probe; the worst quadratic fit leaves "
            f"{quadratic:.3g} of the variation unexplained"
            + (" (exactly quadratic to round-off)" if quadratic < 1e-9 else "")
        )
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """Plain data (for JSON; non-finite numbers are left to the writer): the loss's
        name, the figures, and each line's steps and the slice's grid (of a, as of b) with
        their losses, fits and residuals (the slice None without one)."""
        return {
            "loss": self.loss_name,
            "figures": self.figures(),
            "lines": [_fitted_data("steps", line.steps, line) for line in self.lines],
            "slice": None if self.slice is None else _fitted_data("grid", self.slice.a, self.slice),
        }


def continuous_objective(parameterization: Parameterization, samples: PlantSamples) -> Objective:
    """theta -> L(theta), the loss of P on fixed samples (exact for every theta).

    Parameters
    ----------
    parameterization : Parameterization
    samples : PlantSamples

    Returns
    -------
    callable
    """

    def objective(theta: np.ndarray) -> float:
        return continuous_loss(parameterization, theta, samples)

    return objective


def discrete_objective(problem: LinearizationProblem, requests: RolloutRequests) -> Objective:
    """theta -> mean l-bar of the learned controller over fixed requests (one worker reused,
    so every theta sees the same x0, v and noise).

    Parameters
    ----------
    problem : LinearizationProblem
    requests : RolloutRequests

    Returns
    -------
    callable
    """
    worker = problem.make_worker("learned")

    def objective(theta: np.ndarray) -> float:
        return discrete_loss(problem, requests, "learned", theta, worker)

    return objective


def probe_convexity(
    parameterization: Parameterization,
    objective: Objective,
    theta: np.ndarray,
    x: np.ndarray,
    v: np.ndarray,
    rng: np.random.Generator,
    *,
    num_lines: int = 4,
    num_points: int = 21,
    slice_points: int = 11,
    radius: float = 1.0,
    loss_name: str = "continuous",
) -> ConvexityProbe:
    """Probe a loss along random lines and on a 2-D slice through ``theta``.

    Directions are Gaussian in theta, scaled so that at t = +-1 the correction moves by an
    RMS of ``radius`` (input units) over the states ``x`` and virtual inputs ``v``; for a
    network the scale is found by a few fixed-point steps, since its correction is not
    linear in theta.

    Parameters
    ----------
    parameterization : Parameterization
    objective : callable
        theta -> loss (:func:`continuous_objective`, :func:`discrete_objective`).
    theta : (num_parameters,) array
        The centre theta0.
    x : (N, n) array
        States where the size of a step in theta is measured.
    v : (N, q) array
        Virtual inputs, likewise.
    rng : numpy.random.Generator
        Draws the directions.
    num_lines : int
        Random lines (>= 1).
    num_points : int
        Points per line (>= 5).
    slice_points : int
        Grid points per side of the slice (>= 3; 0 for no slice).
    radius : float
        RMS change of the correction at the ends (> 0).
    loss_name : str
        A label for reports.

    Returns
    -------
    ConvexityProbe

    Raises
    ------
    ValueError
        For bad settings, or a theta of the wrong shape or non-finite.

    Examples
    --------
    >>> objective = continuous_objective(problem.parameterization, samples)  # doctest: +SKIP
    >>> probe = probe_convexity(problem.parameterization, objective, theta, samples.x,
    ...                         samples.v, np.random.default_rng(0))  # doctest: +SKIP
    >>> probe.max_relative_residual < 1e-9  # linear in theta: exactly quadratic  # doctest: +SKIP
    True
    """
    theta = parameterization.check_parameters(theta)
    _check_probe_settings(num_lines, num_points, slice_points, radius)
    x, v = paired_samples(x, v)
    centre = _Centre(parameterization, objective, theta, x, v, radius, loss_name)
    steps = np.linspace(-1.0, 1.0, num_points)
    lines = tuple(_probe_line(centre, rng, steps) for _ in range(num_lines))
    slice_ = _probe_slice(centre, rng, slice_points) if slice_points else None
    return ConvexityProbe(loss_name, theta, float(radius), lines, slice_)


def _check_probe_settings(
    num_lines: int, num_points: int, slice_points: int, radius: float
) -> None:
    if num_lines < 1:
        raise ValueError(f"num_lines must be >= 1, got {num_lines}")
    if num_points < 5:
        raise ValueError(f"num_points must be >= 5, got {num_points}")
    if slice_points != 0 and slice_points < 3:
        raise ValueError(f"slice_points must be 0 (no slice) or >= 3, got {slice_points}")
    if not (math.isfinite(radius) and radius > 0):
        raise ValueError(f"radius must be finite and > 0, got {radius}")


class _Centre:
    """theta0 of a probe: scales directions around it and evaluates the loss."""

    def __init__(
        self,
        parameterization: Parameterization,
        objective: Objective,
        theta: np.ndarray,
        x: np.ndarray,
        v: np.ndarray,
        radius: float,
        loss_name: str,
    ):
        self.parameterization = parameterization
        self.objective = objective
        self.theta = theta
        self.x, self.v = x, v
        self.radius = radius
        self.loss_name = loss_name
        self.base = parameterization.correction(theta, x, v)

    def random_direction(self, rng: np.random.Generator) -> np.ndarray:
        """A Gaussian direction in theta, scaled by :meth:`scaled`."""
        return self.scaled(rng.standard_normal(self.parameterization.num_parameters))

    def scaled(self, direction: np.ndarray) -> np.ndarray:
        """``direction`` scaled so that theta0 + it moves the correction by RMS ``radius``
        (a few fixed-point steps: a network's correction is not linear in theta)."""
        scale = 1.0
        for _ in range(4):
            moved = (
                self.parameterization.correction(self.theta + scale * direction, self.x, self.v)
                - self.base
            )
            rms = float(np.sqrt(np.mean(moved * moved)))
            if rms == 0:
                raise ValueError("a probe direction does not move the correction on these samples")
            scale *= self.radius / rms
        return scale * direction

    def value(self, point: np.ndarray) -> float:
        """The loss at ``point``, checked finite."""
        loss = float(self.objective(point))
        if not math.isfinite(loss):
            raise ValueError(f"the {self.loss_name} loss is not finite at a probe point")
        return loss


def _probe_line(centre: _Centre, rng: np.random.Generator, steps: np.ndarray) -> LineProbe:
    """The loss along one random line and its quadratic fit."""
    direction = centre.random_direction(rng)
    losses = np.array([centre.value(centre.theta + t * direction) for t in steps])
    basis = np.stack([np.ones_like(steps), steps, steps**2], axis=1)
    coefficients, residual = _fit(basis, losses)
    return LineProbe(steps, losses, direction, coefficients, residual, np.diff(losses, 2))


def _probe_slice(centre: _Centre, rng: np.random.Generator, slice_points: int) -> SliceProbe:
    """The loss on a grid of a 2-D slice (orthogonal random directions) and its fit."""
    first, second = rng.standard_normal((2, centre.parameterization.num_parameters))
    second -= (second @ first) / (first @ first) * first
    d1, d2 = centre.scaled(first), centre.scaled(second)
    grid = np.linspace(-1.0, 1.0, slice_points)
    losses = np.array([[centre.value(centre.theta + a * d1 + b * d2) for b in grid] for a in grid])
    A, B = np.meshgrid(grid, grid, indexing="ij")
    a, b = A.ravel(), B.ravel()
    basis = np.stack([np.ones_like(a), a, b, a * a, a * b, b * b], axis=1)
    coefficients, residual = _fit(basis, losses.ravel())
    hessian = np.array(
        [[2 * coefficients[3], coefficients[4]], [coefficients[4], 2 * coefficients[5]]]
    )
    return SliceProbe(
        grid, grid, losses, np.stack([d1, d2]), coefficients, residual, np.linalg.eigvalsh(hessian)
    )


def _fitted_data(name: str, points: np.ndarray, probe: LineProbe | SliceProbe) -> dict:
    """``{name: points, losses, fit, relative_residual}`` of a line or slice, as lists."""
    return {
        name: points.tolist(),
        "losses": probe.losses.tolist(),
        "fit": probe.coefficients.tolist(),
        "relative_residual": probe.relative_residual,
    }


def _fit(basis: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares coefficients and ||values - fit|| / ||values - mean||."""
    coefficients, *_ = np.linalg.lstsq(basis, values, rcond=None)
    misfit = float(np.linalg.norm(values - basis @ coefficients))
    spread = float(np.linalg.norm(values - values.mean()))
    if spread == 0:
        return coefficients, 0.0 if misfit == 0 else math.inf
    return coefficients, misfit / spread
