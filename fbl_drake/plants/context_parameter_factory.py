"""A plant family of one Drake system whose parameters live in its Context."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, System

from fbl_drake import checks
from fbl_drake.plant_interface import CheckContextParameters, ContextParameterNames
from fbl_drake.plants.plant_factory import PlantFactory, StateBox, set_attributes

#: How a family's parameter values may be given: one value per numeric Context parameter,
#: or a function ``set(system, context)`` that sets them in the system's own context.
ParameterValues = Sequence[float] | np.ndarray | Callable[[System, Context], None]


class ContextParameterFactory(PlantFactory):
    """A plant family defined by one system and the values of its Context parameters.

    Drake's own plants (``pydrake.examples.PendulumPlant``, ``AcrobotPlant``) and any
    scalar-convertible system that keeps its parameters as numeric parameters of its
    Context cannot be built with other parameters: their default Context always holds the
    defaults. Here the true plant is the system with ``true_parameters`` and the nominal
    model the same system with other values; the values are a tuple (the family's
    ``params``), which every diagram holding the plant writes into its contexts
    (:meth:`plant_parameters`, ``SetPlantParameters``) and the derived linearization
    binds (its parameters stay symbols, so true and nominal models share one derivation).

    Args:
        system: the plant, a continuous Drake System with an actuation input (the port
            ``u`` or its only input) and its state as an output (``PlantStatePort``), or
            a function of no arguments returning one (a class such as ``PendulumPlant``;
            needed to pickle the family for process workers). Each plant is a fresh copy.
        output_map: y = h(x), as Drake Expressions of the state Variables, or the
            indices of the states that are the outputs (``(1,)``: y = x_1; picklable,
            where a lambda is not).
        state_box: the distribution X of initial states.
        relative_degree: the outputs' vector relative degree, checked against the derived
            one (default: the derived one; the true plant is then derived at once).
        true_parameters: the true plant's values (default: the system's defaults).
        nominal_parameters: the nominal model's values at ``nominal_scale`` 1 (default:
            the true ones).
        scaled: the parameters (indices, or names from ``parameter_names``) that the
            nominal scale multiplies (default: all of them).
        parameter_names: one name per parameter, for errors and reports (default
            ``p<group>[<index>]``).
        state_names: the states' names (default: none).
        name: the family's short name.
        **attributes: other :class:`PlantFactory` attributes (``angle_indices``,
            ``output_labels``, ``internal_states``, ``internal_bounds``, ...).

    Raises:
        ValueError: if parameter values have the wrong size or are not finite, a
            ``scaled`` entry names no parameter, an attribute is not one of
            :class:`PlantFactory`'s, or ``system`` is a MultibodyPlant (its family is
            ``MultibodyFamily``).
    """

    def __init__(
        self,
        system: System | Callable[[], System],
        output_map: Callable[[np.ndarray], Sequence] | Sequence[int],
        state_box: StateBox,
        relative_degree: Sequence[int] | None = None,
        *,
        true_parameters: ParameterValues | None = None,
        nominal_parameters: ParameterValues | None = None,
        scaled: Sequence[int | str] | None = None,
        parameter_names: Sequence[str] | None = None,
        state_names: Sequence[str] | None = None,
        name: str = "context-parameters",
        **attributes: Any,
    ):
        self._system = system
        prototype = self._new_system()
        if isinstance(prototype, MultibodyPlant):
            raise ValueError(
                f"ContextParameterFactory got the MultibodyPlant {prototype.get_name()!r}, "
                "whose masses and inertias are not numeric parameters it can set; use "
                "fbl_drake.plants.MultibodyFamily(model_file, output, state_box, "
                "scaled=('masses', 'inertias')), which parses the plant from its model file "
                "and scales its nominal model's masses and inertias through Drake's RigidBody API"
            )
        defaults, default_names = ContextParameterNames(prototype)
        names = tuple(default_names if parameter_names is None else parameter_names)
        if len(names) != defaults.size:
            raise ValueError(
                f"parameter_names has {len(names)} names; "
                f"{prototype.get_name() or type(prototype).__name__} has {defaults.size} "
                "numeric parameters"
            )
        self.parameter_names = names
        self._true = _values(prototype, true_parameters, defaults, names, "true_parameters")
        self._nominal = _values(
            prototype, nominal_parameters, self._true, names, "nominal_parameters"
        )
        self._scaled = _indices(scaled, names)
        if not callable(output_map):
            output_map = _state_indices(output_map, len(state_box.low))
        self._output_map, self._state_box = output_map, state_box
        if relative_degree is None:
            self.relative_degree = self.derived_linearization(self._true).relative_degree
        else:
            self.relative_degree = tuple(int(g) for g in relative_degree)
        self._state_names = None if state_names is None else tuple(state_names)
        if self._state_names is not None and len(self._state_names) != len(state_box.low):
            raise ValueError(
                f"state_names has {len(self._state_names)} names for "
                f"{len(state_box.low)} states: {self._state_names}"
            )
        self.name = name
        set_attributes(self, attributes)

    def _new_system(self) -> System:
        if isinstance(self._system, System):
            return self._system.Clone()
        system = self._system()
        if not isinstance(system, System):
            raise ValueError(f"system() must return a Drake System, got {type(system).__name__}")
        return system

    def true_params(self) -> tuple[float, ...]:
        return self._true

    def nominal_params(self, scale: float) -> tuple[float, ...]:
        """The nominal values with the ``scaled`` parameters times ``scale``."""
        scale = checks.positive("scale", scale)
        values = np.array(self._nominal)
        values[list(self._scaled)] *= scale
        return tuple(float(v) for v in values)

    def make_plant(self, params: tuple[float, ...]) -> System:
        """A fresh copy of the system. Its own default Context keeps the system's
        defaults: ``params`` reach it through :meth:`plant_parameters`, which the
        diagrams set in their contexts."""
        return self._new_system()

    def plant_parameters(self, params: tuple[float, ...]) -> np.ndarray:
        return np.asarray(params, float)

    def default_state_box(self) -> StateBox:
        return self._state_box

    def output_map(self, x: np.ndarray) -> Sequence:
        if callable(self._output_map):
            return self._output_map(x)
        return np.asarray(x)[list(self._output_map)]

    def state_names(self) -> tuple[str, ...] | None:
        return self._state_names

    def __getstate__(self) -> dict[str, Any]:
        if isinstance(self._system, System):
            raise TypeError(
                f"the plant family {self.name!r} holds a System instance, which does not "
                "pickle; give ContextParameterFactory a function returning the system (its "
                "class, e.g. PendulumPlant) to use it with process or Ray workers"
            )
        return super().__getstate__()


def _values(
    system: System,
    values: ParameterValues | None,
    default: tuple | np.ndarray,
    names: Sequence[str],
    what: str,
) -> tuple[float, ...]:
    """``values`` (a vector, or a function setting them in a context) as a checked tuple."""
    if values is None:
        return tuple(float(v) for v in default)
    if callable(values):
        context = system.CreateDefaultContext()
        values(system, context)
        groups = range(context.num_numeric_parameter_groups())
        values = [v for i in groups for v in context.get_numeric_parameter(i).CopyToVector()]
    try:
        array = CheckContextParameters(system, values, names)
    except ValueError as error:
        raise ValueError(f"{what}: {error}") from None
    return tuple(float(v) for v in array)


def _indices(scaled: Sequence[int | str] | None, names: tuple[str, ...]) -> tuple[int, ...]:
    """The indices of the ``scaled`` parameters (all of them for None)."""
    if scaled is None:
        return tuple(range(len(names)))
    indices = []
    for entry in scaled:
        if isinstance(entry, str):
            if entry not in names:
                raise ValueError(f"scaled names {entry!r}, not one of the parameters {names}")
            indices.append(names.index(entry))
        elif isinstance(entry, int | np.integer) and 0 <= entry < len(names):
            indices.append(int(entry))
        else:
            raise ValueError(
                f"scaled entry {entry!r} must be a parameter name or an index in "
                f"[0, {len(names)}): the parameters are {names}"
            )
    return tuple(indices)


def _state_indices(indices: Sequence[int], num_states: int) -> tuple[int, ...]:
    """An output map given as state indices, checked."""
    chosen = tuple(indices)
    if not chosen or not all(
        isinstance(i, int | np.integer) and 0 <= i < num_states for i in chosen
    ):
        raise ValueError(
            f"output_map must be a function of the state or state indices in "
            f"[0, {num_states}), got {indices!r}"
        )
    return tuple(int(i) for i in chosen)
