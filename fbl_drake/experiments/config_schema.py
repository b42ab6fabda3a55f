"""The typed experiment configuration: :class:`ExperimentConfig` and its own sections.

The polymorphic parts are tagged unions, read by Drake's ``yaml_load_typed`` as
manipulation's scenarios are: the tag is the settings class's name, and each class holds
only the settings of its kind, so a setting that does not apply cannot be written::

    system: arm
    learner: !PPOConfig {epochs: 100}
    basis: !MlpConfig {hidden_sizes: [128, 128]}
    tracking: {reference: !SquareWaveConfig {amplitude: 0.25, period: 5.0}}

No ``from __future__ import annotations`` here or in modules of config dataclasses:
Drake's typed YAML loader reads the field types, which must not be strings.
"""

import functools
from dataclasses import dataclass, field
from typing import Self

from fbl_drake import checks
from fbl_drake.bases.basis_config import BASES, BasisConfig, PolynomialConfig
from fbl_drake.diagrams.training_diagram import BLOCK_FORMS
from fbl_drake.experiments.learners import LEARNERS, LearnerConfig
from fbl_drake.experiments.systems import SYSTEMS
from fbl_drake.experiments.tracking_config import REFERENCE_KINDS, TrackingConfig
from fbl_drake.experiments.worker_backends import WORKER_BACKENDS
from fbl_drake.learning.divergence_stop import DivergenceStop
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.plants import ArmEffects
from fbl_drake.plants.quadrotor_plant import ATTITUDE_MODELS
from fbl_drake.robot.robot_config import RobotConfig

__all__ = [
    "ATTITUDES",
    "EvaluationConfig",
    "ExperimentConfig",
    "VARIANTS",
    "WorkersConfig",
    "defaults_for",
]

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

    def validate(self, prefix: str = "evaluation") -> Self:
        """Check every setting; raise ConfigError naming the first bad one."""
        checks.integer(checks.key(prefix, "num_samples"), self.num_samples)
        checks.integer(checks.key(prefix, "seed"), self.seed, minimum=0)
        checks.integer(checks.key(prefix, "every"), self.every)
        return self


@dataclass
class WorkersConfig:
    """Where training rollouts run (every simulating backend gives the same batches).

    Attributes:
        backend: a key of :data:`WORKER_BACKENDS`: ``serial`` (one Simulator in the main
            process), ``process`` (local worker processes), ``ray`` (Ray actors; the
            ``ray`` extra) or ``robot`` (a robot over LCM, ``robot.*``: transitions along
            its own motion, docs/robot.md).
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

    def validate(self, prefix: str = "workers") -> Self:
        """Check every setting; raise ConfigError naming the first bad one."""
        backend, count = checks.key(prefix, "backend"), checks.key(prefix, "num_workers")
        checks.one_of(backend, self.backend, WORKER_BACKENDS)
        checks.one_of(checks.key(prefix, "blocks"), self.blocks, BLOCK_FORMS)
        checks.integer(count, self.num_workers)
        one_worker = WORKER_BACKENDS[self.backend].one_worker
        if one_worker and self.num_workers != 1:
            raise checks.ConfigError(
                f"{count}={self.num_workers}: {backend}={self.backend} {one_worker}"
            )
        if self.ray_address and self.backend != "ray":
            raise checks.ConfigError(
                f"{checks.key(prefix, 'ray_address')} {self.ray_address!r} is read by "
                f"{backend}=ray only"
            )
        return self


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

    def validate(self, prefix: str = "") -> Self:
        """Check every setting; raise ConfigError naming the first bad one (``prefix``:
        the experiment's own key, empty)."""
        key = functools.partial(checks.key, prefix)
        checks.one_of(key("system"), self.system, SYSTEMS)
        checks.integer(key("seed"), self.seed, minimum=0)
        for name in ("nominal_scale", "dt", "integrator_accuracy", "virtual_input_radius"):
            checks.positive(key(name), getattr(self, name))
        checks.integer(key("num_steps"), self.num_steps)
        checks.integer(key("checkpoint_every"), self.checkpoint_every)
        checks.non_negative(key("rate_limit"), self.rate_limit)
        checks.non_negative(key("divergence_penalty"), self.divergence_penalty)
        self.divergence_stop.validate(key("divergence_stop"))
        checks.one_of(key("attitude"), self.attitude, ATTITUDES)
        self._validate_variants(prefix)
        self.learner.validate(key("learner"))
        self.basis.validate(key("basis"))
        self.evaluation.validate(key("evaluation"))
        self.tracking.validate(key("tracking"))
        self.workers.validate(key("workers"))
        self.robot.validate()
        self._validate_backend_system(prefix)
        self.arm.validate(key("arm"))
        checks.boolean(key("record_transitions"), self.record_transitions)
        if "arm" in SYSTEMS[self.system].own_settings:
            self.arm.check_hold(self.dt)
        self._validate_own_settings(prefix)
        return self

    def _validate_backend_system(self, prefix: str) -> None:
        """The rollout backend drives this plant family."""
        backend = WORKER_BACKENDS[self.workers.backend]
        if backend.systems and self.system not in backend.systems:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'workers.backend')}={self.workers.backend} drives "
                f"system {', '.join(backend.systems)} only, not {self.system}: it "
                f"{backend.systems_reason}"
            )

    def _validate_variants(self, prefix: str) -> None:
        """Each tagged setting holds one of its union's classes."""
        _ = self.learner_name
        for value, kinds, name in (
            (self.basis, BASES, "basis"),
            (self.tracking.reference, REFERENCE_KINDS, "tracking.reference"),
        ):
            if type(value) not in kinds.values():
                raise checks.ConfigError(
                    f"{checks.key(prefix, name)} of type {type(value).__name__} unknown; expected one of "
                    f"{tuple(cls.__name__ for cls in kinds.values())}"
                )

    def _validate_own_settings(self, prefix: str) -> None:
        """A setting that one plant family alone reads keeps its default on the others."""
        defaults = ExperimentConfig()
        for system, entry in SYSTEMS.items():
            for name in entry.own_settings:
                if name in SYSTEMS[self.system].own_settings:
                    continue  # read by this family too (the arm's settings by arm-hand)
                if system != self.system and getattr(self, name) != getattr(defaults, name):
                    raise checks.ConfigError(
                        f"{checks.key(prefix, name)} applies to system {system} only, not to "
                        f"{self.system}; "
                        f"leave it out"
                    )


#: The tagged settings: (path, kinds by name, what the kinds are called).
VARIANTS: tuple[tuple[tuple[str, ...], dict[str, type], str], ...] = (
    (("learner",), {name: e.settings_class for name, e in LEARNERS.items()}, "learner"),
    (("basis",), BASES, "basis"),
    (("tracking", "reference"), REFERENCE_KINDS, "reference"),
)


def defaults_for(system: str, learner: str | type | None = None) -> ExperimentConfig:
    """``system``'s default experiment (:data:`SYSTEMS`) with ``learner`` (a name of
    :data:`LEARNERS` or a settings class; None: the system's default learner)."""
    checks.one_of("system", system, SYSTEMS)
    if isinstance(learner, str):
        checks.one_of("learner", learner, LEARNERS)
        learner = LEARNERS[learner].settings_class
    return ExperimentConfig(**SYSTEMS[system].default_settings(learner))
