"""The continuous problem P on samples of a model's y^(gamma) = A_p(x) u + b_p(x) over X x V.

The continuous problem P of the paper (Section III-A) weighs the loss of a correction by
x ~ X and v ~ V. Everything the analysis needs from a model at a sample (x, v) is held here:
A_p(x) and b_p(x) of the model (from its linearizing controller: A_p = alpha^-1 and
b_p = -A_p beta, since u = beta + alpha v gives y^(gamma) = v), and the nominal input
u_m(x, v) the learned correction is added to. The loss of P is then

    L(theta) = E || A_p (u_m + Delta u_theta) + b_p - v ||²,

evaluated by :func:`continuous_loss` for any parameterization. For a correction linear in
theta (Delta u = Psi theta, Psi = I_q (x) psi^T) it is the quadratic
L(theta) = theta^T W theta - 2 theta^T F + d of :func:`loss_quadratic`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.rollout_requests import sample_unit_ball

MODELS = ("ideal", "nominal")


@dataclass(frozen=True, eq=False)
class PlantSamples:
    """A model's y^(gamma) = A_p(x) u + b_p(x), and the nominal input, at N samples.

    Attributes
    ----------
    x : (N, n) array
        States.
    v : (N, q) array
        Virtual inputs.
    a_p : (N, q, m) array
        The model's decoupling matrix A_p(x) at each state (m >= q inputs).
    b_p : (N, q) array
        The model's drift term b_p(x) at each state.
    u_nominal : (N, m) array
        The nominal controller's input u_m(x, v), to which the correction is added.
    model : str
        Which model A_p and b_p belong to: ``ideal`` (the true plant) or ``nominal``.
    """

    x: np.ndarray
    v: np.ndarray
    a_p: np.ndarray
    b_p: np.ndarray
    u_nominal: np.ndarray
    model: str = "ideal"

    def __post_init__(self) -> None:
        N = len(self.x)
        if N == 0:
            raise ValueError("PlantSamples needs at least one sample, got none")
        q, m = self.v.shape[-1], self.u_nominal.shape[-1]
        shapes = {
            "v": (self.v.shape, (N, q)),
            "a_p": (self.a_p.shape, (N, q, m)),
            "b_p": (self.b_p.shape, (N, q)),
            "u_nominal": (self.u_nominal.shape, (N, m)),
        }
        for name, (shape, expected) in shapes.items():
            if shape != expected:
                raise ValueError(f"PlantSamples.{name} has shape {shape}, expected {expected}")
        for name in ("x", "v", "a_p", "b_p", "u_nominal"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"PlantSamples.{name} holds non-finite values")

    @property
    def num_samples(self) -> int:
        return len(self.x)

    @property
    def num_inputs(self) -> int:
        """m, the size of u."""
        return self.u_nominal.shape[-1]

    @property
    def num_outputs(self) -> int:
        """q, the size of v."""
        return self.v.shape[-1]

    @property
    def target_correction(self) -> np.ndarray:
        """(N, m) the correction that linearizes the model exactly at each sample:
        u_p(x, v) - u_m(x, v), with u_p = A_p^-1 (v - b_p) the model's linearizing input
        (A_p^+ (v - b_p), the minimum-norm one, when A_p is wide)."""
        if self.num_inputs == self.num_outputs:
            u_model = np.linalg.solve(self.a_p, (self.v - self.b_p)[..., None])[..., 0]
        else:
            u_model = (np.linalg.pinv(self.a_p) @ (self.v - self.b_p)[..., None])[..., 0]
        return u_model - self.u_nominal

    def subset(self, rows: np.ndarray | slice) -> PlantSamples:
        """The samples at ``rows`` (an index array or a slice)."""
        return PlantSamples(
            self.x[rows],
            self.v[rows],
            self.a_p[rows],
            self.b_p[rows],
            self.u_nominal[rows],
            self.model,
        )


def plant_samples(
    problem: LinearizationProblem, x: np.ndarray, v: np.ndarray, model: str = "ideal"
) -> PlantSamples:
    """A_p, b_p of ``model`` and the nominal input u_m at given samples (x_i, v_i).

    Parameters
    ----------
    problem : LinearizationProblem
        Its ``make_controller`` gives the linearizing controllers of the models.
    x : (N, n) array
        States.
    v : (N, q) array
        Virtual inputs.
    model : {"ideal", "nominal"}
        ``ideal``: A_p, b_p of the true plant (the simulation's truth); ``nominal``: of the
        rough model a user has.

    Returns
    -------
    PlantSamples

    Raises
    ------
    ValueError
        For an unknown ``model``, mismatched or empty samples, non-finite values, or a
        state where the model's decoupling matrix is singular.

    Examples
    --------
    >>> samples = plant_samples(problem, x, v)  # doctest: +SKIP
    >>> samples.a_p.shape  # doctest: +SKIP
    (1000, 2, 2)
    """
    if model not in MODELS:
        raise ValueError(f"unknown model {model!r}; expected one of {MODELS}")
    x, v = paired_samples(x, v)
    q = problem.num_outputs
    if v.shape[1] != q:
        raise ValueError(f"virtual inputs must have {q} entries (q), got shape {v.shape}")
    for name, values in (("x", x), ("v", v)):
        if not np.all(np.isfinite(values)):
            raise ValueError(f"plant_samples: {name} holds non-finite values")
    beta, alpha = problem.make_controller(model).CalcDecouplings(x)
    finite = np.all(np.isfinite(alpha), axis=(1, 2))
    singular = ~finite
    singular[finite] = np.linalg.cond(alpha[finite]) > 1e12
    if singular.any():
        i = int(np.argmax(singular))
        raise ValueError(
            f"the {model} model's decoupling matrix is singular at sample {i}, x = {x[i]}"
        )
    # alpha = A_p^-1, or A_p^+ (m x q) for a wide A_p of full row rank: (A_p^+)^+ = A_p.
    a_p = np.linalg.inv(alpha) if q == problem.num_inputs else np.linalg.pinv(alpha)
    b_p = -_apply(a_p, beta)
    beta_m, alpha_m = problem.make_controller("nominal").CalcDecouplings(x)
    u_m = beta_m + _apply(alpha_m, v)
    return PlantSamples(x, v, a_p, b_p, u_m, model)


def _apply(matrices: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """matrices[i] @ vectors[i] for each i (a stacked matmul: the same digits as one
    sample at a time, which einsum does not give)."""
    return (matrices @ vectors[..., None])[..., 0]


def sample_plant(
    problem: LinearizationProblem,
    rng: np.random.Generator,
    num_samples: int,
    model: str = "ideal",
) -> PlantSamples:
    """:func:`plant_samples` at x ~ X (the problem's state box) and v uniform on the ball V
    (radius ``problem.virtual_input_radius``).

    Parameters
    ----------
    problem : LinearizationProblem
    rng : numpy.random.Generator
        The generator of the draws.
    num_samples : int
        N, at least 1.
    model : {"ideal", "nominal"}

    Returns
    -------
    PlantSamples

    Raises
    ------
    ValueError
        If ``num_samples`` < 1 (and as :func:`plant_samples`).
    """
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    x = problem.state_box.sample(rng, num_samples)
    v = problem.virtual_input_radius * sample_unit_ball(rng, (num_samples,), problem.num_outputs)
    return plant_samples(problem, x, v, model)


def continuous_loss(
    parameterization: Parameterization, theta: np.ndarray, samples: PlantSamples
) -> float:
    """The loss of P on samples: mean || A_p (u_m + Delta u_theta) + b_p - v ||².

    Works for every parameterization (linear bases and networks) through its
    ``correction(theta, x, v)``.

    Parameters
    ----------
    parameterization : Parameterization
    theta : (num_parameters,) array
    samples : PlantSamples

    Returns
    -------
    float

    Raises
    ------
    ValueError
        If ``theta`` has the wrong shape or non-finite entries.

    Examples
    --------
    >>> continuous_loss(problem.parameterization, theta, samples)  # doctest: +SKIP
    0.0123
    """
    theta = parameterization.check_parameters(theta)
    correction = parameterization.correction(theta, samples.x, samples.v)
    return float(np.mean(_squared_residual(samples, samples.u_nominal + correction)))


@dataclass(frozen=True, eq=False)
class LossQuadratic:
    """L(theta) = theta^T W theta - 2 theta^T F + d on samples, for a linear correction.

    Attributes
    ----------
    W : (q D, q D) array
        E[Psi^T A_p^T A_p Psi], half the Hessian of L (D = K (1 + q), theta output by output).
    F : (q D,) array
        E[Psi^T A_p^T A_p Delta*], with Delta* the correction that linearizes the model.
    d : float
        E[|| A_p Delta* ||²] = L(0), the loss of the nominal controller.
    num_samples : int
    """

    W: np.ndarray
    F: np.ndarray
    d: float
    num_samples: int

    def __call__(self, theta: np.ndarray) -> float:
        """L(theta) from the quadratic form (loses digits to cancellation near the optimum
        of an ill-conditioned W: :func:`continuous_loss` evaluates it directly)."""
        theta = np.asarray(theta, float)
        return float(theta @ self.W @ theta - 2.0 * theta @ self.F + self.d)


def loss_quadratic(parameterization: LinearCorrection, samples: PlantSamples) -> LossQuadratic:
    """W, F and d of the loss of P on samples (one pass, in chunks of samples).

    Blocks (i, j) of W are E[(A_p^T A_p)_ij psi psi^T]; block i of F is
    E[(A_p^T A_p Delta*)_i psi].

    Parameters
    ----------
    parameterization : LinearCorrection
    samples : PlantSamples

    Returns
    -------
    LossQuadratic

    Raises
    ------
    ValueError
        If the parameterization is not a LinearCorrection for these samples' inputs, or
        the design is not finite at some sample.

    Examples
    --------
    >>> quadratic = loss_quadratic(problem.parameterization, samples)  # doctest: +SKIP
    >>> quadratic(np.zeros(quadratic.F.size)) == quadratic.d  # doctest: +SKIP
    True
    """
    check_linear(parameterization, samples.num_inputs)
    q, D = parameterization.num_inputs, parameterization.num_design
    W, F, d = np.zeros((q * D, q * D)), np.zeros(q * D), 0.0
    target = samples.target_correction
    for start in range(0, samples.num_samples, CHUNK_ROWS):
        rows = slice(start, min(start + CHUNK_ROWS, samples.num_samples))
        psi = finite_design(parameterization, samples.x[rows], samples.v[rows], start)
        a = samples.a_p[rows]
        m = np.einsum("nki,nkj->nij", a, a)
        m_target = np.einsum("nij,nj->ni", m, target[rows])
        for i in range(q):
            F[i * D : (i + 1) * D] += psi.T @ m_target[:, i]
            for j in range(i, q):
                block = (psi * m[:, i, j, None]).T @ psi
                W[i * D : (i + 1) * D, j * D : (j + 1) * D] += block
                if j != i:
                    W[j * D : (j + 1) * D, i * D : (i + 1) * D] += block.T
        a_target = np.einsum("nij,nj->ni", a, target[rows])
        d += float(np.sum(a_target * a_target))
    N = samples.num_samples
    return LossQuadratic(W / N, F / N, d / N, N)


#: Rows of psi evaluated at once (bounds the memory of a pass over many samples).
CHUNK_ROWS = 8192


def check_linear(parameterization: Parameterization, num_inputs: int) -> LinearCorrection:
    """``parameterization`` if it is a LinearCorrection with ``num_inputs`` inputs.

    Raises
    ------
    ValueError
        Otherwise, naming what was given.
    """
    if not isinstance(parameterization, LinearCorrection):
        raise ValueError(
            "this analysis needs a correction linear in theta (a LinearCorrection), got "
            f"{type(parameterization).__name__}; use the convexity probe for other families"
        )
    if parameterization.num_inputs != num_inputs:
        raise ValueError(
            f"the correction has {parameterization.num_inputs} inputs, the samples {num_inputs}"
        )
    return parameterization


def paired_samples(x: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States and virtual inputs as 2-D float arrays, as many of each (at least one).

    Raises
    ------
    ValueError
        If their numbers differ or there are none.
    """
    x, v = np.atleast_2d(np.asarray(x, float)), np.atleast_2d(np.asarray(v, float))
    if len(x) != len(v) or len(x) == 0:
        raise ValueError(
            f"need equally many states and virtual inputs (> 0), got {len(x)} and {len(v)}"
        )
    return x, v


def finite_design(
    parameterization: LinearCorrection, x: np.ndarray, v: np.ndarray, offset: int = 0
) -> np.ndarray:
    """psi(x, v) of rows of samples, checked finite.

    Raises
    ------
    ValueError
        Naming the first sample (counted from ``offset``) where psi is not finite.
    """
    psi = parameterization.design(x, v)
    bad = ~np.all(np.isfinite(psi), axis=-1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"the design psi is not finite at sample {offset + i} (x = {x[i]}, v = {v[i]}): "
            "check the features and basis there"
        )
    return psi


def _squared_residual(samples: PlantSamples, u: np.ndarray) -> np.ndarray:
    """(N,) || A_p u + b_p - v ||² at each sample."""
    residual = np.einsum("nij,nj->ni", samples.a_p, u) + samples.b_p - samples.v
    return np.sum(residual * residual, axis=-1)
