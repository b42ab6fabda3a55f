"""A plant family from any model file: Drake parses it, the nominal model scales its inertias.

The true plant is the MultibodyPlant that Drake's ``Parser`` makes of the file (URDF, SDF,
MJCF), continuous-time. A MultibodyPlant keeps each body's spatial inertia as a parameter
of its Context, and pydrake offers no setter of the defaults a parsed body was built
with, so the nominal model is the same plant with other values in a Context: each body's
mass and rotational inertia about its centre of mass times the nominal scale, written by
``RigidBody.SetSpatialInertiaInBodyFrame`` (:func:`SetMultibodyScale`). The derivation
copies that Context's parameters into its symbolic one (``model_context``), so the nominal
law is derived from the nominal model exactly as the true one is from the file. With
every mass and inertia scaled by s, the nominal mass matrix is s M(q) at every q.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, JointIndex, SpatialInertia
from pydrake.systems.framework import Context

from fbl_drake import checks
from fbl_drake.linearization.xi_map import LinearXiMap, XiMap
from fbl_drake.plants.plant_factory import PlantFactory, StateBox, set_attributes
from fbl_drake.systems.linearizing_controller import LinearizingController
from fbl_drake.systems.multibody_linearizing_controller import MultibodyLinearizingController

#: What the nominal scale may multiply: every body's mass (its centre of mass and its
#: rotational inertia about that point kept), every body's rotational inertia about its
#: centre of mass (its mass kept).
SCALE_KEYS = ("masses", "inertias")


@dataclass(frozen=True)
class MultibodyScale:
    """Factors on every rigid body of a model: a family's parameters (frozen: hashable).

    Args:
        masses: each body's mass (its centre of mass and its rotational inertia about it
            kept): what rewriting the masses of a URDF's ``<inertial>`` does (> 0).
        inertias: each body's rotational inertia about its centre of mass (its mass kept;
            > 0).
    """

    masses: float = 1.0
    inertias: float = 1.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            checks.positive(f"MultibodyScale.{name}", value)


def MakeMultibodyPlant(model_file: str | Path) -> MultibodyPlant:
    """A finalized continuous-time MultibodyPlant of a model file (anything Drake's
    ``Parser`` reads; a ``package://`` URL is parsed as one).

    Args:
        model_file: the file's path or URL.

    Raises:
        ValueError: if the path names no file.
    """
    plant = MultibodyPlant(time_step=0.0)
    model = str(model_file)
    if model.startswith("package://"):
        Parser(plant).AddModels(url=model)
    elif Path(model).is_file():
        Parser(plant).AddModels(model)
    else:
        raise ValueError(f"model_file {model!r} is not a file (nor a package:// URL)")
    plant.Finalize()
    return plant


def SetMultibodyScale(plant: MultibodyPlant, context: Context, scale: MultibodyScale) -> None:
    """Write ``scale`` into ``plant``'s ``context``: every body of positive mass gets its
    default spatial inertia with the mass times ``scale.masses`` and the rotational
    inertia about its centre of mass times ``scale.inertias`` (``SetSpatialInertiaInBodyFrame``).

    Args:
        plant: a finalized MultibodyPlant.
        context: a Context of ``plant`` (float).
        scale: the factors.
    """
    plant.ValidateContext(context)
    for index in range(plant.num_bodies()):
        body = plant.get_body(BodyIndex(index))
        inertia = body.default_spatial_inertia()
        mass = inertia.get_mass()
        if not mass > 0:  # the world (NaN) and massless frames: nothing to scale
            continue
        com = inertia.get_com()
        central = inertia.Shift(com).CalcRotationalInertia()
        scaled = SpatialInertia.MakeFromCentralInertia(
            mass * scale.masses, com, central * scale.inertias
        )
        body.SetSpatialInertiaInBodyFrame(context, scaled)


class MultibodyFamily(PlantFactory):
    """The plant family of a model file: the true plant parsed from it, the nominal model
    with its masses and inertias scaled, the linearization derived.

    The outputs are joint positions (or any function of the state). When they are every
    joint in the order of q and the model is fully actuated (y = q), the law is the
    model's inverse dynamics, ``MultibodyLinearizingController`` (any number of joints, as
    the double pendulum's and the arm's), and xi = (q_1, q_1', ...). Otherwise xi(x), b(x),
    A(x) and the law are derived from the plant's own dynamics, as the cart-pole's are, for
    the true plant and for the nominal model (at most 3 degrees of freedom: M(q) is
    inverted symbolically). With joint outputs and fewer outputs than joints the other
    joints are the zero dynamics (``internal_states``); their ``internal_bounds`` are given
    by keyword.

    Args:
        model_file: the model's path (URDF, SDF, MJCF) or ``package://`` URL.
        output: the names of the joints (one position each: revolute, prismatic) whose
            positions are y, or y = h(x) as a function of the state Variables.
        state_box: the distribution X of initial states (positions, then velocities).
        relative_degree: checked against the derived one (default: the derived one).
        scaled: which of :data:`SCALE_KEYS` the nominal scale multiplies (default both:
            the nominal M(q) is the scale times the true one).
        name: the family's short name.
        **attributes: other :class:`PlantFactory` attributes (``internal_bounds``,
            ``feature_indices``, ...). By default ``angle_indices`` are the revolute
            joints' positions, ``internal_states`` the states of the joints that are not
            outputs, and ``output_labels`` the output joints' names.

    Raises:
        ValueError: if the file is missing, a joint name or a ``scaled`` key is unknown,
            the state box does not match the plant's states, or an attribute is not one
            of :class:`PlantFactory`'s.
    """

    def __init__(
        self,
        model_file: str | Path,
        output: Sequence[str] | Callable[[np.ndarray], Sequence],
        state_box: StateBox,
        relative_degree: Sequence[int] | None = None,
        *,
        scaled: Sequence[str] = SCALE_KEYS,
        name: str = "multibody",
        **attributes: Any,
    ):
        self.model_file = str(model_file)
        plant = MakeMultibodyPlant(self.model_file)
        self._scaled = _scale_keys(scaled)
        num_states = plant.num_multibody_states()
        if len(state_box.low) != num_states:
            raise ValueError(
                f"state_box has {len(state_box.low)} states; the model {self.model_file!r} "
                f"has {num_states}: {plant.GetStateNames(add_model_instance_prefix=False)}"
            )
        self._state_box, self.name = state_box, name
        self.angle_indices = _revolute_positions(plant)
        if callable(output):
            self._output, self._output_indices = output, None
        else:
            joints = _output_joints(plant, output)
            self._output, self._output_indices = None, tuple(j.position_start() for j in joints)
            self.output_labels = tuple(_label(j) for j in joints)
            self.internal_states = _other_joint_states(plant, joints)
        self.inverse_dynamics = _is_fully_actuated_q(plant, self._output_indices)
        set_attributes(self, attributes)
        if relative_degree is not None:
            self.relative_degree = tuple(int(g) for g in relative_degree)
        elif self.inverse_dynamics:
            self.relative_degree = (2,) * plant.num_positions()
        else:
            self.relative_degree = self.derived_linearization(self.true_params()).relative_degree
        if self.inverse_dynamics and self.relative_degree != (2,) * plant.num_positions():
            raise ValueError(
                f"y = q has relative degree {(2,) * plant.num_positions()}; "
                f"relative_degree {self.relative_degree} was given"
            )

    def true_params(self) -> MultibodyScale:
        """The model file as it is (every factor 1)."""
        return MultibodyScale()

    def nominal_params(self, scale: float) -> MultibodyScale:
        """The ``scaled`` quantities times ``scale``, the others as in the file."""
        scale = checks.positive("scale", scale)
        return MultibodyScale(**{key: scale for key in self._scaled})

    def make_plant(self, params: MultibodyScale) -> MultibodyPlant:
        """The plant parsed from the file. Its default Context holds the file's values: the
        nominal model's are in :meth:`model_context`."""
        return MakeMultibodyPlant(self.model_file)

    def model_context(self, plant: MultibodyPlant, params: MultibodyScale) -> Context | None:
        """A Context of ``plant`` holding ``params`` (:func:`SetMultibodyScale`); None for
        the file's own values."""
        if params == MultibodyScale():
            return None
        context = plant.CreateDefaultContext()
        SetMultibodyScale(plant, context, params)
        return context

    def make_controller(self, params: MultibodyScale) -> LinearizingController:
        """The inverse dynamics of the model with ``params`` for y = q (fully actuated),
        else the law derived from it."""
        if not self.inverse_dynamics:
            return super().make_controller(params)
        plant = self.make_plant(params)
        return MultibodyLinearizingController(
            plant, model_context=self.model_context(plant, params)
        )

    def xi_map(self) -> XiMap:
        """xi = (q_1, q_1', ...) for y = q, else the derived xi(x)."""
        if not self.inverse_dynamics:
            return super().xi_map()
        return LinearXiMap.mechanical(len(self.relative_degree))

    def default_state_box(self) -> StateBox:
        return self._state_box

    def output_map(self, x: np.ndarray) -> Sequence:
        if self._output is not None:
            return self._output(x)
        return np.asarray(x)[list(self._output_indices)]


def _scale_keys(scaled: Sequence[str]) -> tuple[str, ...]:
    """``scaled`` checked against :data:`SCALE_KEYS`."""
    keys = (scaled,) if isinstance(scaled, str) else tuple(scaled)
    bad = [key for key in keys if key not in SCALE_KEYS]
    if bad or not keys:
        raise ValueError(
            f"scaled must name some of {SCALE_KEYS} (what the nominal scale multiplies); "
            f"got {scaled!r}" + (f": {bad[0]!r} is not one of them" if bad else "")
        )
    return keys


def _single_position_joints(plant: MultibodyPlant) -> dict[str, Any]:
    joints = (plant.get_joint(JointIndex(i)) for i in range(plant.num_joints()))
    return {j.name(): j for j in joints if j.num_positions() == 1 and j.num_velocities() == 1}


def _output_joints(plant: MultibodyPlant, names: Sequence[str]) -> list:
    """The joints named as outputs, each with one position and one velocity."""
    joints = _single_position_joints(plant)
    names = (names,) if isinstance(names, str) else tuple(names)
    for name in names:
        if name not in joints:
            raise ValueError(
                f"output names the joint {name!r}; the model's joints with one position "
                f"are {sorted(joints)} (or give y = h(x) as a function of the state)"
            )
    if not names or len(set(names)) != len(names):
        raise ValueError(f"output must name distinct joints, got {names!r}")
    return [joints[name] for name in names]


def _is_fully_actuated_q(plant: MultibodyPlant, outputs: tuple[int, ...] | None) -> bool:
    """Whether the outputs are q in order on a model with q' = v and an invertible actuation
    matrix: the case of the inverse-dynamics law."""
    nq = plant.num_positions()
    if outputs != tuple(range(nq)) or plant.num_velocities() != nq:
        return False
    actuation = plant.MakeActuationMatrix()
    return actuation.shape == (nq, nq) and abs(np.linalg.det(actuation)) > 1e-12


def _label(joint) -> str:
    unit = {"revolute": "rad", "prismatic": "m"}.get(joint.type_name())
    return f"{joint.name()} [{unit}]" if unit else joint.name()


def _revolute_positions(plant: MultibodyPlant) -> tuple[int, ...]:
    joints = _single_position_joints(plant).values()
    return tuple(sorted(j.position_start() for j in joints if j.type_name() == "revolute"))


def _other_joint_states(plant: MultibodyPlant, outputs: Sequence) -> tuple[int, ...]:
    """The positions and velocities (state indices) of every joint that is not an output."""
    nq = plant.num_positions()
    positions = {j.position_start() for j in outputs}
    velocities = {nq + j.velocity_start() for j in outputs}
    states = range(plant.num_multibody_states())
    return tuple(i for i in states if i not in positions and i not in velocities)
