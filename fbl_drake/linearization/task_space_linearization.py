"""y = h(q), a frame's position in the world, linearized numerically from a MultibodyPlant."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable, MultibodyForces

from fbl_drake.linearization.xi_map import XiMap


@dataclass(frozen=True)
class TaskSpaceTerms:
    """The terms of one state's task-space linearization (one state, numpy).

    Attributes:
        position: h(q), the point's position in the world (3,).
        jacobian: J(q) = dh/dq, with respect to the generalized velocities (3, nv).
        velocity: y' = J q' (3,).
        drift: b(x) = J'q' + J M^-1 (tau_e - ID(q, q', 0)) (3,): y'' at u = 0.
        decoupling: A(x) = J M^-1 B (3, m).
        mass_matrix: M(q) (nv, nv).
        bias_forces: ID(q, q', 0) - tau_e: what the actuators must supply for q'' = 0,
            C q' - tau_g - tau_force-elements - tau_e (nv,).
    """

    position: np.ndarray
    jacobian: np.ndarray
    velocity: np.ndarray
    drift: np.ndarray
    decoupling: np.ndarray
    mass_matrix: np.ndarray
    bias_forces: np.ndarray


class TaskSpaceLinearization(XiMap):
    """y = h(q), the world position of a point fixed in one frame of a MultibodyPlant:
    gamma = 2 per coordinate, derived numerically at any number of joints.

    xi = (h_x, (J q')_x, h_y, (J q')_y, h_z, (J q')_z) (per output its value, then its
    derivative: the order of :class:`XiMap` and the reference model), and
    y'' = b(x) + A(x) u with

        b = J'q' + J M^-1 (tau_e(x) - ID(q, q', 0)),    A = J M^-1 B,

    where J is Drake's ``CalcJacobianTranslationalVelocity`` (with respect to v), J'q' its
    ``CalcBiasTranslationalAcceleration``, M ``CalcMassMatrix``, B ``MakeActuationMatrix``
    and ID(q, q', 0) = C q' - tau_g - tau_force-elements is ``CalcInverseDynamics`` at zero
    acceleration with the model's force elements (``CalcForceElementsContribution``:
    gravity, springs, joint damping). tau_e are the generalized forces from outside the
    plant (``generalized_forces``, e.g. the arm's friction). Every term is exact (no
    symbolic step, no differencing); :func:`check_task_space_derivatives` compares them
    with the plant's own time derivatives. Each thread evaluates on a model context of its
    own, so one linearization may serve several threads.

    Args:
        model: a finalized continuous MultibodyPlant with q' = v.
        frame_name: the frame the point is fixed in (e.g. ``right_hand``).
        point: the point's position in that frame (m; default its origin).
        generalized_forces: tau_e(x) (numpy, size nv); None: none.

    Raises:
        ValueError: if the model is not finalized or has nq != nv, the frame is unknown,
            or the point is not three finite numbers.
    """

    relative_degree = (2, 2, 2)

    def __init__(
        self,
        model: MultibodyPlant,
        frame_name: str,
        point: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0),
        generalized_forces: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        if not model.is_finalized():
            raise ValueError("TaskSpaceLinearization needs a finalized MultibodyPlant")
        nq, nv = model.num_positions(), model.num_velocities()
        if nq != nv:
            raise ValueError(f"model must have q' = v (nq == nv), got nq={nq}, nv={nv}")
        if not model.HasFrameNamed(frame_name):
            raise ValueError(f"the model has no frame named {frame_name!r}")
        point = np.asarray(point, float)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ValueError(f"point must be 3 finite numbers (m), got {point!r}")
        self._model, self._frame_name, self._point = model, frame_name, point.reshape(3, 1)
        self._frame = model.GetFrameByName(frame_name)
        self._generalized_forces = generalized_forces
        self._actuation = model.MakeActuationMatrix()
        self._nv = nv
        self.num_states, self.num_xi = 2 * nv, 6
        self.num_inputs, self.num_outputs = self._actuation.shape[1], 3
        self._per_thread = threading.local()

    @property
    def model(self) -> MultibodyPlant:
        return self._model

    @property
    def frame_name(self) -> str:
        return self._frame_name

    @property
    def point(self) -> np.ndarray:
        return self._point[:, 0].copy()

    @property
    def actuation_matrix(self) -> np.ndarray:
        return self._actuation

    def _scratch(self):
        scratch = getattr(self._per_thread, "scratch", None)
        if scratch is None:
            scratch = self._per_thread.scratch = (
                self._model.CreateDefaultContext(),
                MultibodyForces(self._model),
            )
        return scratch

    def _states(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        if x.shape[-1:] != (self.num_states,):
            raise ValueError(f"expected states of size {self.num_states}, got shape {x.shape}")
        return x

    def _kinematics(self, context) -> tuple[np.ndarray, np.ndarray]:
        """(h, J) at the context's q."""
        world = self._model.world_frame()
        position = self._model.CalcPointsPositions(context, self._frame, self._point, world)
        jacobian = self._model.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, self._frame, self._point, world, world
        )
        return position[:, 0], jacobian

    def terms(self, x: np.ndarray) -> TaskSpaceTerms:
        """Every term of the linearization at one state x = (q, q')."""
        x = self._states(x)
        if x.ndim != 1:
            raise ValueError(f"terms takes one state of size {self.num_states}, got {x.shape}")
        context, forces = self._scratch()
        model = self._model
        model.SetPositionsAndVelocities(context, x)
        position, jacobian = self._kinematics(context)
        world = model.world_frame()
        jdot_qdot = model.CalcBiasTranslationalAcceleration(
            context, JacobianWrtVariable.kV, self._frame, self._point, world, world
        )[:, 0]
        model.CalcForceElementsContribution(context, forces)
        bias = model.CalcInverseDynamics(context, np.zeros(self._nv), forces)
        if self._generalized_forces is not None:
            bias = bias - np.asarray(self._generalized_forces(x), float)
        mass = model.CalcMassMatrix(context)
        # One factorisation for both J M^-1 terms: solve M [a, W] = [-bias, B].
        solved = np.linalg.solve(mass, np.column_stack([-bias, self._actuation]))
        return TaskSpaceTerms(
            position=position,
            jacobian=jacobian,
            velocity=jacobian @ x[self._nv :],
            drift=jdot_qdot + jacobian @ solved[:, 0],
            decoupling=jacobian @ solved[:, 1:],
            mass_matrix=mass,
            bias_forces=bias,
        )

    def position(self, q: np.ndarray) -> np.ndarray:
        """h(q) for positions of shape (nv,) or (N, nv): shape (3,) or (N, 3)."""
        q = np.asarray(q, float)
        if q.shape[-1:] != (self._nv,):
            raise ValueError(f"expected positions of size {self._nv}, got shape {q.shape}")
        context, _ = self._scratch()
        rows = []
        for qi in np.atleast_2d(q):
            self._model.SetPositions(context, qi)
            rows.append(self._kinematics(context)[0])
        out = np.array(rows)
        return out[0] if q.ndim == 1 else out

    def xi(self, x: np.ndarray) -> np.ndarray:
        """xi = (h_x, y'_x, h_y, y'_y, h_z, y'_z) of states (n,) or (..., n)."""
        x = self._states(x)
        flat = x.reshape(-1, self.num_states)
        context, _ = self._scratch()
        out = np.empty((len(flat), 6))
        for i, state in enumerate(flat):
            self._model.SetPositionsAndVelocities(context, state)
            position, jacobian = self._kinematics(context)
            out[i, 0::2], out[i, 1::2] = position, jacobian @ state[self._nv :]
        return out.reshape(x.shape[:-1] + (6,))

    def drift_and_decoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(b, A) at states (n,) -> (3,), (3, m), or (N, n) -> (N, 3), (N, 3, m)."""
        x = self._states(x)
        if x.ndim == 1:
            terms = self.terms(x)
            return terms.drift, terms.decoupling
        pairs = [self.terms(state) for state in x.reshape(-1, self.num_states)]
        b = np.array([t.drift for t in pairs]).reshape(x.shape[:-1] + (3,))
        A = np.array([t.decoupling for t in pairs]).reshape(x.shape[:-1] + (3, self.num_inputs))
        return b, A

    def state_with_xi(
        self, xi: np.ndarray, guess: np.ndarray, fixed: Sequence[int] = ()
    ) -> np.ndarray:
        """A state with xi(x) = ``xi`` near ``guess``: Gauss-Newton steps of least norm
        on q (inverse kinematics from the guess's posture), then q' = J^+ y' + (I - J^+ J)
        q'_guess (the guess's joint rates in the null space kept). With entries ``fixed``
        (held at the guess's), :meth:`XiMap.state_with_xi`'s solve.

        Raises:
            ValueError: if no posture within 1e-8 m of the position was found (out of
                reach from the guess).
        """
        if len(fixed):
            return super().state_with_xi(xi, guess, fixed)
        xi, guess = np.asarray(xi, float), self._states(guess).copy()
        if xi.shape != (6,):
            raise ValueError(f"xi must have 6 entries, got shape {xi.shape}")
        target, rate = xi[0::2], xi[1::2]
        q, context = guess[: self._nv].copy(), self._scratch()[0]
        for _ in range(50):
            self._model.SetPositions(context, q)
            position, jacobian = self._kinematics(context)
            error = target - position
            if np.max(np.abs(error)) < 1e-12:
                break
            q = q + np.linalg.lstsq(jacobian, error, rcond=1e-10)[0]
        self._model.SetPositions(context, q)
        position, jacobian = self._kinematics(context)
        residual = float(np.max(np.abs(target - position)))
        if residual > 1e-8:
            raise ValueError(
                f"no posture with the hand at {target} found from the guess (residual "
                f"{residual:.3g} m)"
            )
        pinv = np.linalg.pinv(jacobian)
        qdot = pinv @ rate + (np.eye(self._nv) - pinv @ jacobian) @ guess[self._nv :]
        return np.concatenate([q, qdot])


def check_task_space_derivatives(
    linearization: TaskSpaceLinearization,
    plant: MultibodyPlant,
    states: np.ndarray,
    inputs: np.ndarray,
    generalized_forces: Callable[[np.ndarray], np.ndarray] | None = None,
    step: float = 1e-5,
) -> dict[str, float]:
    """The largest errors of ``linearization`` against ``plant``'s own dynamics.

    For each state x = (q, q') of ``states`` and each u of ``inputs`` (and u = 0 and each
    unit input, for b and A by columns), the plant's v'(u) comes from its
    ``EvalTimeDerivatives`` (actuation u, applied generalized force tau_e(x)), the point's
    position from its ``CalcPointsPositions``; then y' is a central difference of h along
    q' (h(q + eps q') - h(q - eps q')) / 2 eps, and y'' a central difference of y'(x) = J q'
    (the plant's Jacobian, which the first check compares with h) along the motion
    x' = (q', v'(u)). None of it uses the linearization's J'q', M, b or A.

    Args:
        linearization: the linearization to check.
        plant: a finalized continuous MultibodyPlant of the same model (its own context).
        states: states (N, n).
        inputs: inputs (K, m), besides u = 0 and the unit inputs; inside the actuators'
            effort limits, to which the plant clamps its actuation (y'' is affine in u
            only there).
        generalized_forces: tau_e(x) applied to the plant (None: none).
        step: eps of the central differences.

    Returns:
        ``velocity``: max |J q' - difference of h|; ``drift``: max |b - y''(0)|;
        ``decoupling``: max |A e_i - (y''(e_i) - y''(0))|; ``affine``: max |b + A u -
        y''(u)| over ``inputs``; ``max``: the largest of the four.
    """
    context = plant.CreateDefaultContext()
    frame, world = plant.GetFrameByName(linearization.frame_name), plant.world_frame()
    point, nv = linearization.point.reshape(3, 1), plant.num_velocities()
    m = linearization.num_inputs

    def position(q):
        plant.SetPositions(context, q)
        return plant.CalcPointsPositions(context, frame, point, world)[:, 0]

    def rate(x):  # y' = d/dt h(q + t q'), by a central difference of the plant's h
        q, qdot = x[:nv], x[nv:]
        return (position(q + step * qdot) - position(q - step * qdot)) / (2 * step)

    def acceleration(x, u):
        plant.SetPositionsAndVelocities(context, x)
        plant.get_actuation_input_port().FixValue(context, u)
        tau_e = np.zeros(nv) if generalized_forces is None else generalized_forces(x)
        plant.get_applied_generalized_force_input_port().FixValue(context, tau_e)
        xdot = plant.EvalTimeDerivatives(context).CopyToVector()
        return (jacobian_rate(x + step * xdot) - jacobian_rate(x - step * xdot)) / (2 * step)

    def jacobian_rate(x):  # y' = J q', with the plant's own Jacobian
        plant.SetPositionsAndVelocities(context, x)
        jacobian = plant.CalcJacobianTranslationalVelocity(
            context, JacobianWrtVariable.kV, frame, point, world, world
        )
        return jacobian @ x[nv:]

    errors = dict.fromkeys(("velocity", "drift", "decoupling", "affine"), 0.0)
    for x in np.atleast_2d(np.asarray(states, float)):
        terms = linearization.terms(x)
        errors["velocity"] = max(errors["velocity"], np.max(np.abs(terms.velocity - rate(x))))
        y0 = acceleration(x, np.zeros(m))
        errors["drift"] = max(errors["drift"], np.max(np.abs(terms.drift - y0)))
        for i in range(m):
            column = acceleration(x, np.eye(m)[i]) - y0
            error = np.max(np.abs(terms.decoupling[:, i] - column))
            errors["decoupling"] = max(errors["decoupling"], error)
        for u in np.atleast_2d(np.asarray(inputs, float)):
            affine = terms.drift + terms.decoupling @ u - acceleration(x, u)
            errors["affine"] = max(errors["affine"], np.max(np.abs(affine)))
    errors = {name: float(value) for name, value in errors.items()}
    errors["max"] = max(errors.values())
    return errors
