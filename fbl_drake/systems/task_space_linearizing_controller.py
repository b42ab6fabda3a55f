"""u = A^+ (v - b) + (I - A^+ A) tau_0: feedback linearization of a frame's position."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fbl_drake import checks
from fbl_drake.linearization.task_space_linearization import (
    TaskSpaceLinearization,
    TaskSpaceTerms,
)
from fbl_drake.systems.regularizing_controller import RegularizingController

#: Default bound on cond(A R) before its singular values are floored. Over the arm's X the
#: hand's A R (the inertia metric) is conditioned 2.7-6.4; 1e-4 rad from a singular
#: posture 1.8e4, 0.01 rad from it 182 (docs/task_space.md).
TASK_SPACE_MAX_CONDITION = 1e3


@dataclass(frozen=True)
class PostureTask:
    """The null-space term tau_0: computed torque toward a rest posture,

        tau_0 = B^-1 [(M + H) (kp (q_rest - q) - kd q') + ID(q, q', 0) - tau_e],

    i.e. the joint-space inverse dynamics of the model for the acceleration of a
    spring-damper toward ``rest`` (gravity, springs, friction and damping compensated).
    Projected on the null space of A it does not change y'' (the projection removes what
    would); it gives the redundant joints a damped motion toward ``rest`` instead of
    drifting (gravity alone there would let the elbow fall). H is the controller's
    ``hold_inertia`` (zero unless given).

    Args:
        rest: q_rest, one angle per joint (rad).
        stiffness: kp (1/s², >= 0).
        damping: kd (1/s, >= 0); 2 sqrt(kp) is critical for one decoupled joint.
    """

    rest: tuple[float, ...]
    stiffness: float = 10.0
    damping: float = 2.0 * math.sqrt(10.0)

    def validate(self, num_joints: int) -> PostureTask:
        """Raise ValueError naming a bad setting; return self."""
        rest = np.asarray(self.rest, float)
        if rest.shape != (num_joints,) or not np.all(np.isfinite(rest)):
            raise ValueError(
                f"posture rest must be {num_joints} finite angles (rad), got {self.rest!r}"
            )
        checks.non_negative("posture stiffness", self.stiffness, unit="1/s²")
        checks.non_negative("posture damping", self.damping, unit="1/s")
        return self


#: The metrics in which u's norm is least: ``inertia`` u^T B^T M^-1 B u, ``euclidean`` u^T u.
METRICS = ("inertia", "euclidean")


class TaskSpaceLinearizingController(RegularizingController):
    """Feedback linearization of y = h(q), a point's position, with more inputs than
    outputs: u = A^+ (v - b) + (I - A^+ A) tau_0.

    b, A come from a :class:`TaskSpaceLinearization` of the model (nominal, or the true
    rigid body for the ideal law). A^+ (v - b) is the input of least norm with A u = v - b,
    so the model's y'' = v, and the null-space term (I - A^+ A) tau_0
    (:class:`PostureTask`) moves the joints A does not see and leaves y'' unchanged
    (A (I - A^+ A) = 0). The norm is a choice (``metric``):

    - ``inertia`` (the default): the least u^T G u with G = B^T M^-1 B, the kinetic metric
      of the accelerations u causes (Gauss's least constraint). For B = I this is the
      operational-space law u = J^T Lambda (v - b) + (I - J^T Lambda A) tau_0 with
      Lambda = (J M^-1 J^T)^-1, its projector the dynamically consistent one.
    - ``euclidean``: the least u^T u, A^+ the Moore-Penrose inverse. On the arm it asks
      the light wrist for most of the hand's acceleration (its torques are the cheapest),
      so the wrist spins at thousands of rad/s² and tracking diverges even at a 0.1 ms
      hold (docs/task_space.md).

    Both are computed as u = R (A R)^+ (v - b) + R (I - P) R^-1 tau_0, with R R^T = G^-1
    (Cholesky; R = I for the Euclidean metric) and P = V V^T the projector on the row
    space of A R, from one SVD of A R. When cond(A R) exceeds ``max_condition`` (near a
    kinematic singularity: the arm stretched out), the singular values are floored at
    sigma_max / ``max_condition`` before inverting, as
    :class:`~fbl_drake.systems.derived_linearizing_controller.DerivedLinearizingController`
    does: u stays bounded, the law is exact elsewhere, and the step is flagged on
    ``regularized`` and by :meth:`RegularizedStates`. u = beta(x) + alpha(x) v with
    beta = -alpha b + N tau_0 and alpha = R (A R)^+ (size m x q). Thread-safe: the
    linearization evaluates on a model context of the calling thread.

    H = diag(``hold_inertia``) is for a law whose u is held over a sample period dt: a
    joint whose damping d stops it well within the hold (the arm's wrist: 1 ms against
    50 ms) turns a held torque into a rate, not an acceleration, so per unit of
    acceleration over the hold it costs about M_ii + d_i dt / 2 (the arm's
    ``input_scale``). H enters only the posture task's inertia (M + H), never b, A or the
    metric: the law stays exact for the model. (In the metric too, G = B^T (M + H)^-1 B,
    it tracked the circle worse: 43 against 30 mm RMS for the ideal law.)

    Ports:
        x (input): the plant state (q, q'), size n.
        v (input): the virtual input, size q = 3.
        u (output): the plant input, size m (joint torques).
        regularized (output): 1.0 when A(x) was regularised, size 1.

    Args:
        linearization: the model's task-space linearization.
        posture: the null-space term (None: tau_0 = 0, the least-norm law alone).
        max_condition: the largest condition number of A R inverted as it is (> 1).
        metric: ``inertia`` or ``euclidean``, the norm of u that is least.
        hold_inertia: H's diagonal, one per joint (kg·m², >= 0; None: zero).

    Raises:
        ValueError: if ``max_condition`` is not a finite number > 1, ``metric`` is not one
            of :data:`METRICS`, or ``posture`` does not fit the model.
    """

    def __init__(
        self,
        linearization: TaskSpaceLinearization,
        posture: PostureTask | None = None,
        max_condition: float = TASK_SPACE_MAX_CONDITION,
        metric: str = "inertia",
        hold_inertia: tuple[float, ...] | None = None,
    ):
        super().__init__(linearization, max_condition)
        self._metric = checks.one_of("metric", metric, METRICS)
        m, nv = linearization.num_inputs, linearization.num_states // 2
        self._posture = None if posture is None else posture.validate(m)
        hold = np.zeros(nv) if hold_inertia is None else np.asarray(hold_inertia, float)
        if hold.shape != (nv,) or not np.all(np.isfinite(hold) & (hold >= 0)):
            raise ValueError(f"hold_inertia must be {nv} finite numbers >= 0, got {hold_inertia!r}")
        self._hold_inertia = np.diag(hold)
        self._actuation = linearization.actuation_matrix
        self._actuation_inv = np.linalg.pinv(self._actuation)

    @property
    def posture(self) -> PostureTask | None:
        return self._posture

    @property
    def metric(self) -> str:
        return self._metric

    def NullSpaceTorque(self, x: np.ndarray, terms: TaskSpaceTerms | None = None) -> np.ndarray:
        """tau_0(x), before projection (zeros without a posture task)."""
        x = np.asarray(x, float)
        if self._posture is None:
            return np.zeros(self._num_inputs)
        terms = terms or self._linearization.terms(x)
        nv = len(terms.bias_forces)
        q, qdot = x[:nv], x[nv:]
        p = self._posture
        acceleration = p.stiffness * (np.asarray(p.rest) - q) - p.damping * qdot
        inertia = terms.mass_matrix + self._hold_inertia
        return self._actuation_inv @ (inertia @ acceleration + terms.bias_forces)

    def _metric_root(self, terms: TaskSpaceTerms) -> np.ndarray:
        """R with R R^T = G^-1 (lower triangular), G the metric."""
        if self._metric == "euclidean":
            return np.eye(self._num_inputs)
        B = self._actuation
        G = B.T @ np.linalg.solve(terms.mass_matrix, B)
        return np.linalg.cholesky(np.linalg.inv(G))

    def _decompose(self, x: np.ndarray) -> tuple:
        """(b, alpha = R (A R)^+ (regularised), the null-space projector N, whether
        regularised, the linearization's terms)."""
        terms = self._linearization.terms(x)
        b, A = terms.drift, terms.decoupling
        m, q = self._num_inputs, self._num_outputs
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            return b, np.full((m, q), np.nan), np.full((m, m), np.nan), False, terms
        R = self._metric_root(terms)
        U, s, Vt = np.linalg.svd(A @ R, full_matrices=False)
        floor = s[0] / self._max_condition
        regularized = bool(s[-1] <= floor)
        s_inv = 1.0 / np.maximum(s, floor) if s[0] > 0 else np.zeros_like(s)
        RV = R @ Vt.T
        null = np.eye(m) - RV @ np.linalg.solve(R.T, Vt.T).T  # R (I - V V^T) R^-1
        return b, (RV * s_inv) @ U.T, null, regularized, terms

    def CalcDecoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(beta(x), alpha(x)) with u = beta + alpha v: beta (m,), alpha (m, q)."""
        x = np.asarray(x, float)
        b, alpha, null, _, terms = self._decompose(x)
        return -alpha @ b + null @ self.NullSpaceTorque(x, terms), alpha

    def CalcControl(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        beta, alpha = self.CalcDecoupling(x)
        return beta + alpha @ np.asarray(v, float)

    def IsRegularized(self, x: np.ndarray) -> bool:
        """True when A(x) R is conditioned worse than ``max_condition`` (regularised)."""
        return self._decompose(np.asarray(x, float))[3]

    def RegularizedStates(self, x: np.ndarray) -> np.ndarray:
        """:meth:`IsRegularized` for states (N, n)."""
        return np.array([self.IsRegularized(state) for state in np.atleast_2d(x)], bool)
