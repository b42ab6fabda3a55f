"""The typed experiment configuration, loaded from YAML (safely) with overrides.

The polymorphic parts are tagged unions, read by Drake's ``yaml_load_typed`` as
manipulation's scenarios are: the tag is the settings class's name, and each class holds
only the settings of its kind, so a setting that does not apply cannot be written::

    system: arm
    learner: !PPOConfig {epochs: 100}
    basis: !MlpConfig {hidden_sizes: [128, 128]}
    tracking: {reference: !SquareWaveConfig {amplitude: 0.25, period: 5.0}}

On the command line ``-o learner=ppo`` (``basis=rbf``, ``tracking.reference=square-wave``)
chooses a kind with the system's settings of it, and ``-o learner.epochs=7`` sets one
setting of the kind in use.

No ``from __future__ import annotations`` here or in modules of config dataclasses:
Drake's typed YAML loader reads the field types, which must not be strings.
"""

import copy
import dataclasses
import re
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydrake.common.yaml import yaml_dump, yaml_dump_typed, yaml_load_data, yaml_load_typed

from fbl_drake import checks
from fbl_drake.bases.basis_config import (
    BASES,
    BasisConfig,
    MlpConfig,
    PolynomialConfig,
    RbfConfig,
)
from fbl_drake.diagrams.training_diagram import BLOCK_FORMS
from fbl_drake.experiments.tracking_config import (
    REFERENCE_KINDS,
    REFERENCES,
    CircleConfig,
    CorkscrewConfig,
    FigureEightConfig,
    ReferenceConfig,
    SinusoidConfig,
    SquareWaveConfig,
    TrackingConfig,
)
from fbl_drake.learning.divergence_stop import DivergenceStop
from fbl_drake.learning.learner import Learner
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.make_rollout_worker import BACKENDS
from fbl_drake.learning.natural_gradient import NaturalGradient, NaturalGradientConfig
from fbl_drake.learning.ppo import PPO, PPOConfig
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig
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
from fbl_drake.plants.quadrotor_plant import ATTITUDE_MODELS
from fbl_drake.robot.robot_config import RobotConfig

__all__ = [
    "ATTITUDES",
    "BasisConfig",
    "CircleConfig",
    "CorkscrewConfig",
    "EvaluationConfig",
    "ExperimentConfig",
    "FigureEightConfig",
    "LEARNERS",
    "LearnerConfig",
    "LearnerEntry",
    "MlpConfig",
    "PAPER_RBF_BASIS",
    "PolynomialConfig",
    "REFERENCES",
    "RbfConfig",
    "ReferenceConfig",
    "SYSTEMS",
    "SinusoidConfig",
    "SquareWaveConfig",
    "SystemEntry",
    "TrackingConfig",
    "WorkersConfig",
    "apply_overrides",
    "defaults_for",
    "dump_config",
    "load_config",
    "process_worker_overrides",
    "with_epochs",
]


@dataclass(frozen=True)
class LearnerEntry:
    """One learner of the registry :data:`LEARNERS`.

    Attributes:
        learner_class: built as ``learner_class(problem, settings, seed=seed)``.
        settings_class: its settings, the option of ``ExperimentConfig.learner`` whose tag
            (the class's name) chooses it in YAML.
        epochs_setting: the field of those settings that the CLI's ``--epochs`` sets.
    """

    learner_class: type[Learner]
    settings_class: type
    epochs_setting: str


#: Every learner by name: a learner is one class, one settings class and one entry here.
LEARNERS: dict[str, LearnerEntry] = {
    "least-squares": LearnerEntry(LeastSquares, LeastSquaresConfig, "rounds"),
    "reinforce": LearnerEntry(Reinforce, ReinforceConfig, "epochs"),
    "ppo": LearnerEntry(PPO, PPOConfig, "epochs"),
    "natural-gradient": LearnerEntry(NaturalGradient, NaturalGradientConfig, "epochs"),
}
#: Any learner's settings; the first is the default's. NaturalGradientConfig comes before
#: the ReinforceConfig it extends, so that a dump finds its own tag first.
LearnerConfig = LeastSquaresConfig | NaturalGradientConfig | ReinforceConfig | PPOConfig
#: The paper's double-pendulum basis as overrides: 150 Gaussian RBFs at width 1 (what the
#: REINFORCE reproduction and the SB3 comparison use; the library's default is polynomial).
PAPER_RBF_BASIS = ("basis=rbf", "basis.num_functions=150", "basis.width_scale=1.0")
ATTITUDES = ATTITUDE_MODELS


@dataclass
class EvaluationConfig:
    """The held-out set of (x, v) pairs, drawn from X and V with its own seed.

    Attributes:
        num_samples: held-out one-step samples.
        seed: the held-out set's seed (independent of the training seed).
        every: epochs between held-out evaluations during training (also after the
            first and the last epoch).
    """

    num_samples: int = 1000
    seed: int = 20260101
    every: int = 25

    def validate(self) -> None:
        """Raise ConfigError naming the first bad setting."""
        checks.integer("evaluation.num_samples", self.num_samples)
        checks.integer("evaluation.seed", self.seed, minimum=0)
        checks.integer("evaluation.every", self.every)


#: The backend whose plant is a robot over LCM (fbl_drake.robot), beside the simulating ones.
ROBOT_BACKEND = "robot"
ALL_BACKENDS = (*BACKENDS, ROBOT_BACKEND)
#: The plant families a robot can be: an adapter of their state and input (Drake's iiwa
#: protocol speaks seven joints).
ROBOT_SYSTEMS = ("arm",)


