"""The linearizing controller of a mechanical model: u = M(q) v + C(q, q') q' - tau_g(q) + ..."""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces_
from pydrake.systems.framework import BasicVector_, Context
from pydrake.systems.scalar_conversion import TemplateSystem

from fbl_drake.drake_templates import InstantiateTemplate
from fbl_drake.systems.inverse_dynamics_linearizing_controller import (
    InverseDynamicsLinearizingController,
)
from fbl_drake.systems.joint_friction import JointFriction
from fbl_drake.systems.linearizing_controller import SCALARS, LinearizingController_


class _ModelAtState:
    """A context of the model set to one state x, and the model's force elements at x."""

    def __init__(self, context: Context, forces) -> None:
        self.context, self.forces = context, forces


@TemplateSystem.define(
    "MultibodyLinearizingController_", T_list=SCALARS, scope=sys.modules[__name__]
)
def MultibodyLinearizingController_(T):
    class MultibodyLinearizingControllerImpl(LinearizingController_[T]):
        """Feedback linearization of y = q from a (possibly wrong) MultibodyPlant model.

        u = B^-1 [M(q) v + C(q, q') q' - tau_g(q) - tau_fe(q, q') - tau_e(x)], where tau_fe
        collects the model's force elements and joint damping, and tau_e the generalized
        forces the model feels from outside the MultibodyPlant (``generalized_forces``,
        e.g. a :class:`~fbl_drake.systems.joint_friction.JointFriction` block's), so the
        model's q'' equals v. Built on the nominal model this is the nominal controller
        u_m = beta_m + alpha_m v; built on the true plant it is the ideal controller.

        Ports:
            x (input): the plant state (q, q'), size 2 nq.
            v (input): the virtual input, size nq.
            u (output): joint torques, size nq.

        It computes what Drake's ``InverseDynamics`` (mode ``kInverseDynamics``) computes,
        to round-off (a test checks this), with the port names of this library, the
        actuation matrix inverted, and :meth:`CalcControl` / :meth:`CalcDecoupling` for
        use outside a diagram. The model's parameters are fixed when the block is built.
        Every evaluation, through a port or a numpy method, first sets a context of the
        model that belongs to the calling thread to its x, so outputs never go stale and
        two contexts, or two threads, never share one. (A cache entry per Context did the
        same at the cost of one more Python call per evaluation: 6 per 0.25 s rollout.)
        Scalar-convertible: ``ToAutoDiffXd()`` converts the model too (a
        ``generalized_forces`` function must then accept AutoDiffXd states, as
        :meth:`JointFriction.CalcFriction` does).

        Args:
            model: a finalized continuous MultibodyPlant with q' = v and a square,
                invertible actuation matrix.
            generalized_forces: tau_e(x), applied generalized forces of the model besides
                its force elements (numpy, size nv); None: none.
            model_context: a (float) Context of ``model`` whose parameters are the
                model's (masses and inertias set by Drake's ``RigidBody`` API, as
                ``MultibodyFamily``'s nominal model has them): copied into every context
                of the model the block makes (``SetTimeStateAndParametersFrom``, also
                into AutoDiffXd ones); None: the model's defaults.

        Raises:
            ValueError: if the model is not finalized, has nq != nv, or its actuation
                matrix is not square and invertible (the decoupling matrix would be
                singular).
        """

        def _construct(
            self,
            model: MultibodyPlant,
            generalized_forces: Callable[[np.ndarray], np.ndarray] | None = None,
            model_context: Context | None = None,
            converter=None,
        ) -> None:
            if not model.is_finalized():
                raise ValueError("MultibodyLinearizingController needs a finalized MultibodyPlant")
            nq, nv = model.num_positions(), model.num_velocities()
            if nq != nv:
                raise ValueError(f"model must have q' = v (nq == nv), got nq={nq}, nv={nv}")
            actuation = model.MakeActuationMatrix()
            if actuation.shape != (nv, nv) or abs(np.linalg.det(actuation)) < 1e-12:
                raise ValueError(
                    f"actuation matrix of shape {actuation.shape} must be square and "
                    "invertible: the model is not fully actuated, so the decoupling matrix "
                    "is singular"
                )
            if model_context is not None:
                model.ValidateContext(model_context)
            inverse = np.linalg.inv(actuation)
            Impl._setup(self, model, inverse, generalized_forces, model_context, converter)

        def _construct_copy(self, other, converter=None) -> None:
            model = other._model.ToScalarType[T]()
            Impl._setup(
                self,
                model,
                other._actuation_inv,
                other._generalized_forces,
                other._model_context,
                converter,
            )

        def _setup(
            self, model, actuation_inv, generalized_forces, model_context, converter
        ) -> None:
            nv = model.num_velocities()
            LinearizingController_[T].__init__(self, 2 * nv, nv, converter=converter)
            self._model = model
            self._actuation_inv = actuation_inv
            self._nv = nv
            self._generalized_forces = generalized_forces
            self._model_context = model_context
            self._per_thread = threading.local()

        @property
        def model(self) -> MultibodyPlant:
            return self._model

        def _new_model_at_state(self) -> _ModelAtState:
            context = self._model.CreateDefaultContext()
            if self._model_context is not None:
                context.SetTimeStateAndParametersFrom(self._model_context)
            return _ModelAtState(context, MultibodyForces_[T](self._model))

        def _set_state(self, scratch: _ModelAtState, x: np.ndarray) -> _ModelAtState:
            self._model.SetPositionsAndVelocities(scratch.context, x)
            self._model.CalcForceElementsContribution(scratch.context, scratch.forces)
            return scratch

        def _thread_scratch(self, x: np.ndarray) -> _ModelAtState:
            scratch = getattr(self._per_thread, "scratch", None)
            if scratch is None:
                scratch = self._per_thread.scratch = self._new_model_at_state()
            return self._set_state(scratch, x)

        def _control(self, scratch: _ModelAtState, x: np.ndarray, v: np.ndarray) -> np.ndarray:
            tau = self._model.CalcInverseDynamics(scratch.context, v, scratch.forces)
            if self._generalized_forces is not None:
                tau = tau - self._generalized_forces(x)
            return self._actuation_inv @ tau if self._nv else tau

        def CalcControl(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
            """u(x, v) for one state and virtual input (numpy, outside any diagram)."""
            return self._control(self._thread_scratch(x), x, v)

        def CalcDecoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """(beta(x), alpha(x)) with u = beta + alpha v."""
            scratch = self._thread_scratch(x)
            beta = self._control(scratch, x, np.zeros(self._nv))
            alpha = self._actuation_inv @ self._model.CalcMassMatrix(scratch.context)
            return beta, alpha

        def MakeDrakeForm(self) -> InverseDynamicsLinearizingController | None:
            """This law as Drake's C++ ``InverseDynamics`` and primitives
            (:class:`InverseDynamicsLinearizingController`, on this model and its
            ``model_context``); None for an AutoDiffXd block, or a tau_e that is not a
            :class:`JointFriction` block's ``CalcFriction``."""
            if T is not float:
                return None
            friction = None
            if self._generalized_forces is not None:
                friction = getattr(self._generalized_forces, "__self__", None)
                if not isinstance(friction, JointFriction):
                    return None
            return InverseDynamicsLinearizingController(
                self._model, self._actuation_inv, friction, self._model_context
            )

        def _calc_u(self, context: Context, output: BasicVector_[T]) -> None:
            x = self._x_port.Eval(context)
            output.SetFromVector(self.CalcControl(x, self._v_port.Eval(context)))

    Impl = MultibodyLinearizingControllerImpl
    return Impl


#: The float instantiation:
#: ``MultibodyLinearizingController(model, generalized_forces=None, model_context=None)``.
MultibodyLinearizingController, _ = InstantiateTemplate(MultibodyLinearizingController_, SCALARS)
