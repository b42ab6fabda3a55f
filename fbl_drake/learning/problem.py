"""A learning problem: true plant, nominal model, reference model, correction family."""

from __future__ import annotations

from dataclasses import is_dataclass
from typing import Any

import numpy as np

from fbl_drake import checks
from fbl_drake.bases.basis_config import BasisConfig
from fbl_drake.bases.make_parameterization import basis_settings, make_parameterization
from fbl_drake.bases.parameterization import Parameterization
from fbl_drake.diagrams.training_diagram import (
    BLOCK_FORMS,
    BuildTrainingDiagram,
    TrainingDiagram,
)
from fbl_drake.learning.rollout_worker import SerialRolloutWorker
from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.plants.plant_factory import PlantFactory, StateBox
from fbl_drake.systems.linearizing_controller import LinearizingController

CONTROLLERS = ("learned", "nominal", "ideal")


class LinearizationProblem:
    """Everything a learner and an evaluation share.

    Args:
        factory: the plant family (true plant and nominal model from parameters).
        nominal_scale: the nominal model's parameters are the true ones times this.
        dt: the sample period of the hold (s, > 0).
        num_steps: samples per rollout.
        parameterization: the learned correction's family, or a basis's settings
            (``PolynomialConfig(degree=3)``, ``"polynomial"``) to build it from with
            :func:`make_correction` (seed 0).
        state_box: the distribution X of initial states (default: the factory's).
        divergence_penalty, integrator_accuracy: passed to the rollout workers.
        virtual_input_radius: V, the distribution of virtual inputs, is uniform on the ball
            of this radius (the paper: 1); it should cover the v that tracking asks for.
        blocks: the forms of the training diagram's blocks (``BLOCK_FORMS``: ``drake``,
            the default, Drake's C++ parts where they do the block's job, or ``python``,
            the readable reference; the same batches to round-off).
    """

    def __init__(
        self,
        factory: PlantFactory,
        nominal_scale: float,
        dt: float,
        num_steps: int,
        parameterization: Parameterization | BasisConfig | str,
        state_box: StateBox | None = None,
        divergence_penalty: float = 100.0,
        integrator_accuracy: float = 1e-4,
        virtual_input_radius: float = 1.0,
        blocks: str = "drake",
    ):
        self.blocks = checks.one_of("blocks", blocks, BLOCK_FORMS)
        self.virtual_input_radius = checks.positive("virtual_input_radius", virtual_input_radius)
        self.factory = factory
        self.nominal_scale = checks.positive("nominal_scale", nominal_scale)
        self.reference = ReferenceModel(factory.relative_degree, dt)
        self.num_steps = int(num_steps)
        self.state_box = state_box or factory.default_state_box()
        if isinstance(parameterization, str) or is_dataclass(parameterization):
            parameterization = make_correction(factory, parameterization, self.state_box)
        self.parameterization = parameterization
        self.xi_map = factory.xi_map()
        self.divergence_penalty = divergence_penalty
        self.integrator_accuracy = integrator_accuracy
        self._check_sizes()

    def _check_sizes(self) -> None:
        """Raises ValueError unless the plant, the correction and the input scale agree on
        m (inputs) and q (outputs) with 1 <= q <= m."""
        m, q = self.num_inputs, self.num_outputs
        name = self.factory.name
        if not 1 <= q <= m:
            raise ValueError(
                f"{name}: feedback linearization needs 1 <= q <= m, got q = {q} outputs and "
                f"m = {m} inputs"
            )
        p = self.parameterization
        if p is not None and (p.num_inputs, p.num_outputs) != (m, q):
            raise ValueError(
                f"{name}: the correction maps v of size {p.num_outputs} to Delta u of size "
                f"{p.num_inputs}; the plant has q = {q} outputs and m = {m} inputs"
            )
        for label in ("input_scale", "effort_limits"):
            value = getattr(self.factory, label)
            if value is not None and np.size(value) != m:
                raise ValueError(
                    f"{name}: {label} has {np.size(value)} entries; expected one per "
                    f"input (m = {m})"
                )

    @property
    def num_inputs(self) -> int:
        """m, the plant's inputs (the size of u, Delta u and the exploration noise w)."""
        return self.factory.num_inputs

    @property
    def num_outputs(self) -> int:
        """q, the outputs (the size of v; m >= q)."""
        return self.factory.num_outputs

    @property
    def input_scale(self) -> np.ndarray:
        """The plant family's input scale (ones if it gives none), shape (m,)."""
        scale = self.factory.input_scale
        return np.ones(self.num_inputs) if scale is None else np.asarray(scale, float)

    def model_params(self, controller: str):
        """Parameters of the model a controller linearizes (nominal or true)."""
        checks.one_of("controller", controller, CONTROLLERS)
        if controller == "ideal":
            return self.factory.true_params()
        return self.factory.nominal_params(self.nominal_scale)

    def loop_arguments(self, controller: str) -> dict[str, Any]:
        """The plant (and its Context parameters), linearizing controller, xi map,
        reference model and correction that a training or tracking diagram of
        ``controller`` is built from (fresh systems every call)."""
        factory = self.factory
        return {
            "plant": factory.make_plant(factory.true_params()),
            "plant_parameters": factory.plant_parameters(factory.true_params()),
            "controller": self.make_controller(controller),
            "xi": self.xi_map,
            "reference": self.reference,
            "parameterization": self.parameterization if controller == "learned" else None,
        }

    def make_controller(self, controller: str = "nominal") -> LinearizingController:
        """A linearizing controller of the ``nominal`` or ``ideal`` (true) model, a fresh
        system usable in a diagram or outside one: ``CalcControl(x, v)`` and
        ``CalcDecoupling(x) -> (beta, alpha)`` with u = beta(x) + alpha(x) v (``learned``
        gives the nominal one: the correction is added on top)."""
        return self.factory.make_controller(self.model_params(controller))

    def build_training_diagram(
        self, controller: str = "learned", blocks: str | None = None
    ) -> TrainingDiagram:
        """The training diagram for the ``learned`` (nominal + correction), ``nominal`` or
        ``ideal`` (true model) controller, its blocks in the form ``blocks`` (default: the
        problem's)."""
        return BuildTrainingDiagram(
            **self.loop_arguments(controller),
            num_steps=self.num_steps,
            blocks=self.blocks if blocks is None else blocks,
        )

    def make_worker(
        self, controller: str = "learned", blocks: str | None = None, **options: Any
    ) -> SerialRolloutWorker:
        """A serial worker of ``controller``'s training diagram, with the problem's
        divergence penalty and integrator accuracy unless ``options`` (keyword arguments
        of :class:`SerialRolloutWorker`, e.g. ``state_bound``) say otherwise; its blocks in
        the form ``blocks`` (default: the problem's)."""
        settings = {
            "divergence_penalty": self.divergence_penalty,
            "integrator_accuracy": self.integrator_accuracy,
            **options,
        }
        return SerialRolloutWorker(self.build_training_diagram(controller, blocks), **settings)

    def __getstate__(self) -> dict[str, Any]:
        # A derived xi map holds symbolic expressions and compiled functions, which do not
        # pickle; the factory derives it again (once) where the problem is unpickled.
        state = dict(self.__dict__)
        state.pop("xi_map", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.xi_map = self.factory.xi_map()

    def xi(self, x: np.ndarray) -> np.ndarray:
        """xi(x) of the true plant, for states (n,) or (..., n)."""
        return self.xi_map.xi(x)


def make_correction(
    factory: PlantFactory,
    basis: BasisConfig | str,
    state_box: StateBox | None = None,
    seed: int = 0,
) -> Parameterization:
    """The correction family of ``basis`` for the plant family ``factory``, as an
    experiment builds it: features standardised on ``basis.num_state_samples`` samples of
    X (default: the factory's), the factory's angle and feature indices and input scale,
    samples and any random placement drawn from the seed's basis stream
    (``default_rng([seed, 1])``, an experiment's with that seed).

    Raises:
        ValueError: for an unknown basis kind or a bad setting.
    """
    basis = basis_settings(basis)
    rng = np.random.default_rng([seed, 1])
    box = state_box or factory.default_state_box()
    return make_parameterization(
        basis,
        box.sample(rng, basis.num_state_samples),
        factory.angle_indices,
        factory.num_inputs,
        rng,
        feature_indices=factory.feature_indices,
        input_scale=factory.input_scale,
        num_outputs=factory.num_outputs,
    )