@dataclass
class WorkersConfig:
    """Where training rollouts run (every simulating backend gives the same batches).

    Attributes:
        backend: ``serial`` (one Simulator in the main process), ``process`` (local
            worker processes), ``ray`` (Ray actors; the ``ray`` extra) or ``robot`` (a
            robot over LCM, ``robot.*``: transitions along its own motion, docs/robot.md).
        num_workers: processes or actors (1 for ``serial``).
        ray_address: ``ray`` only: an existing cluster's address (``auto``,
            ``ray://host:10001``); empty starts a local Ray instance.
        blocks: the forms of the training diagram's blocks: ``drake`` (the default: the
            tables, the loss and the nominal law of Drake's C++ parts where
            they do the block's job; every benchmark's seeded figures to the digit) or
            ``python`` (the readable reference; the same batches to round-off).
    """

    backend: str = "serial"
    num_workers: int = 1
    ray_address: str = ""
    blocks: str = "drake"

    def validate(self) -> None:
        """Raise ConfigError naming the first bad setting."""
        checks.one_of("workers.backend", self.backend, ALL_BACKENDS)
        checks.one_of("workers.blocks", self.blocks, BLOCK_FORMS)
        if isinstance(self.num_workers, bool) or self.num_workers < 1:
            raise checks.ConfigError(f"workers.num_workers must be >= 1, got {self.num_workers!r}")
        if self.backend == ROBOT_BACKEND and self.num_workers != 1:
            raise checks.ConfigError(
                f"workers.num_workers={self.num_workers}: workers.backend=robot drives one robot"
            )
        if self.backend == "serial" and self.num_workers != 1:
            raise checks.ConfigError(
                f"workers.num_workers={self.num_workers} needs workers.backend=process or "
                "ray (serial runs one worker)"
            )
        if self.ray_address and self.backend != "ray":
            raise checks.ConfigError(
                f"workers.ray_address {self.ray_address!r} is read by workers.backend=ray only"
            )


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
    factory_options: Callable[["ExperimentConfig"], dict[str, Any]]
    settings: dict[str, Any] = field(default_factory=dict)
    learner: type = LeastSquaresConfig
    basis: type = PolynomialConfig
    reference: type = SinusoidConfig
    learner_bases: dict[type, type] = field(default_factory=dict)
    blocks: tuple[Any, ...] = ()
    tracking: dict[str, Any] = field(default_factory=dict)
    own_settings: tuple[str, ...] = ()
    caveats: dict[type, str] = field(default_factory=dict)

    def build_factory(self, config: "ExperimentConfig") -> PlantFactory:
        """The plant family with the settings of ``config``."""
        return self.factory_class(**self.factory_options(config))

    def block(self, settings_class: type) -> Any:
        """A fresh copy of this family's settings of one kind (its class's defaults if the
        family has none)."""
        for block in self.blocks:
            if type(block) is settings_class:
                return copy.deepcopy(block)
        return settings_class()

    def defaults(self, learner: type | None = None) -> "ExperimentConfig":
        """The family's default experiment with ``learner`` (None: its default one)."""
        learner = self.learner if learner is None else learner
        return ExperimentConfig(
            system=self.factory_class.name,
            **copy.deepcopy(self.settings),
            learner=self.block(learner),
            basis=self.block(self.learner_bases.get(learner, self.basis)),
            tracking=TrackingConfig(reference=self.block(self.reference), **self.tracking),
        )


#: Every plant family by name, with its defaults. A config file or override still wins.
def _arm_settings(config: "ExperimentConfig") -> dict[str, Any]:
    """What the arm's families (``arm``, ``arm-hand``) are built from: X's rate limit, the
    ``arm.*`` effects and the joints' range."""
    return {
        "rate_limit": config.rate_limit,
        "effects": config.arm,
        "joint_range": config.arm.joint_range,
    }


