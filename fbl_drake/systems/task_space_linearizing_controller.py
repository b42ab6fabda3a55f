"""u = A^+ (v - b) + (I - A^+ A) tau_0: feedback linearization of a frame's position."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from fbl_drake import checks
from fbl_drake.linearization.task_space_linearization import (
    TaskSpaceLinearization,
    TaskSpaceTerms,
)
from fbl_drake.systems.linearizing_controller import LinearizingController

#: Default bound on cond A(x) before its singular values are floored. Over the arm's X the
#: hand's A = J M^-1 B is conditioned 10-50; stretched out, thousands.
TASK_SPACE_MAX_CONDITION = 1e3


@dataclass(frozen=True)
class PostureTask:
    """The null-space term tau_0: computed torque toward a rest posture,

        tau_0 = B^-1 [M (kp (q_rest - q) - kd q') + ID(q, q', 0) - tau_e],

    i.e. the joint-space inverse dynamics of the model for the acceleration of a
    spring-damper toward ``rest`` (gravity, springs, friction and damping compensated).
    Projected on the null space of A it does not change y'' (the projection removes what
    would); it gives the redundant joints a damped motion toward ``rest`` instead of
    drifting (gravity alone there would let the elbow fall).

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


class TaskSpaceLinearizingController(LinearizingController):
    """Feedback linearization of y = h(q), a point's position, with more inputs than
    outputs: u = A^+ (v - b) + (I - A^+ A) tau_0.

    b, A come from a :class:`TaskSpaceLinearization` of the model (nominal, or the true
    rigid body for the ideal law). A^+ (v - b) is the least-norm input with A u = v - b,
    so the model's y'' = v; the null-space term (I - A^+ A) tau_0 (:class:`PostureTask`)
    moves the joints A does not see and leaves y'' unchanged. When cond A(x) exceeds
    ``max_condition`` (near a kinematic singularity: the arm stretched out), A's singular
    values are floored at sigma_max / ``max_condition`` before inverting, as
    :class:`~fbl_drake.systems.derived_linearizing_controller.DerivedLinearizingController`
    does: u stays bounded, the law is exact elsewhere, and the step is flagged on
    ``regularized`` and by :meth:`RegularizedStates`. The null-space projector is V_r V_r^T
    of A's row space either way. u = beta(x) + alpha(x) v with beta = -A^+ b + N tau_0 and
    alpha = A^+ (size m x q). Thread-safe: the linearization evaluates on a model context
    of the calling thread.

    Ports:
        x (input): the plant state (q, q'), size n.
        v (input): the virtual input, size q = 3.
        u (output): the plant input, size m (joint torques).
        regularized (output): 1.0 when A(x) was regularised, size 1.

    Args:
        linearization: the model's task-space linearization.
        posture: the null-space term (None: tau_0 = 0, the least-norm law alone).
        max_condition: the largest condition number of A(x) inverted as it is (> 1).

    Raises:
        ValueError: if ``max_condition`` is not a finite number > 1 or ``posture`` does not
            fit the model.
    """

    def __init__(
        self,
        linearization: TaskSpaceLinearization,
        posture: PostureTask | None = None,
        max_condition: float = TASK_SPACE_MAX_CONDITION,
    ):
        if not (math.isfinite(max_condition) and max_condition > 1):
            raise ValueError(f"max_condition must be a finite number > 1, got {max_condition!r}")
        m = linearization.num_inputs
        self._posture = None if posture is None else posture.validate(m)
        # The base declares v and u of one size; here v has q = 3 entries and u has m.
        LeafSystem.__init__(self)
        self._num_states, self._num_inputs = linearization.num_states, m
        self._num_outputs = linearization.num_outputs
        self._x_port = self.DeclareVectorInputPort("x", self._num_states)
        self._v_port = self.DeclareVectorInputPort("v", self._num_outputs)
        self._u_port = self.DeclareVectorOutputPort("u", m, self._calc_u)
        self.DeclareVectorOutputPort("regularized", 1, self._calc_regularized)
        self._linearization = linearization
        self._max_condition = float(max_condition)
        self._actuation_inv = np.linalg.pinv(linearization.actuation_matrix)

    @property
    def num_outputs(self) -> int:
        """q, the size of v."""
        return self._num_outputs

    @property
    def linearization(self) -> TaskSpaceLinearization:
        return self._linearization

    @property
    def posture(self) -> PostureTask | None:
        return self._posture

    @property
    def max_condition(self) -> float:
        return self._max_condition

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
        return self._actuation_inv @ (terms.mass_matrix @ acceleration + terms.bias_forces)

    def _decompose(self, x: np.ndarray) -> tuple:
        """(b, A^+ (regularised), the null-space projector N, whether regularised, the
        linearization's terms)."""
        terms = self._linearization.terms(x)
        b, A = terms.drift, terms.decoupling
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            nan = np.full((self._num_inputs, self._num_outputs), np.nan)
            return b, nan, np.full((self._num_inputs,) * 2, np.nan), False, terms
        U, s, Vt = np.linalg.svd(A, full_matrices=False)
        floor = s[0] / self._max_condition
        regularized = bool(s[-1] <= floor)
        s_inv = 1.0 / np.maximum(s, floor) if s[0] > 0 else np.zeros_like(s)
        null = np.eye(self._num_inputs) - Vt.T @ Vt
        return b, (Vt.T * s_inv) @ U.T, null, regularized, terms

    def CalcDecoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(beta(x), alpha(x)) with u = beta + alpha v: beta (m,), alpha (m, q)."""
        x = np.asarray(x, float)
        b, pinv, null, _, terms = self._decompose(x)
        return -pinv @ b + null @ self.NullSpaceTorque(x, terms), pinv

    def CalcControl(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        beta, alpha = self.CalcDecoupling(x)
        return beta + alpha @ np.asarray(v, float)

    def CalcDecouplings(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`CalcDecoupling` for states (N, n): beta (N, m), alpha (N, m, q)."""
        pairs = [self.CalcDecoupling(state) for state in np.atleast_2d(np.asarray(x, float))]
        return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])

    def IsRegularized(self, x: np.ndarray) -> bool:
        """True when A(x) is conditioned worse than ``max_condition`` (regularised)."""
        return self._decompose(np.asarray(x, float))[3]

    def RegularizedStates(self, x: np.ndarray) -> np.ndarray:
        """:meth:`IsRegularized` for states (N, n)."""
        _, A = self._linearization.drift_and_decoupling(np.atleast_2d(np.asarray(x, float)))
        flags = np.zeros(len(A), bool)
        finite = np.all(np.isfinite(A), axis=(1, 2))
        if finite.any():
            s = np.linalg.svd(A[finite], compute_uv=False)
            flags[finite] = s[:, -1] <= s[:, 0] / self._max_condition
        return flags

    def _calc_u(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(
            self.CalcControl(self._x_port.Eval(context), self._v_port.Eval(context))
        )

    def _calc_regularized(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, float(self.IsRegularized(self._x_port.Eval(context))))
