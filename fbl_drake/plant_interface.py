"""How the library reads any plant: its actuation input, its state output, its parameters.

Drake port helpers used by the linearization (which derives from a plant's input and
parameters) and by the diagrams (which wire a plant's ports), so they sit below both
layers: neither imports upward to reach them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, InputPort, OutputPort, System

__all__ = [
    "CheckContextParameters",
    "ContextParameters",
    "PlantInputPort",
    "PlantStatePort",
    "SetContextParameters",
]


def PlantInputPort(system: System) -> InputPort:
    """The actuation input of a plant: a MultibodyPlant's actuation port, else the input
    port named ``u``, else the system's only vector input port.

    Raises:
        ValueError: if none of these exists.
    """
    if isinstance(system, MultibodyPlant):
        return system.get_actuation_input_port()
    if system.HasInputPort("u"):
        return system.GetInputPort("u")
    if system.num_input_ports() == 1:
        return system.get_input_port(0)
    raise ValueError(
        f"plant {system.get_name()!r} needs an input port named 'u' (or exactly one input "
        f"port); it has {system.num_input_ports()}"
    )


def PlantStatePort(plant: System) -> OutputPort:
    """A plant's state output: its ``get_state_output_port()`` where it has one (a
    MultibodyPlant, Drake's ``PendulumPlant``), else the port named ``x``, else its only
    output port (Drake's ``AcrobotPlant``: ``acrobot_state``).

    Raises:
        ValueError: if none of these exists.
    """
    if hasattr(plant, "get_state_output_port"):
        return plant.get_state_output_port()
    if plant.HasOutputPort("x"):
        return plant.GetOutputPort("x")
    if plant.num_output_ports() == 1:
        return plant.get_output_port(0)
    raise ValueError(
        f"plant {plant.get_name()!r} needs an output port named 'x' holding its state "
        f"(or exactly one output port); it has {plant.num_output_ports()}"
    )


def ContextParameters(system: System) -> np.ndarray:
    """The numeric parameters of ``system``'s default Context, concatenated: the vector a
    derivation with symbolic parameters is bound to (empty for a MultibodyPlant, whose
    derivation keeps its model's constants)."""
    return ContextParameterNames(system)[0]


def ContextParameterNames(system: System) -> tuple[np.ndarray, list[str]]:
    """:func:`ContextParameters` and their names ``p{group}[{index}]`` (none for a
    MultibodyPlant)."""
    if isinstance(system, MultibodyPlant):
        return np.zeros(0), []
    context = system.CreateDefaultContext()
    values, names = [], []
    for i in range(context.num_numeric_parameter_groups()):
        group = context.get_numeric_parameter(i).CopyToVector()
        values.extend(group)
        names.extend(f"p{i}[{k}]" for k in range(len(group)))
    return np.array(values, float), names


def CheckContextParameters(
    system: System, values: np.ndarray, names: Sequence[str] | None = None
) -> np.ndarray:
    """``values`` as the vector of ``system``'s numeric Context parameters: a flat float
    array (read-only) with one finite entry per parameter, in group order.

    Args:
        system: the plant.
        values: one value per numeric parameter.
        names: the parameters' names in errors (default ``p<group>[<index>]``).

    Raises:
        ValueError: naming the system, if the size is not the number of its numeric
            parameters or an entry is not finite; for a MultibodyPlant given values,
            naming ``MultibodyFamily``.
    """
    expected, default_names = ContextParameterNames(system)
    names = default_names if names is None else list(names)
    label = system.get_name() or type(system).__name__
    array = np.asarray(values, float).ravel()
    if isinstance(system, MultibodyPlant) and array.size:
        raise ValueError(
            f"plant {label} is a MultibodyPlant: its masses and inertias are not set as "
            f"numeric parameter values here (got {array.size}); use "
            "fbl_drake.plants.MultibodyFamily, whose nominal model scales them through "
            "Drake's RigidBody API"
        )
    if array.shape != expected.shape:
        raise ValueError(
            f"plant {label} has {expected.size} numeric parameters "
            f"({', '.join(names) or 'none'}); got {array.size} values: {values!r}"
        )
    if not np.all(np.isfinite(array)):
        bad = [names[i] for i in np.flatnonzero(~np.isfinite(array))]
        raise ValueError(
            f"plant {label}'s parameters must be finite; {', '.join(bad)} not: {values!r}"
        )
    array = array.copy()
    array.setflags(write=False)
    return array


def SetContextParameters(system: System, context: Context, values: np.ndarray) -> None:
    """Write ``values`` (as :func:`CheckContextParameters` reads them) into the numeric
    parameter groups of ``system``'s own ``context``: how a diagram gives a plant whose
    parameters live in the Context (Drake's ``PendulumPlant``) other values than its
    defaults.

    Raises:
        ValueError: if the values are of the wrong size or not finite.
    """
    array = CheckContextParameters(system, values)
    if array.size == 0:  # a MultibodyPlant: its model's constants are not set this way
        return
    start = 0
    for i in range(context.num_numeric_parameter_groups()):
        group = context.get_mutable_numeric_parameter(i)
        group.SetFromVector(array[start : start + group.size()])
        start += group.size()
