"""The registry of plant families, :data:`SYSTEMS`: how a config builds each family's
factory, and the family's defaults where they differ from the settings classes' own.

The values are data; why each is what it is (the measurements behind them) is in
docs/defaults.md, one section per family.
"""

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from fbl_drake.bases.basis_config import MlpConfig, PolynomialConfig, RbfConfig
from fbl_drake.experiments.tracking_config import (
    CircleConfig,
    FigureEightConfig,
    SinusoidConfig,
    SquareWaveConfig,
    TrackingConfig,
)
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.learning.natural_gradient import NaturalGradientConfig
from fbl_drake.learning.ppo import PPOConfig
from fbl_drake.learning.reinforce import ReinforceConfig
from fbl_drake.plants import (
    AcrobotFactory,
    ArmEffects,
    ArmFactory,
    CartPoleFactory,
    DoublePendulumFactory,
    QuadrotorFactory,
)
from fbl_drake.plants.arm_hand import ArmHandFactory
from fbl_drake.plants.plant_factory import PlantFactory

__all__ = ["SYSTEMS", "SystemEntry"]


@dataclass(frozen=True)
class SystemEntry:
    """One plant family of :data:`SYSTEMS`: how a config builds its factory, and the
    family's defaults where they differ from the settings classes' own.

    Attributes:
        factory_class: the family's :class:`PlantFactory`.
        factory_options: the factory's keyword arguments from a config.
        settings: its defaults of ExperimentConfig's scalar settings (and ``arm``).
        learner, basis, reference: the settings classes of its default learner, basis
            and tracking reference.
        learner_bases: the basis class a learner uses on it instead of ``basis``.
        blocks: its own settings of a learner, basis or reference, used whenever that
            kind is chosen on it (a kind without one has its class's defaults).
        tracking: its defaults of TrackingConfig's settings other than the reference.
        own_settings: ExperimentConfig settings that this family alone reads.
        caveats: what a training run with a learner is told when it starts, for the
            learners that were not found to learn on this family (docs/defaults.md).
    """

    factory_class: type[PlantFactory]
    factory_options: Callable[[Any], dict[str, Any]]
    settings: dict[str, Any] = field(default_factory=dict)
    learner: type = LeastSquaresConfig
    basis: type = PolynomialConfig
    reference: type = SinusoidConfig
    learner_bases: dict[type, type] = field(default_factory=dict)
    blocks: tuple[Any, ...] = ()
    tracking: dict[str, Any] = field(default_factory=dict)
    own_settings: tuple[str, ...] = ()
    caveats: dict[type, str] = field(default_factory=dict)

    def build_factory(self, config: Any) -> PlantFactory:
        """The plant family with the settings of ``config`` (an ExperimentConfig)."""
        return self.factory_class(**self.factory_options(config))

    def block(self, settings_class: type) -> Any:
        """A fresh copy of this family's settings of one kind (its class's defaults if the
        family has none)."""
        for block in self.blocks:
            if type(block) is settings_class:
                return copy.deepcopy(block)
        return settings_class()

    def default_settings(self, learner: type | None = None) -> dict[str, Any]:
        """ExperimentConfig's keyword arguments of the family's default experiment with
        ``learner`` (None: its default one)."""
        learner = self.learner if learner is None else learner
        return dict(
            system=self.factory_class.name,
            **copy.deepcopy(self.settings),
            learner=self.block(learner),
            basis=self.block(self.learner_bases.get(learner, self.basis)),
            tracking=TrackingConfig(reference=self.block(self.reference), **self.tracking),
        )

    def defaults(self, learner: type | None = None) -> Any:
        """The family's default ExperimentConfig with ``learner`` (None: its default one)."""
        # The schema validates against this registry, so it is imported when first used.
        from fbl_drake.experiments.config_schema import ExperimentConfig

        return ExperimentConfig(**self.default_settings(learner))


def _rate_limit(config: Any) -> dict[str, Any]:
    return {"rate_limit": config.rate_limit}


def _quadrotor_options(config: Any) -> dict[str, Any]:
    return {"rate_limit": config.rate_limit, "attitude": config.attitude}


def _arm_options(config: Any) -> dict[str, Any]:
    """What the arm's families (``arm``, ``arm-hand``) are built from: X's rate limit, the
    ``arm.*`` effects and the joints' range."""
    return {
        "rate_limit": config.rate_limit,
        "effects": config.arm,
        "joint_range": config.arm.joint_range,
    }


