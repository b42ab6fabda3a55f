"""The linearizing controller of a mechanical model: u = M(q) v + C(q, q') q' - tau_g(q) + ..."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces

from fbl_drake.systems.linearizing_controller import LinearizingController


class MultibodyLinearizingController(LinearizingController):
    """Feedback linearization of y = q from a (possibly wrong) MultibodyPlant model.

    u = B^-1 [M(q) v + C(q, q') q' - tau_g(q) - tau_fe(q, q') - tau_e(x)], where tau_fe
    collects the model's force elements and joint damping, and tau_e the generalized forces
    the model feels from outside the MultibodyPlant (``generalized_forces``, e.g. a
    :class:`~fbl_drake.systems.joint_friction.JointFriction` block's), so the model's q''
    equals v. Built on the
    nominal model this is the nominal controller u_m = beta_m + alpha_m v; built on the true
    plant it is the ideal controller.

    Ports:
        x (input): the plant state (q, q'), size 2 nq.
        v (input): the virtual input, size nq.
        u (output): joint torques, size nq.

    It computes what Drake's ``InverseDynamics`` (mode ``kInverseDynamics``) computes, to
    round-off (a test checks this), with the port names of this library, the actuation
    matrix inverted, and :meth:`CalcControl` / :meth:`CalcDecoupling` for use outside a
    diagram. The model's parameters are fixed when the block is built: it evaluates them in
    a scratch context of its own that every call overwrites with (x, v), so outputs never go
    stale, but one block must not be evaluated from two threads at once.

    Args:
        model: a finalized continuous MultibodyPlant with q' = v and a square, invertible
            actuation matrix.

    Raises:
        ValueError: if the model is not finalized, has nq != nv, or its actuation matrix is
            not square and invertible (the decoupling matrix would be singular).
        generalized_forces: tau_e(x), applied generalized forces of the model besides its
            force elements (numpy, size nv); None: none.
    """

    def __init__(
        self,
        model: MultibodyPlant,
        generalized_forces: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        if not model.is_finalized():
            raise ValueError("MultibodyLinearizingController needs a finalized MultibodyPlant")
        nq, nv = model.num_positions(), model.num_velocities()
        if nq != nv:
            raise ValueError(f"model must have q' = v (nq == nv), got nq={nq}, nv={nv}")
        actuation = model.MakeActuationMatrix()
        if actuation.shape != (nv, nv) or abs(np.linalg.det(actuation)) < 1e-12:
            raise ValueError(
                f"actuation matrix of shape {actuation.shape} must be square and invertible: "
                "the model is not fully actuated, so the decoupling matrix is singular"
            )
        self._model = model
        self._model_context = model.CreateDefaultContext()
        self._forces = MultibodyForces(model)
        self._actuation_inv = np.linalg.inv(actuation)
        self._nv = nv
        self._generalized_forces = generalized_forces
        super().__init__(2 * nv, nv)

    @property
    def model(self) -> MultibodyPlant:
        return self._model

    def CalcControl(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """u(x, v) for one state and virtual input (numpy, outside any diagram)."""
        model, ctx, nv = self._model, self._model_context, self._nv
        model.SetPositionsAndVelocities(ctx, x)
        model.CalcForceElementsContribution(ctx, self._forces)
        tau = model.CalcInverseDynamics(ctx, v, self._forces)
        if self._generalized_forces is not None:
            tau = tau - self._generalized_forces(x)
        return self._actuation_inv @ tau if nv else tau

    def CalcDecoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(beta(x), alpha(x)) with u = beta + alpha v."""
        model, ctx = self._model, self._model_context
        beta = self.CalcControl(x, np.zeros(self._nv))
        alpha = self._actuation_inv @ model.CalcMassMatrix(ctx)
        return beta, alpha
