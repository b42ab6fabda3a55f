"""The one interface every plant family offers: true plant and nominal model from parameters."""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, System

from fbl_drake.linearization.derived_linearization import (
    DerivedLinearization,
    derive_linearization,
)
from fbl_drake.linearization.xi_map import XiMap
from fbl_drake.plant_interface import ContextParameters, PlantInputPort
from fbl_drake.systems.derived_linearizing_controller import DerivedLinearizingController
from fbl_drake.systems.linearizing_controller import LinearizingController


@dataclass(frozen=True)
class StateBox:
    """An axis-aligned box of states, sampled uniformly: the distribution X of the paper.

    Args:
        low: lower corner, one entry per state.
        high: upper corner, one entry per state (``high >= low``).
    """

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, float), np.asarray(self.high, float)
        if low.shape != high.shape or low.ndim != 1:
            raise ValueError(f"StateBox low {self.low} and high {self.high} must be equal-length")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high >= low)):
            raise ValueError(
                f"StateBox needs finite low <= high, got low={self.low} high={self.high}"
            )

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Draw ``n`` states, shape (n, num_states)."""
        low, high = np.asarray(self.low), np.asarray(self.high)
        return rng.uniform(low, high, size=(n, low.size))


class PlantFactory(abc.ABC):
    """Makes the true plant and nominal models of one plant family from parameters.

    Subclasses fix the structure (state, output map, vector relative degree) and build a
    continuous-time system from a parameter dataclass, so true plant and nominal model come
    from the same code. A plant is any Drake System with one actuation input (a
    MultibodyPlant's, or a port named ``u``) and its state as an output (its
    ``get_state_output_port()``, or a port named ``x``); its continuous state is that state,
    unless it defines ``SetPlantState(context, x)`` to set its state from x (a plant with
    internal states, such as the arm's actuators). A system whose parameters live in its Context
    (Drake's ``PendulumPlant``) gives its values by :meth:`plant_parameters` instead
    (``ContextParameterFactory``).

    By default the linearizing controller and xi(x) are derived from the plant's own
    dynamics and :meth:`output_map` (``fbl_drake.linearization.derived_linearization``);
    a family may offer a cheaper equivalent (the double pendulum's inverse dynamics, a
    linear xi). Derivations are cached per parameters and dropped when pickled.
    """

    #: Short name used by the CLI and in run folders.
    name: str
    #: Vector relative degree (gamma_1, ..., gamma_q) of the output (checked against the
    #: derived one).
    relative_degree: tuple[int, ...]
    #: Indices of states that are angles (they enter learned bases as sin/cos).
    angle_indices: tuple[int, ...] = ()
    #: Indices of the states that enter learned bases (None: all of them).
    feature_indices: tuple[int, ...] | None = None
    #: Axis labels of the outputs in figures (None: y1, y2, ...).
    output_labels: tuple[str, ...] | None = None
    #: Outputs whose tracking error the tracking RMS measures (None: all of them).
    tracking_outputs: tuple[int, ...] | None = None
    #: Condition number of the decoupling matrix above which derived controllers regularise.
    max_condition: float = 1e6
    #: The outputs' centre for set-point and sinusoid references (None: zero).
    reference_centre: tuple[float, ...] | None = None
    #: Typical size of each input per unit of virtual input, one per input u_i (m of them;
    #: None: ones). MLP corrections and PPO's and least squares' exploration noise are in
    #: these units, so that one setting suits inputs of very different size (an arm's
    #: shoulder and wrist).
    input_scale: tuple[float, ...] | None = None
    #: Limits |u_i| <= limit_i the plant applies to its inputs (None: none).
    effort_limits: np.ndarray | None = None
    #: The joints' position limits, a pair (lower, upper) for the leading entries of the
    #: state (None: none); a robot's safety stop keeps clear of them
    #: (``robot.safety_margin``).
    position_limits: tuple[np.ndarray, np.ndarray] | None = None
    #: The joints' velocity limits (rad/s, one per joint of :attr:`position_limits`; None:
    #: none): a robot's statuses beyond a multiple of them are refused, and its safety
    #: filter keeps the joints within them.
    velocity_limits: np.ndarray | None = None
    #: Indices of the states that xi leaves free: the coordinates of the zero dynamics of
    #: an underactuated family (fewer outputs than degrees of freedom), which the
    #: linearizing law does not control (empty: xi determines the state).
    internal_states: tuple[int, ...] = ()
    #: One (low, high) per entry of :attr:`internal_states`: the range the internal states
    #: must keep during tracking; a run that leaves it stops with a clear error (None: no
    #: bound).
    internal_bounds: tuple[tuple[float, float], ...] | None = None

    @abc.abstractmethod
    def true_params(self) -> Any:
        """The parameters of the plant that is actually simulated."""

    @abc.abstractmethod
    def nominal_params(self, scale: float) -> Any:
        """The rough model: the true parameters scaled by ``scale``."""

    @abc.abstractmethod
    def make_plant(self, params: Any) -> System:
        """A continuous-time plant built from ``params``."""

    @abc.abstractmethod
    def default_state_box(self) -> StateBox:
        """The default distribution X of initial states."""

    @abc.abstractmethod
    def output_map(self, x: np.ndarray) -> Sequence:
        """The outputs y = h(x) as Drake Expressions of the state Variables ``x``."""

    def plant_parameters(self, params: Any) -> np.ndarray | None:
        """The numeric Context parameters that every diagram holding ``make_plant(params)``
        sets in its context (and the derivation binds), for a family whose system keeps
        its parameters in the Context and cannot take them at construction (Drake's
        ``PendulumPlant``, ``AcrobotPlant``); None (the default): the plant's own
        default Context is the model."""
        return None

    def model_context(self, plant: System, params: Any) -> Context | None:
        """A Context of ``plant`` (made by ``make_plant(params)``) whose parameters are the
        model's, for a family whose MultibodyPlant takes them in a Context rather than at
        construction (``MultibodyFamily``: masses and inertias set by Drake's
        ``RigidBody`` API); the derivation reads the model's constants there. None (the
        default): the plant's own default Context is the model."""
        return None

    def state_names(self) -> tuple[str, ...] | None:
        """The states' names, as reports and figures give them (None: ``x[i]``). By
        default a MultibodyPlant's (``joint1_q``, ..., ``joint1_v``, ...); families whose
        plant is another system name them themselves."""
        plant = self.make_plant(self.true_params())
        if isinstance(plant, MultibodyPlant):
            return tuple(plant.GetStateNames(add_model_instance_prefix=False))
        return None

    @property
    def num_outputs(self) -> int:
        """q, the number of outputs (and of virtual inputs v): ``len(relative_degree)``."""
        return len(self.relative_degree)

    @property
    def num_inputs(self) -> int:
        """m, the size of the plant's actuation input u (m >= q), read once from the true
        plant; a family may set it as a class attribute instead."""
        if "_num_inputs" not in self.__dict__:
            plant = self.make_plant(self.true_params())
            self.__dict__["_num_inputs"] = PlantInputPort(plant).size()
        return self.__dict__["_num_inputs"]

    @property
    def num_states(self) -> int:
        return len(self.default_state_box().low)

    def linearization(self, params: Any) -> DerivedLinearization:
        """gamma, xi(x), b(x), A(x) derived from ``make_plant(params)`` (cached).

        Raises:
            ValueError: if the derived relative degree differs from ``relative_degree``.
        """
        linearization = self.derived_linearization(params)
        if linearization.relative_degree != tuple(self.relative_degree):
            raise ValueError(
                f"{self.name}: derived relative degree {linearization.relative_degree} "
                f"differs from the declared {tuple(self.relative_degree)}"
            )
        return linearization

    def derived_linearization(self, params: Any) -> DerivedLinearization:
        """:meth:`linearization` without the check against ``relative_degree`` (a family
        that derives its relative degree reads it here). Derived once, on samples of X;
        a model whose parameters stayed symbols is rebound for other ``params``."""
        cache = self.__dict__.setdefault("_linearizations", {})
        if params not in cache:
            plant = self.make_plant(params)
            values = self.plant_parameters(params)
            values = ContextParameters(plant) if values is None else values
            derived = next(iter(cache.values()), None)
            if derived is not None and derived.parameter_names:
                # Parameters are symbols of the first derivation: rebind, don't rederive.
                cache[params] = derived.with_parameters(values)
            else:
                samples = self.default_state_box().sample(np.random.default_rng(0), 256)
                cache[params] = derive_linearization(
                    plant,
                    self.output_map,
                    samples,
                    parameters=values,
                    model_context=self.model_context(plant, params),
                )
        return cache[params]

    def make_controller(self, params: Any) -> LinearizingController:
        """The linearizing controller of the model with ``params`` (nominal or true)."""
        return DerivedLinearizingController(self.linearization(params), self.max_condition)

    def xi_map(self) -> XiMap:
        """xi(x) as the true plant's sensors would measure it (true parameters)."""
        return self.linearization(self.true_params())

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state.pop("_linearizations", None)  # compiled functions do not pickle; rederived
        return state


#: The PlantFactory attributes a family built from arguments may set by keyword.
ATTRIBUTES = frozenset(PlantFactory.__annotations__) - {"name", "relative_degree"}


def set_attributes(factory: PlantFactory, attributes: dict[str, Any]) -> None:
    """Set :class:`PlantFactory` attributes (``angle_indices``, ``internal_bounds``, ...)
    given by keyword to a family built from arguments.

    Raises:
        ValueError: naming a key that is not one of :data:`ATTRIBUTES`.
    """
    for key, value in attributes.items():
        if key not in ATTRIBUTES:
            raise ValueError(
                f"{key!r} is not a PlantFactory attribute; expected one of {sorted(ATTRIBUTES)}"
            )
        setattr(factory, key, value)


def at_effort_limits(u: np.ndarray, limits: np.ndarray) -> np.ndarray:
    """For inputs (..., m): True where some input's magnitude reached its limit (to
    round-off), the rule by which training and tracking count steps at a plant's
    :attr:`PlantFactory.effort_limits`."""
    return np.any(np.abs(u) >= np.asarray(limits) * (1 - 1e-12), axis=-1)