SYSTEMS: dict[str, SystemEntry] = {
    "double-pendulum": SystemEntry(
        DoublePendulumFactory,
        lambda config: {"rate_limit": config.rate_limit},
        # Least squares on its basis study's pick (degree-4 polynomials, the default basis);
        # the policy-gradient learners on the bases their defaults were measured on
        # (docs/defaults.md: REINFORCE's Adam at 0.01 and sigma 3, tuned on the paper's 150
        # RBFs, took the polynomials' batch loss to 1e3-1e5 x the first epoch's in two epochs).
        learner_bases={
            ReinforceConfig: RbfConfig,
            NaturalGradientConfig: RbfConfig,
            PPOConfig: MlpConfig,
        },
    ),
    "quadrotor": SystemEntry(
        QuadrotorFactory,
        lambda config: {"rate_limit": config.rate_limit, "attitude": config.attitude},
        # The paper: dt = 0.01 s, 25-step rollouts, nominal mass and inertias x 0.6.
        settings={"dt": 0.01, "num_steps": 25, "nominal_scale": 0.6, "rate_limit": 1.0},
        # The paper's quadrotor correction for PPO: an MLP of 2 x 64 tanh.
        learner_bases={PPOConfig: MlpConfig},
        reference=FigureEightConfig,
        blocks=(
            # Degree 3 in (sin/cos of the angles, rates, thrust and its rate): the basis study's
            # pick, the one degree that tracks within 1.5 x the ideal (docs/analysis.md).
            # Every monomial: capping cos at 1 (the double pendulum's) gave the same l-bar
            # (0.3 % lower) and tracking (0.8 % worse) with a Gram matrix conditioned 4.5e9
            # instead of 811 on its range (the small angles make cos ~ 1 - sin²/2 nearly).
            PolynomialConfig(degree=3, cos_degree=None),
            LeastSquaresConfig(rollouts_per_round=250),
            # REINFORCE on those 7,280 parameters (docs/defaults.md): Adam moves
            # every coordinate by its step whatever the gradient's size, and its defaults
            # (0.01, sigma 3) took the held-out loss to 27 x the nominal's in 15 epochs.
            # Plain SGD, sigma 1 and antithetic pairs (which cancel what the states'
            # spread does to the loss): 0.85 x the nominal's after 30 epochs.
            ReinforceConfig(
                sigma=1.0, sigma_final=1.0, optimizer="sgd", learning_rate=1e-3, antithetic=True
            ),
            # PPO's update in float32: 1.4 x faster; the held-out loss after 200 epochs on
            # seeds 0-2 within the seeds' spread of float64's (docs/quadrotor.md).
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
        _arm_settings,
        settings={
            # The paper: one-step rollouts of 0.05 s, 1,250 per epoch, 100 epochs of PPO
            # on an MLP of 2 x 128 tanh; the nominal model is the description as it is.
            "nominal_scale": 1.0,
            "num_steps": 1,
            # The continuous form's (arm.time_step=0): the description's 0.7 damping on the
            # light wrist makes it stiff for explicit integration; 1e-3 moves a 0.05 s step
            # by < 4e-4 rad/s (bench/arm.py) at 0.6x the integrator steps of 1e-4. The
            # discrete arm (the default) has no continuous state: it does not apply there.
            "integrator_accuracy": 1e-3,
            # LQR on the 0.5 rad square-wave steps asks for |v_i| up to about 2.7 per joint.
            "virtual_input_radius": 3.0,
            # X: the joints within 0.5 rad of the tracking set's centre (the set points are
            # +-0.25 rad; the ideal controller's tracking stays within 0.27). Over the whole
            # joint range PPO's MLP won its average far from where tracking runs, and its
            # controller went unstable (docs/arm.md).
            "arm": ArmEffects(joint_range=0.5),
        },
        learner=PPOConfig,
        basis=MlpConfig,
        # The arm's least-squares comparison: as many transitions as PPO's budget (3
        # rounds of 41,667 one-step rollouts: 125,001), on the arm's basis study's pick
        # (bench/basis_study.py --system arm, docs/analysis.md): polynomials of degree 2
        # with each cos q to the first power (l-bar 0.0111 against 0.0140 for the 150 RBFs
        # it replaces, `-o basis=rbf`, which track 1.4 x worse).
        # The natural gradient needs a correction linear in theta: the same polynomials.
        learner_bases={
            LeastSquaresConfig: PolynomialConfig,
            NaturalGradientConfig: PolynomialConfig,
        },
        reference=SquareWaveConfig,
        blocks=(
            MlpConfig(hidden_sizes=[128, 128]),
            PPOConfig(epochs=100, rollouts_per_epoch=1250),
            # REINFORCE and the natural gradient on the paper's budget, in antithetic pairs,
            # sigma 1 in the joints' own units (input_scale). Measured over 4 epochs
            # (docs/defaults.md): held-out loss 0.97 x the nominal's for REINFORCE on the
            # MLP with Adam at 1e-3 (1.03 x on the polynomials; sigma 3 and Adam at 0.01,
            # REINFORCE's own defaults: worse than the nominal), 0.96 x for the natural
            # gradient on the polynomials.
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
            # Square-wave set points around ArmFactory.reference_centre, period 5 s.
            SquareWaveConfig(amplitude=0.25, period=5.0),
        ),
        # LQR weights 30 : 1 (the paper's 10 : 1 leaves the 0.5 rad steps unsettled after
        # the 2.5 s half-period).
        tracking={"state_cost": 30.0, "duration": 20.0},
        own_settings=("arm", "robot"),
    ),
    "arm-hand": SystemEntry(
        ArmHandFactory,
        _arm_settings,
        # The arm's settings (one-step rollouts of 0.05 s, the description as the nominal
        # model, X within 0.5 rad of the elbow-bent pose) with y = the hand's position
        # (docs/task_space.md). LQR on the 0.15 m circle asks the ideal law for |v| up to
        # 1.0 m/s² (median 0.42; the nominal's, far off the circle, up to 3.0).
        settings={
            "nominal_scale": 1.0,
            "num_steps": 1,
            "integrator_accuracy": 1e-3,
            "virtual_input_radius": 1.0,
            "arm": ArmEffects(joint_range=0.5),
        },
        learner=LeastSquaresConfig,
        basis=PolynomialConfig,
        reference=CircleConfig,
        blocks=(
            PolynomialConfig(degree=2),
            # 3 rounds of 5,000 one-step rollouts: learned RMS 0.27-0.29 x the nominal's over
            # seeds 0-2 (2 x 3,000: 0.35 x), about 50 s of training on this machine.
            LeastSquaresConfig(rounds=3, rollouts_per_round=5000),
            CircleConfig(radius=0.15, period=5.0),
        ),
        tracking={"state_cost": 30.0, "duration": 10.0},
        own_settings=("arm",),
    ),
    "cart-pole": SystemEntry(
        CartPoleFactory,
        lambda config: {"rate_limit": config.rate_limit},
        # Underactuated (docs/underactuated.md): y = the cart's position, the pole's angle
        # and rate are zero dynamics. The nominal model's masses x 0.5; a short budget.
        # V covers what tracking asks for: the reference's feedforward 0.5 x 2² = 2 m/s².
        settings={"rate_limit": 1.0, "virtual_input_radius": 2.5},
        blocks=(
            # Degree 3 holds the exact correction (sin² q v, sin q cos q, sin q q'²) with a
            # Gram matrix conditioned 1.4e9; degree 4 adds sin⁴ q, which on X's +-0.5 rad the
            # lower powers nearly reproduce (conditioned 2e13, the same tracking).
            PolynomialConfig(degree=3),
            LeastSquaresConfig(rounds=2, rollouts_per_round=400),
            SinusoidConfig(amplitude=0.5, frequency=2.0),
        ),
        # The cart at 0.5 sin 2t m, below the pole's own 4.4 rad/s: the pole swings within
        # 0.35 rad (X holds +-0.5); at 4 rad/s it passes the horizontal and the run stops.
        reference=SinusoidConfig,
    ),
    "acrobot": SystemEntry(
        AcrobotFactory,
        lambda config: {"rate_limit": config.rate_limit},
        # Drake's AcrobotPlant, y = theta2 (docs/drake_plants.md): the nominal masses x 0.5;
        # X: both angles within 1.5 rad of hanging, rates within 3 rad/s. A short budget
        # (about a minute for `train acrobot`): least squares, 2 rounds of 300 rollouts,
        # on polynomials of degree 3.
        settings={"rate_limit": 3.0},
        blocks=(
            PolynomialConfig(degree=3),
            LeastSquaresConfig(rounds=2, rollouts_per_round=300),
            # A modest sinusoid on the elbow from hanging: the shoulder, the zero dynamics,
            # swings within about 0.26 rad.
            SinusoidConfig(amplitude=0.5),
        ),
    ),
}


@dataclass
class ExperimentConfig:
    """One training-and-evaluation experiment.

    Attributes:
        system: the plant family (a key of :data:`SYSTEMS`: ``double-pendulum``,
            ``quadrotor``, ``arm``, ``cart-pole``, ``acrobot``, ...); its own defaults
            apply to every setting not given.
        seed: the seed of every random draw of training (basis centres, rollouts).
        nominal_scale: nominal model parameters = true ones times this (paper: 0.5).
        dt: sample period of the zero-order hold (s).
        num_steps: samples per training rollout (paper: 0.25 s / 0.05 s = 5).
        rate_limit: initial rates are drawn from U(-rate_limit, rate_limit): the joint rates
            of the double pendulum; the angular rates of the quadrotor (its thrust rate:
            ±2.5, see QuadrotorFactory); the acrobot's joint rates.
        attitude: the quadrotor's attitude model, ``paper`` or ``rigid-body`` (quadrotor
            only).
        divergence_penalty: the loss a diverged rollout's failing step gets.
        divergence_stop: when a learner gives up on a run that diverges (its loss grown by
            orders of magnitude, or most rollouts diverged, for several epochs).
        integrator_accuracy: target accuracy of the error-controlled integrator.
        virtual_input_radius: training and held-out v_k are uniform on the ball of this
            radius (the paper: 1); it should cover the v that tracking asks for.
        checkpoint_every: epochs between atomic checkpoints.
        learner: the learner and its settings (:data:`LEARNERS`): ``!LeastSquaresConfig``
            (the default, for linear bases), ``!ReinforceConfig`` (the paper's for the
            double pendulum), ``!PPOConfig`` (the paper's for the quadrotor and the arm)
            or ``!NaturalGradientConfig`` (REINFORCE preconditioned by the Fisher matrix).
        basis: the learned correction and its settings: ``!PolynomialConfig`` (the
            default), ``!RbfConfig`` or ``!MlpConfig``.
        evaluation: the held-out set.
        tracking: the tracking task (its reference and LQR weights).
        workers: where rollouts run (``serial``, ``process``, ``ray``, ``robot``) and on how
            many.
        robot: the robot on LCM (``workers.backend: robot``, ``fbl_drake control``): its bus,
            channels, timeouts and the exploratory motion.
        arm: the arm's unmodelled effects (``arm.effects``, their parameters and seed; arm
            only).
        record_transitions: append every valid training transition to the run folder's
            ``transitions/`` (a :class:`~fbl_drake.robot.transition_log.TransitionLog`,
            which ``fbl_drake fit`` refits offline).
    """

    system: str = "double-pendulum"
    seed: int = 0
    nominal_scale: float = 0.5
    dt: float = 0.05
    num_steps: int = 5
    rate_limit: float = 0.5
    attitude: str = "paper"
    divergence_penalty: float = 100.0
    divergence_stop: DivergenceStop = field(default_factory=DivergenceStop)
    integrator_accuracy: float = 1e-4
    virtual_input_radius: float = 1.0
    checkpoint_every: int = 1
    learner: LearnerConfig = field(default_factory=LeastSquaresConfig)
    basis: BasisConfig = field(default_factory=PolynomialConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    workers: WorkersConfig = field(default_factory=WorkersConfig)
    arm: ArmEffects = field(default_factory=ArmEffects)
    robot: RobotConfig = field(default_factory=RobotConfig)
    record_transitions: bool = False

    @property
    def learner_name(self) -> str:
        """The name of the learner (``ppo``): its key in :data:`LEARNERS`."""
        for name, entry in LEARNERS.items():
            if type(self.learner) is entry.settings_class:
                return name
        raise checks.ConfigError(
            f"learner settings of type {type(self.learner).__name__} unknown; expected one "
            f"of {tuple(e.settings_class.__name__ for e in LEARNERS.values())}"
        )

    def validate(self) -> "ExperimentConfig":
        """Check every setting; raise ConfigError naming the first bad one."""
        checks.one_of("system", self.system, SYSTEMS)
        checks.integer("seed", self.seed, minimum=0)
        for name in ("nominal_scale", "dt", "integrator_accuracy", "virtual_input_radius"):
            checks.positive(name, getattr(self, name))
        checks.integer("num_steps", self.num_steps)
        checks.integer("checkpoint_every", self.checkpoint_every)
        checks.non_negative("rate_limit", self.rate_limit)
        checks.non_negative("divergence_penalty", self.divergence_penalty)
        self.divergence_stop.validate()
        checks.one_of("attitude", self.attitude, ATTITUDES)
        self._validate_variants()
        self.learner.validate()
        self.basis.validate("basis.")
        self.evaluation.validate()
        self.tracking.validate()
        self.workers.validate()
        self.robot.validate()
        if self.workers.backend == ROBOT_BACKEND and self.system not in ROBOT_SYSTEMS:
            raise checks.ConfigError(
                f"workers.backend=robot speaks Drake's iiwa protocol for seven-joint arms: "
                f"system {ROBOT_SYSTEMS[0]} only, not {self.system} (another robot is one "
                "RobotAdapter subclass, docs/robot.md)"
            )
        self.arm.validate()
        if not isinstance(self.record_transitions, bool):
            raise checks.ConfigError(
                f"record_transitions must be true or false, got {self.record_transitions!r}"
            )
        if "arm" in SYSTEMS[self.system].own_settings:
            self.arm.check_hold(self.dt)
        self._validate_own_settings()
        return self

    def _validate_variants(self) -> None:
        """Each tagged setting holds one of its union's classes."""
        _ = self.learner_name
        for value, kinds, name in (
            (self.basis, BASES, "basis"),
            (self.tracking.reference, REFERENCE_KINDS, "tracking.reference"),
        ):
            if type(value) not in kinds.values():
                raise checks.ConfigError(
                    f"{name} of type {type(value).__name__} unknown; expected one of "
                    f"{tuple(cls.__name__ for cls in kinds.values())}"
                )

    def _validate_own_settings(self) -> None:
        """A setting that one plant family alone reads keeps its default on the others."""
        defaults = ExperimentConfig()
        for system, entry in SYSTEMS.items():
            for name in entry.own_settings:
                if name in SYSTEMS[self.system].own_settings:
                    continue  # read by this family too (the arm's settings by arm-hand)
                if system != self.system and getattr(self, name) != getattr(defaults, name):
                    raise checks.ConfigError(
                        f"{name} applies to system {system} only, not to {self.system}; "
                        f"leave it out"
                    )


# Loading -------------------------------------------------------------------------------

#: The tagged settings: (path, kinds by name, what the kinds are called).
_VARIANTS: tuple[tuple[tuple[str, ...], dict[str, type], str], ...] = (
    (("learner",), {name: e.settings_class for name, e in LEARNERS.items()}, "learner"),
    (("basis",), BASES, "basis"),
    (("tracking", "reference"), REFERENCE_KINDS, "reference"),
)
#: The blocks each learner had before its settings became the tagged ``learner``.
_OLD_LEARNER_BLOCKS = {name.replace("-", "_"): name for name in LEARNERS}
#: The tracking settings that became the reference's.
_OLD_REFERENCE_SETTINGS = ("amplitude", "frequency", "offset", "period")


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """The system's defaults, then the YAML file at ``path``, then ``KEY=VALUE`` overrides
    (dotted keys, YAML values: ``learner.learning_rate=0.01``); validated.

    The system (``system=...``) and the learner (``learner=ppo``, or a tagged
    ``learner: !PPOConfig {...}``) are read first, from the last override that gives them,
    else from the file, so that the defaults are that system's with that learner (its
    learner settings, and the basis that learner uses on it).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ConfigError: for malformed YAML, unknown keys, wrongly typed values, settings written
            the way older versions did (the message says how to write them now) or
            invalid settings.
    """
    layers = [] if path is None else [(f"config file {path}", _read_file(Path(path)))]
    layers += [(f"override {item!r}", _parse_override(item)) for item in overrides]
    system, learner = ExperimentConfig.system, None
    for _, data in layers:
        if isinstance(data, dict):
            system = data.get("system", system)
            learner = _chosen_learner(data.get("learner")) or learner
    config = defaults_for(system, learner)
    for origin, data in layers:
        config = _merge(config, data, origin)
    return config.validate()


def apply_overrides(config: ExperimentConfig, overrides: Sequence[str]) -> ExperimentConfig:
    """``config`` with ``KEY=VALUE`` overrides applied in order, validated (a learner chosen
    here keeps the config's basis)."""
    for item in overrides:
        config = _merge(config, _parse_override(item), f"override {item!r}")
    return config.validate()


def apply_section_overrides(sections: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``sections`` (settings dataclasses by section name, e.g. ``{"arm": ArmEffects()}``)
    with ``SECTION.KEY=VALUE`` overrides merged in as :func:`load_config` merges them, not
    validated: for a command that reads a few sections only (``fbl_drake robot arm``).

    Raises:
        ConfigError: for an override of another section, an unknown key or a wrongly typed
            value.
    """
    sections = dict(sections)
    for item in overrides:
        data = _parse_override(item)
        (name, value), *_ = data.items()
        if name not in sections or not isinstance(value, dict):
            keys = ", ".join(f"{section}.KEY" for section in sections)
            raise checks.ConfigError(f"override {item!r}: this command reads only {keys}")
        try:
            sections[name] = yaml_load_typed(
                schema=type(sections[name]), data=yaml_dump(value), defaults=sections[name]
            )
        except _LOAD_ERRORS as error:
            why = _load_problem(sections[name], value, error, f"{name}.")
            raise checks.ConfigError(f"malformed override {item!r}: {why}") from None
    return sections


def with_epochs(config: ExperimentConfig, epochs: int) -> ExperimentConfig:
    """``config`` with its learner's budget set to ``epochs`` (least squares: its rounds),
    as the CLI's ``--epochs``; validated."""
    setting = LEARNERS[config.learner_name].epochs_setting
    learner = dataclasses.replace(config.learner, **{setting: epochs})
    return dataclasses.replace(config, learner=learner).validate()


def defaults_for(system: str, learner: str | type | None = None) -> ExperimentConfig:
    """``system``'s default experiment (:data:`SYSTEMS`) with ``learner`` (a name of
    :data:`LEARNERS` or a settings class; None: the system's default learner)."""
    checks.one_of("system", system, SYSTEMS)
    if isinstance(learner, str):
        checks.one_of("learner", learner, LEARNERS)
        learner = LEARNERS[learner].settings_class
    return SYSTEMS[system].defaults(learner)


def process_worker_overrides(num_workers: int) -> list[str]:
    """The overrides that collect rollouts on ``num_workers`` local processes (none for
    one: the serial worker), as ``--workers N`` of the command line does."""
    if num_workers <= 1:
        return []
    return ["workers.backend=process", f"workers.num_workers={num_workers}"]


def _read_file(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"no config file at {path}")
    text = path.read_text(encoding="utf-8")
    if not text.strip():
        raise checks.ConfigError(
            f"config file {path} is empty; expected a YAML mapping of settings"
        )
    try:
        return yaml_load_data(text, private=True)
    except yaml.YAMLError as error:
        raise checks.ConfigError(f"malformed config file {_yaml_problem(error, path)}") from None


def _parse_override(item: str) -> dict[str, Any]:
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise checks.ConfigError(f"override {item!r} must look like KEY=VALUE (e.g. seed=3)")
    try:
        nested: Any = yaml_load_data(value, private=True) if value.strip() else None
    except yaml.YAMLError as error:
        raise checks.ConfigError(
            f"malformed config override {item!r}: {_yaml_problem(error, None)}"
        ) from None
    for part in reversed(key.strip().split(".")):
        nested = {part: nested}
    return nested


def _yaml_problem(error: yaml.YAMLError, path: Path | None) -> str:
    """PyYAML's error on one line: ``FILE, line L, column C: what`` (the value of an
    override has no file)."""
    mark = getattr(error, "problem_mark", None)
    what = getattr(error, "problem", None) or str(error).replace("\n", " ")
    context = getattr(error, "context", None)
    if context:
        what = f"{what} ({context})"
    where = [] if path is None else [str(path)]
    if mark is not None:
        where += [f"line {mark.line + 1}", f"column {mark.column + 1}"]
    return f"{', '.join(where)}: {what}" if where else what


def _chosen_learner(value: Any) -> type | None:
    """The settings class a ``learner`` value chooses (a name or a tagged mapping)."""
    kinds = _VARIANTS[0][1]
    if isinstance(value, str):
        return kinds.get(value)
    if isinstance(value, dict) and "_tag" in value:
        return next((c for c in kinds.values() if "!" + c.__name__ == value["_tag"]), None)
    return None


def _merge(config: ExperimentConfig, data: Any, origin: str) -> ExperimentConfig:
    """``config`` with the settings of ``data`` (parsed YAML) merged in."""
    if not isinstance(data, dict):
        raise checks.ConfigError(
            f"malformed {origin}: expected a YAML mapping of settings, got {data!r:.60}"
        )
    data = copy.deepcopy(data)
    _reject_old_style(data, origin)
    for path, kinds, what in _VARIANTS:
        config = _resolve_variant(config, data, path, kinds, what, origin)
    try:
        return yaml_load_typed(schema=ExperimentConfig, data=yaml_dump(data), defaults=config)
    except _LOAD_ERRORS as error:
        raise checks.ConfigError(
            f"malformed {origin}: {_load_problem(config, data, error)}"
        ) from None


#: What Drake's typed loader raises for a value of the wrong type or an unknown key.
_LOAD_ERRORS = (RuntimeError, TypeError, ValueError, KeyError, AssertionError)


def _load_problem(config: Any, data: dict[str, Any], error: Exception, prefix: str = "") -> str:
    """The typed loader's ``error`` for ``data`` merged into ``config`` (a settings
    dataclass), naming the setting it is about (``prefix``: the path of ``config`` in the
    experiment, ``arm.``): each setting of ``data`` is loaded alone until one fails
    (Drake's message names the value, not where it is)."""
    for path, value in _leaves(data):
        single: Any = value
        for depth in range(len(path), 0, -1):
            parent = _at(data, path[: depth - 1])
            single = {path[depth - 1]: single}
            if "_tag" in parent:
                single["_tag"] = parent["_tag"]
        try:
            yaml_load_typed(schema=type(config), data=yaml_dump(single), defaults=config)
        except _LOAD_ERRORS as failed:
            key, expected = prefix + ".".join(path), _field_type(config, path)
            if expected is None:
                return f"{key} is not a setting ({failed})"
            return f"{key} must be {expected}, got {value!r} ({failed})"
    return str(error)


def _leaves(data: dict[str, Any], path: tuple[str, ...] = ()):
    """(path, value) of every setting in ``data``, nested mappings walked (tags skipped)."""
    for key, value in data.items():
        if key == "_tag":
            continue
        if isinstance(value, dict) and value:
            yield from _leaves(value, (*path, key))
        else:
            yield (*path, key), value


def _at(data: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any]:
    for part in path:
        data = data[part]
    return data


def _field_type(config: Any, path: tuple[str, ...]) -> str | None:
    """What the setting at ``path`` of ``config`` must be, from its dataclass field
    (``an integer``, ``a list of numbers``); None for a key that is not a setting."""
    for depth, part in enumerate(path):
        fields = (
            {f.name: f for f in dataclasses.fields(config)}
            if dataclasses.is_dataclass(config)
            else {}
        )
        if part not in fields:
            return None
        if depth + 1 == len(path):
            return _type_phrase(fields[part].type)
        config = getattr(config, part)
    return None


#: How a message names the value a field of each type takes.
_TYPE_PHRASES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _type_phrase(kind: Any) -> str:
    if kind in _TYPE_PHRASES:
        return _TYPE_PHRASES[kind]
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if typing.get_origin(kind) is list and len(args) == 1:
        return f"a list of {_TYPE_PHRASES.get(args[0], str(args[0])).split(' ', 1)[-1]}s"
    if len(args) < len(typing.get_args(kind)) and len(args) == 1:
        return f"{_type_phrase(args[0])} or null"
    if dataclasses.is_dataclass(kind):
        return f"a mapping of its settings ({', '.join(f.name for f in dataclasses.fields(kind))})"
    return f"of type {getattr(kind, '__name__', kind)}"


def _resolve_variant(
    config: ExperimentConfig,
    data: dict[str, Any],
    path: tuple[str, ...],
    kinds: dict[str, type],
    what: str,
    origin: str,
) -> ExperimentConfig:
    """Make the tagged setting at ``path`` of ``data`` a mapping tagged with its class, and
    ``config``'s value there one of that class (the system's settings of it when the kind
    changes), so that Drake merges the mapping into it field by field."""
    parent = data
    for part in path[:-1]:
        parent = parent.get(part)
        if not isinstance(parent, dict):
            return config
    if path[-1] not in parent:
        return config
    dotted = ".".join(path)
    value, current = parent[path[-1]], _get(config, path)
    settings_class = _variant_class(value, kinds, type(current), dotted, what, origin)
    if type(current) is not settings_class:
        system = SYSTEMS.get(data.get("system", config.system), SYSTEMS["double-pendulum"])
        config = _replaced(config, path, system.block(settings_class))
    mapping = {} if isinstance(value, str) else dict(value)
    mapping.pop("_tag", None)
    names = [f.name for f in dataclasses.fields(settings_class)]
    for key in mapping:
        if key not in names:
            raise checks.ConfigError(
                _not_applying(origin, dotted, key, settings_class, kinds, what)
            )
    parent[path[-1]] = {**mapping, "_tag": "!" + settings_class.__name__}
    return config


def _variant_class(
    value: Any, kinds: dict[str, type], current: type, dotted: str, what: str, origin: str
) -> type:
    if isinstance(value, str):
        if value not in kinds:
            raise checks.ConfigError(
                f"{origin}: {dotted} {value!r} unknown; expected one of {tuple(kinds)}"
            )
        return kinds[value]
    if isinstance(value, dict):
        tag = value.get("_tag")
        if tag is None:
            return current
        for cls in kinds.values():
            if tag == "!" + cls.__name__:
                return cls
        tags = ", ".join("!" + cls.__name__ for cls in kinds.values())
        raise checks.ConfigError(f"{origin}: {dotted} tag {tag} unknown; expected one of {tags}")
    raise checks.ConfigError(
        f"{origin}: {dotted} must be a {what} name (one of {tuple(kinds)}) or a mapping of "
        f"its settings, got {value!r}"
    )


def _not_applying(
    origin: str, dotted: str, key: str, settings_class: type, kinds: dict[str, type], what: str
) -> str:
    names = [f.name for f in dataclasses.fields(settings_class)]
    name = next(n for n, cls in kinds.items() if cls is settings_class)
    having = [n for n, cls in kinds.items() if key in {f.name for f in dataclasses.fields(cls)}]
    message = (
        f"{origin}: {dotted}.{key} does not apply to the {name} {what} "
        f"({settings_class.__name__} has {', '.join(names) or 'no settings'})"
    )
    if having:
        message += f"; {', '.join(having)} {'has' if len(having) == 1 else 'have'} it: " + (
            f"choose one first with -o {dotted}={having[0]}"
        )
    return message


def _get(config: Any, path: tuple[str, ...]) -> Any:
    for part in path:
        config = getattr(config, part)
    return config


def _replaced(config: Any, path: tuple[str, ...], value: Any) -> Any:
    if len(path) == 1:
        return dataclasses.replace(config, **{path[0]: value})
    inner = _replaced(getattr(config, path[0]), path[1:], value)
    return dataclasses.replace(config, **{path[0]: inner})


def _flow(mapping: dict[str, Any]) -> str:
    return yaml.safe_dump(mapping, default_flow_style=True, width=10**6).strip()


def _reject_old_style(data: dict[str, Any], origin: str) -> None:
    """Raise ConfigError, saying how to write it now, for a setting written the way it was
    before the learner, basis and reference became tagged settings."""
    for block, name in _OLD_LEARNER_BLOCKS.items():
        if block in data:
            _reject_old_learner_block(block, name, data[block], origin)
    basis = data.get("basis")
    if isinstance(basis, dict) and "kind" in basis and "_tag" not in basis:
        _reject_old_basis(basis, origin)
    tracking = data.get("tracking")
    if isinstance(tracking, dict) and set(_OLD_REFERENCE_SETTINGS) & set(tracking):
        _reject_old_tracking(tracking, origin)


def _reject_old_learner_block(block: str, name: str, settings: Any, origin: str) -> None:
    settings = settings if isinstance(settings, dict) else {}
    tag = LEARNERS[name].settings_class.__name__
    command = " ".join(f"-o learner.{k}={_flow({'v': v})[4:-1]}" for k, v in settings.items())
    raise checks.ConfigError(
        f"{origin}: the `{block}:` block is gone: a learner's settings are the tagged "
        f"`learner`; write `-o learner={name} {command or '-o learner.SETTING=VALUE'}`, "
        f"or in YAML `learner: !{tag} {_flow(settings)}` (and no `learner: {name}` beside it)"
    )


def _reject_old_basis(basis: dict[str, Any], origin: str) -> None:
    kind, rest = basis["kind"], {k: v for k, v in basis.items() if k != "kind"}
    if kind not in BASES:
        raise checks.ConfigError(
            f"{origin}: basis.kind is gone, and basis kind {kind!r} is unknown; choose one "
            f"of {tuple(BASES)} with -o basis=KIND (YAML: basis: !PolynomialConfig {{...}})"
        )
    raise checks.ConfigError(
        f"{origin}: basis.kind is gone: the basis's tag is its kind; write `-o basis={kind}` "
        f"(then -o basis.SETTING=VALUE), or in YAML "
        f"`basis: !{BASES[kind].__name__} {_flow(rest)}`"
    )


def _reject_old_tracking(tracking: dict[str, Any], origin: str) -> None:
    moved = {k: tracking[k] for k in _OLD_REFERENCE_SETTINGS if k in tracking}
    reference = tracking.get("reference")
    if not isinstance(reference, str) or reference not in REFERENCE_KINDS:
        reference = "square-wave" if "period" in moved else "sinusoid"
    settings_class = REFERENCE_KINDS[reference]
    keys = ", ".join(f"tracking.{k}" for k in moved)
    command = " ".join(f"-o tracking.reference.{k}={v}" for k, v in moved.items())
    kinds = "; ".join(
        f"{n}: {', '.join(f.name for f in dataclasses.fields(c)) or 'none'}"
        for n, c in REFERENCE_KINDS.items()
    )
    raise checks.ConfigError(
        f"{origin}: {keys} {'is a setting' if len(moved) == 1 else 'are settings'} of the "
        f"reference now, and each reference has only its own "
        f"({kinds}); write `-o tracking.reference={reference} {command}`, or in YAML "
        f"`tracking: {{reference: !{settings_class.__name__} {_flow(moved)}}}`"
    )


# Dumping -------------------------------------------------------------------------------


def dump_config(config: ExperimentConfig) -> str:
    """The config as YAML text that :func:`load_config` reads back to an equal config:
    every tagged setting shows its tag, and settings that only another plant family reads
    (``attitude``, ``arm``) are left out."""
    text = yaml_dump_typed(config)
    for path, _, _ in _VARIANTS:
        text = _with_tag(text, path, _get(config, path))
    for system, entry in SYSTEMS.items():
        if system != config.system:
            for name in entry.own_settings:
                if name not in SYSTEMS[config.system].own_settings:
                    text = _without_top_level(text, name)
    return text


def _with_tag(text: str, path: tuple[str, ...], value: Any) -> str:
    """``text`` with the tag of ``value``, the mapping at ``path``, on its line
    (yaml_dump_typed leaves it off for a union's first option), and its settings that are
    None as ``null`` (yaml_dump_typed leaves them out: they would load as the defaults)."""
    lines = text.split("\n")
    start, indent = 0, ""
    for depth, part in enumerate(path):
        for i in range(start, len(lines)):
            line = lines[i]
            if line.startswith(indent) and not line[len(indent) :].startswith(" "):
                if line[len(indent) :].startswith(f"{part}:"):
                    start = i
                    break
                if depth and i > start and len(line) - len(line.lstrip()) < len(indent):
                    return text  # left the parent's block: not there
        else:
            return text
        if depth + 1 < len(path):
            start, indent = start + 1, indent + "  "
    head, rest = lines[start].split(":", 1)
    if not rest.strip().startswith("!"):
        tag = type(value).__name__
        lines[start] = f"{head}: !{tag}{(' ' + rest.strip()) if rest.strip() else ''}"
    nulls = [
        f"{indent}  {f.name}: null"
        for f in dataclasses.fields(value)
        if getattr(value, f.name) is None
    ]
    if nulls and lines[start].endswith("{}"):
        lines[start] = lines[start][:-3]
    lines[start + 1 : start + 1] = nulls
    return "\n".join(lines)


def _without_top_level(text: str, name: str) -> str:
    return re.sub(rf"^{name}:.*\n(?:[ -].*\n)*", "", text, count=1, flags=re.MULTILINE)