#: The arm's settings, which the arm-hand family shares (but for its V).
_ARM_SETTINGS = {
    "nominal_scale": 1.0,
    "num_steps": 1,
    "integrator_accuracy": 1e-3,
    "virtual_input_radius": 3.0,
    "arm": ArmEffects(joint_range=0.5),
}

#: Every plant family by name, with its defaults (docs/defaults.md says why each is what it
#: is). A config file or override still wins.
SYSTEMS: dict[str, SystemEntry] = {
    "double-pendulum": SystemEntry(
        DoublePendulumFactory,
        _rate_limit,
        learner_bases={
            ReinforceConfig: RbfConfig,
            NaturalGradientConfig: RbfConfig,
            PPOConfig: MlpConfig,
        },
    ),
    "quadrotor": SystemEntry(
        QuadrotorFactory,
        _quadrotor_options,
        settings={"dt": 0.01, "num_steps": 25, "nominal_scale": 0.6, "rate_limit": 1.0},
        learner_bases={PPOConfig: MlpConfig},
        reference=FigureEightConfig,
        blocks=(
            PolynomialConfig(degree=3, cos_degree=None),
            LeastSquaresConfig(rollouts_per_round=250),
            ReinforceConfig(
                sigma=1.0, sigma_final=1.0, optimizer="sgd", learning_rate=1e-3, antithetic=True
            ),
            PPOConfig(dtype="float32"),
        ),
        tracking={"duration": 20.0},
        own_settings=("attitude",),
        caveats={
            NaturalGradientConfig: (
                "the natural gradient was not found to learn on the quadrotor with any "
                "setting tried (held-out loss 1.05-16.9 x the nominal's after 15-30 epochs; "
                "docs/defaults.md); reinforce, ppo and least-squares do"
            )
        },
    ),
    "arm": SystemEntry(
        ArmFactory,
        _arm_options,
        settings=_ARM_SETTINGS,
        learner=PPOConfig,
        basis=MlpConfig,
        learner_bases={
            LeastSquaresConfig: PolynomialConfig,
            NaturalGradientConfig: PolynomialConfig,
        },
        reference=SquareWaveConfig,
        blocks=(
            MlpConfig(hidden_sizes=[128, 128]),
            PPOConfig(epochs=100, rollouts_per_epoch=1250),
            ReinforceConfig(
                epochs=100,
                rollouts_per_epoch=1250,
                sigma=1.0,
                sigma_final=1.0,
                learning_rate=1e-3,
                antithetic=True,
            ),
            NaturalGradientConfig(epochs=100, rollouts_per_epoch=1250, antithetic=True),
            PolynomialConfig(degree=2),
            LeastSquaresConfig(rounds=3, rollouts_per_round=41667),
            SquareWaveConfig(amplitude=0.25, period=5.0),
        ),
        tracking={"state_cost": 30.0, "duration": 20.0},
        own_settings=("arm", "robot"),
    ),
    "arm-hand": SystemEntry(
        ArmHandFactory,
        _arm_options,
        settings={**_ARM_SETTINGS, "virtual_input_radius": 1.0},
        learner=LeastSquaresConfig,
        basis=PolynomialConfig,
        reference=CircleConfig,
        blocks=(
            PolynomialConfig(degree=2),
            LeastSquaresConfig(rounds=3, rollouts_per_round=5000),
            CircleConfig(radius=0.15, period=5.0),
        ),
        tracking={"state_cost": 30.0, "duration": 10.0},
        own_settings=("arm",),
    ),
    "cart-pole": SystemEntry(
        CartPoleFactory,
        _rate_limit,
        settings={"rate_limit": 1.0, "virtual_input_radius": 2.5},
        blocks=(
            PolynomialConfig(degree=3),
            LeastSquaresConfig(rounds=2, rollouts_per_round=400),
            SinusoidConfig(amplitude=0.5, frequency=2.0),
        ),
        reference=SinusoidConfig,
    ),
    "acrobot": SystemEntry(
        AcrobotFactory,
        _rate_limit,
        settings={"rate_limit": 3.0},
        blocks=(
            PolynomialConfig(degree=3),
            LeastSquaresConfig(rounds=2, rollouts_per_round=300),
            SinusoidConfig(amplitude=0.5),
        ),
    ),
}
