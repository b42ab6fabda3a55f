"""The quadrotor's equations as Drake's ``SymbolicVectorSystem``: its dynamics run in C++."""

from __future__ import annotations

import numpy as np
from pydrake.symbolic import MakeVectorVariable
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Multiplexer, SymbolicVectorSystem

from fbl_drake.plants.quadrotor_plant import (
    ATTITUDE_MODELS,
    NUM_INPUTS,
    NUM_STATES,
    QuadrotorParams,
    _as_float,
    _time_derivatives,
)

#: The parameter vector's size: (m, I_x, I_y, I_z, g).
NUM_PARAMS = len(QuadrotorParams().to_vector())


class QuadrotorSymbolicPlant(Diagram):
    """The quadrotor of :class:`~fbl_drake.plants.quadrotor_plant.QuadrotorPlant_` (the same
    ``_time_derivatives``, both attitude models) as a Diagram around a
    ``SymbolicVectorSystem``, so that a Simulator evaluates its dynamics in C++ without a
    Python call per integrator stage.

    A ``SymbolicVectorSystem``'s own numeric parameter defaults to NaN and a Python
    subclass cannot give it a default, so the parameters (m, I_x, I_y, I_z, g) are a
    ``ConstantVectorSource`` whose value, numeric parameter 0 of this diagram's Context,
    defaults to the constructor's ``params``; a ``Multiplexer`` feeds (u, params) to the
    system's one input. The Context's parameters are read and written with
    ``GetParams`` / ``SetParams`` (or as numeric parameter 0 of any scalar type, which is
    how the derivation binds them), and the diagram converts with ``ToAutoDiffXd()`` and
    ``ToSymbolic()`` (the converted diagrams are Drake's own and have ports and parameters
    only). The default state is zero (the LeafSystem's is hover); every rollout sets it.

    Ports:
        u (input): (ξ̇, u₂, u₃, u₄), size 4.
        x (output): the full state, size 14 (no direct feedthrough).

    Args:
        attitude: ``"paper"`` (default) or ``"rigid-body"``.
        params: the default parameters in the Context (default: ``QuadrotorParams()``).

    Raises:
        ValueError: if ``attitude`` is not one of the two models, or ``params`` is not a
            ``QuadrotorParams``.
    """

    def __init__(self, attitude: str = "paper", params: QuadrotorParams | None = None):
        super().__init__()
        if attitude not in ATTITUDE_MODELS:
            raise ValueError(f"attitude must be one of {ATTITUDE_MODELS}, got {attitude!r}")
        params = QuadrotorParams() if params is None else params
        if not isinstance(params, QuadrotorParams):
            raise ValueError(f"params must be a QuadrotorParams, got {params!r}")
        self._attitude = attitude
        x = MakeVectorVariable(NUM_STATES, "x")
        u = MakeVectorVariable(NUM_INPUTS, "u")
        p = MakeVectorVariable(NUM_PARAMS, "p")
        dynamics = _time_derivatives(list(x), list(u), list(p), attitude)
        builder = DiagramBuilder()
        system = SymbolicVectorSystem(
            state=x, input=np.concatenate([u, p]), dynamics=dynamics, output=x
        )
        builder.AddNamedSystem("dynamics", system)
        source = builder.AddNamedSystem("parameters", ConstantVectorSource(params.to_vector()))
        mux = builder.AddNamedSystem("u_and_parameters", Multiplexer([NUM_INPUTS, NUM_PARAMS]))
        builder.Connect(source.get_output_port(), mux.get_input_port(1))
        builder.Connect(mux.get_output_port(), system.get_input_port())
        builder.ExportInput(mux.get_input_port(0), "u")
        builder.ExportOutput(system.get_output_port(), "x")
        builder.BuildInto(self)
        self.set_name("quadrotor")

    @property
    def attitude(self) -> str:
        """The attitude model, ``"paper"`` or ``"rigid-body"``."""
        return self._attitude

    def SetParams(self, context: Context, params: QuadrotorParams) -> None:
        """Write ``params`` into this system's context."""
        if not isinstance(params, QuadrotorParams):
            raise ValueError(f"params must be a QuadrotorParams, got {params!r}")
        context.get_mutable_numeric_parameter(0).SetFromVector(params.to_vector())

    def GetParams(self, context: Context) -> QuadrotorParams:
        """The parameters held in this system's context."""
        values = context.get_numeric_parameter(0).CopyToVector()
        return QuadrotorParams(*(_as_float(v) for v in values))
