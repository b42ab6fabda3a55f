"""The typed experiment configuration, loaded from YAML (safely) with overrides.

No ``from __future__ import annotations`` here or in modules of config dataclasses:
Drake's typed YAML loader reads the field types, which must not be strings.
"""

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from fbl_drake.bases.make_parameterization import BASIS_KINDS
from fbl_drake.bases.mlp_correction import MLP_STRUCTURES
from fbl_drake.learning.learner import Learner
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.make_rollout_worker import BACKENDS
from fbl_drake.learning.natural_gradient import NaturalGradient, NaturalGradientConfig
from fbl_drake.learning.ppo import PPO, PPOConfig
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig
from fbl_drake.plants.arm_effects import ArmEffects


@dataclass(frozen=True)
class LearnerEntry:
    """One learner of the registry :data:`LEARNERS`.

    Attributes:
        learner_class: built as ``learner_class(problem, settings, seed=seed)``.
        config_attribute: the :class:`ExperimentConfig` field holding its settings.
        epochs_setting: the field of those settings that the CLI's ``--epochs`` sets.
    """

    learner_class: type[Learner]
    config_attribute: str
    epochs_setting: str


#: Every learner by name: a learner is one class, one entry here and one settings field of
#: ExperimentConfig.
LEARNERS: dict[str, LearnerEntry] = {
    "least-squares": LearnerEntry(LeastSquares, "least_squares", "rounds"),
    "reinforce": LearnerEntry(Reinforce, "reinforce", "epochs"),
    "ppo": LearnerEntry(PPO, "ppo", "epochs"),
    "natural-gradient": LearnerEntry(NaturalGradient, "natural_gradient", "epochs"),
}
REFERENCES = ("sinusoid", "square-wave", "figure-eight", "corkscrew")
#: The paper's double-pendulum basis as overrides: 150 Gaussian RBFs at width 1 (what the
#: REINFORCE reproduction and the SB3 comparison use; the library's default is polynomial).
PAPER_RBF_BASIS = ("basis.kind=rbf", "basis.num_functions=150", "basis.width_scale=1.0")
ATTITUDES = ("paper", "rigid-body")

#: Each system's defaults where they differ from ExperimentConfig's (the double pendulum's):
#: dotted keys as in ``-o KEY=VALUE``. A config file or override still wins.
SYSTEM_DEFAULTS: dict[str, dict[str, Any]] = {
    "double-pendulum": {},
    "quadrotor": {
        # The paper: dt = 0.01 s, 25-step rollouts, nominal mass and inertias x 0.6.
        "dt": 0.01,
        "num_steps": 25,
        "nominal_scale": 0.6,
        "rate_limit": 1.0,
        # DESIGN §8: degree 3 in (sin/cos of the angles, rates, thrust and its rate).
        "basis.kind": "polynomial",
        "basis.degree": 3,
        # Every monomial: capping cos at 1 (the double pendulum's) gave the same l-bar
        # (0.3 % lower) and tracking (0.8 % worse) with a Gram matrix conditioned 4.5e9
        # instead of 811 on its range (the small angles make cos ~ 1 - sin²/2 nearly).
        "basis.cos_degree": None,
        "least_squares.rollouts_per_round": 250,
        "tracking.reference": "figure-eight",
        "tracking.duration": 20.0,
    },
    "arm": {
        # The paper: one-step rollouts of 0.05 s, 1,250 per epoch, 100 epochs of PPO on an
        # MLP of 2 x 128 tanh; the nominal model is the description as it is.
        "nominal_scale": 1.0,
        "num_steps": 1,
        # The description's 0.7 damping on the light wrist makes the arm stiff for explicit
        # integration; 1e-3 moves a 0.05 s step by < 4e-4 rad/s (bench/arm.py) at 0.6x
        # the integrator steps of 1e-4.
        "integrator_accuracy": 1e-3,
        # LQR on the 0.5 rad square-wave steps asks for |v_i| up to about 2.7 per joint.
        "virtual_input_radius": 3.0,
        # X: the joints within 0.5 rad of the tracking set's centre (the set points are
        # +-0.25 rad; the ideal controller's tracking stays within 0.27). Over the whole
        # joint range PPO's MLP won its average far from where tracking runs, and its
        # controller went unstable (docs/arm.md).
        "arm.joint_range": 0.5,
        "learner": "ppo",
        "basis.kind": "mlp",
        "basis.hidden_sizes": [128, 128],
        "ppo.epochs": 100,
        "ppo.rollouts_per_epoch": 1250,
        # Square-wave set points around ArmFactory.reference_centre, period 5 s, 20 s.
        "tracking.reference": "square-wave",
        "tracking.amplitude": 0.25,
        # LQR weights 30 : 1 (the paper's 10 : 1 leaves the 0.5 rad steps unsettled after
        # the 2.5 s half-period).
        "tracking.state_cost": 30.0,
        "tracking.period": 5.0,
        "tracking.duration": 20.0,
    },
}
#: Defaults of one learner on one system, applied after SYSTEM_DEFAULTS when that learner
#: is chosen (by a config file, ``-o learner=...`` or ``--learner``).
SYSTEM_LEARNER_DEFAULTS: dict[tuple[str, str], dict[str, Any]] = {
    # The paper's quadrotor correction for PPO: an MLP of 2 x 64 tanh (basis.hidden_sizes).
    ("quadrotor", "ppo"): {"basis.kind": "mlp"},
    # The arm's least-squares comparison: as many transitions as PPO's budget (3 rounds of
    # 41,667 one-step rollouts: 125,001), on the arm's basis study's pick (bench/
    # basis_study.py --system arm, docs/analysis.md): polynomials of degree 2 with each cos
    # q to the first power (l-bar 0.0111 against 0.0140 for the 150 RBFs it replaces,
    # `-o basis.kind=rbf`, which track 1.4 x worse).
    ("arm", "least-squares"): {
        "basis.kind": "polynomial",
        "basis.degree": 2,
        "least_squares.rounds": 3,
        "least_squares.rollouts_per_round": 41667,
    },
}


@dataclass
class BasisConfig:
    """The learned correction's basis.

    The default, polynomials of degree 4 on (sin q, cos q, q') with every cos q to at most
    the first power (``cos_degree: 1``: the same span and l-bar as all 630 monomials with
    465, and a full-rank Gram matrix), is the basis study's pick for the double pendulum
    (``bench/basis_study.py``, docs/analysis.md): the least-squares learner reaches a
    held-out l-bar 2e-7 of the nominal's with it, against 3.9e-4 with the paper's 150 RBFs
    (``-o basis.kind=rbf``, what the REINFORCE reproduction uses).

    Attributes:
        kind: ``polynomial`` or ``rbf`` (both linear in theta) or ``mlp`` (a tanh network).
        num_functions: number of RBFs (paper: 150).
        width_scale: RBF width as a multiple of the median distance between centres.
        degree: polynomial degree.
        num_state_samples: samples of X used to standardise features and place centres.
        hidden_sizes: the MLP's hidden widths (paper: [64, 64] quadrotor, [128, 128] arm).
        mlp_structure: the MLP's form: ``affine`` (beta(x) + alpha(x) v, the paper's) or
            ``joint`` (one network of (x, v), as an RL library's policy network).
        cos_degree: polynomials only: the largest power of each cos q feature (null: up
            to ``degree``, every monomial; 1, the default, keeps the span and drops the
            monomials that sin² + cos² = 1 makes dependent, so that the Gram matrix has
            full rank).
    """

    kind: str = "polynomial"
    num_functions: int = 150
    width_scale: float = 1.0
    degree: int = 4
    num_state_samples: int = 4096
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    mlp_structure: str = "affine"
    cos_degree: int | None = 1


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


@dataclass
class TrackingConfig:
    """The tracking task used by ``evaluate`` and ``track``.

    Attributes:
        reference: ``sinusoid`` (y_d = offset + amplitude sin(frequency t)) or
            ``square-wave`` (set points between offset - amplitude and offset + amplitude).
        amplitude, frequency, offset: of the reference, on every output.
        period: of the square wave (s).
        duration: simulated time (s).
        initial_error: the run starts on the reference plus this offset on every output
            (rad); 0 measures tracking alone, the paper's Fig. 2a starts off it.
        state_cost, input_cost: LQR weights on the reference model (paper: 10 : 1).
    """

    reference: str = "sinusoid"
    amplitude: float = 0.5
    frequency: float = 1.0
    offset: float = 0.0
    period: float = 5.0
    duration: float = 10.0
    initial_error: float = 0.0
    state_cost: float = 10.0
    input_cost: float = 1.0


@dataclass
class WorkersConfig:
    """Where training rollouts run (every backend gives the same batches).

    Attributes:
        backend: ``serial`` (one Simulator in the main process), ``process`` (local
            worker processes) or ``ray`` (Ray actors; the ``ray`` extra).
        num_workers: processes or actors (1 for ``serial``).
        ray_address: ``ray`` only: an existing cluster's address (``auto``,
            ``ray://host:10001``); empty starts a local Ray instance.
    """

    backend: str = "serial"
    num_workers: int = 1
    ray_address: str = ""

    def validate(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(
                f"workers.backend {self.backend!r} unknown; expected one of {BACKENDS}"
            )
        if isinstance(self.num_workers, bool) or self.num_workers < 1:
            raise ValueError(f"workers.num_workers must be >= 1, got {self.num_workers!r}")
        if self.backend == "serial" and self.num_workers != 1:
            raise ValueError(
                f"workers.num_workers={self.num_workers} needs workers.backend=process or "
                "ray (serial runs one worker)"
            )
        if self.ray_address and self.backend != "ray":
            raise ValueError(
                f"workers.ray_address {self.ray_address!r} is read by workers.backend=ray only"
            )


@dataclass
class ExperimentConfig:
    """One training-and-evaluation experiment.

    Attributes:
        system: the plant family (``double-pendulum``, ``quadrotor`` or ``arm``); its own
            defaults (``SYSTEM_DEFAULTS``, and ``SYSTEM_LEARNER_DEFAULTS`` for its learner)
            apply to every setting not given.
        seed: the seed of every random draw of training (basis centres, rollouts).
        learner: ``least-squares`` (default for linear bases), ``reinforce`` (the paper's
            for the double pendulum) or ``ppo`` (the paper's for the quadrotor) or ``natural-gradient``
            (REINFORCE preconditioned by the Fisher matrix); see
            :data:`LEARNERS`.
        nominal_scale: nominal model parameters = true ones times this (paper: 0.5).
        dt: sample period of the zero-order hold (s).
        num_steps: samples per training rollout (paper: 0.25 s / 0.05 s = 5).
        rate_limit: initial rates are drawn from U(-rate_limit, rate_limit): the joint rates
            of the double pendulum; the angular rates of the quadrotor (its thrust rate:
            ±2.5, see QuadrotorFactory).
        attitude: the quadrotor's attitude model, ``paper`` or ``rigid-body``.
        divergence_penalty: the loss a diverged rollout's failing step gets.
        integrator_accuracy: target accuracy of the error-controlled integrator.
        virtual_input_radius: training and held-out v_k are uniform on the ball of this
            radius (the paper: 1); it should cover the v that tracking asks for.
        checkpoint_every: epochs between atomic checkpoints.
        workers: where rollouts run (``serial``, ``process``, ``ray``) and on how many.
        arm: the arm's unmodelled effects (``arm.effects``, their parameters and seed).
    """

    system: str = "double-pendulum"
    seed: int = 0
    learner: str = "least-squares"
    nominal_scale: float = 0.5
    dt: float = 0.05
    num_steps: int = 5
    rate_limit: float = 0.5
    attitude: str = "paper"
    divergence_penalty: float = 100.0
    integrator_accuracy: float = 1e-4
    virtual_input_radius: float = 1.0
    checkpoint_every: int = 1
    basis: BasisConfig = field(default_factory=BasisConfig)
    reinforce: ReinforceConfig = field(default_factory=ReinforceConfig)
    natural_gradient: NaturalGradientConfig = field(default_factory=NaturalGradientConfig)
    least_squares: LeastSquaresConfig = field(default_factory=LeastSquaresConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    workers: WorkersConfig = field(default_factory=WorkersConfig)
    arm: ArmEffects = field(default_factory=ArmEffects)

    def validate(self) -> "ExperimentConfig":
        """Check every setting; raise ValueError naming the first bad one."""
        from fbl_drake.plants import PLANT_FACTORIES

        if self.system not in PLANT_FACTORIES:
            raise ValueError(
                f"system {self.system!r} unknown; expected one of {tuple(PLANT_FACTORIES)}"
            )
        if self.attitude not in ATTITUDES:
            raise ValueError(f"attitude {self.attitude!r} unknown; expected one of {ATTITUDES}")
        if self.learner not in LEARNERS:
            raise ValueError(f"learner {self.learner!r} unknown; expected one of {tuple(LEARNERS)}")
        if self.basis.kind not in BASIS_KINDS:
            raise ValueError(
                f"basis.kind {self.basis.kind!r} unknown; expected one of {BASIS_KINDS}"
            )
        if self.basis.mlp_structure not in MLP_STRUCTURES:
            raise ValueError(
                f"basis.mlp_structure {self.basis.mlp_structure!r} unknown; expected one of "
                f"{MLP_STRUCTURES}"
            )
        cos_degree = self.basis.cos_degree
        if cos_degree is not None and (
            isinstance(cos_degree, bool) or not isinstance(cos_degree, int) or cos_degree < 0
        ):
            raise ValueError(
                f"basis.cos_degree must be an integer >= 0 or null, got {cos_degree!r}"
            )
        if self.tracking.reference not in REFERENCES:
            raise ValueError(
                f"tracking.reference {self.tracking.reference!r} unknown; expected one of {REFERENCES}"
            )
        positive = {
            "nominal_scale": self.nominal_scale,
            "dt": self.dt,
            "integrator_accuracy": self.integrator_accuracy,
            "virtual_input_radius": self.virtual_input_radius,
            "basis.width_scale": self.basis.width_scale,
            "tracking.duration": self.tracking.duration,
            "tracking.period": self.tracking.period,
            "tracking.state_cost": self.tracking.state_cost,
            "tracking.input_cost": self.tracking.input_cost,
        }
        for name, value in positive.items():
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        at_least_one = {
            "num_steps": self.num_steps,
            "checkpoint_every": self.checkpoint_every,
            "basis.num_functions": self.basis.num_functions,
            "evaluation.num_samples": self.evaluation.num_samples,
            "evaluation.every": self.evaluation.every,
        }
        for name, value in at_least_one.items():
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value!r}")
        if self.basis.kind == "rbf" and self.basis.num_functions < 2:
            raise ValueError(
                f"basis.num_functions must be >= 2 for rbf, got {self.basis.num_functions}"
            )
        if self.basis.num_state_samples < self.basis.num_functions:
            raise ValueError(
                f"basis.num_state_samples ({self.basis.num_state_samples}) must be >= "
                f"basis.num_functions ({self.basis.num_functions})"
            )
        if self.basis.kind == "mlp" and (
            not self.basis.hidden_sizes or min(self.basis.hidden_sizes) < 1
        ):
            raise ValueError(
                f"basis.hidden_sizes must list one or more widths >= 1 (e.g. [64, 64]), got "
                f"{self.basis.hidden_sizes!r}"
            )
        if not (math.isfinite(self.rate_limit) and self.rate_limit >= 0):
            raise ValueError(f"rate_limit must be finite and >= 0, got {self.rate_limit!r}")
        for entry in LEARNERS.values():
            getattr(self, entry.config_attribute).validate()
        self.workers.validate()
        self.arm.validate()
        return self


def _parse(text: str, schema: type, defaults: Any, origin: str) -> Any:
    try:
        yaml.safe_load(text)  # syntax errors first, with the line YAML reports
        return yaml_load_typed(schema=schema, data=text, defaults=defaults)
    except (yaml.YAMLError, RuntimeError, TypeError, ValueError, KeyError, AssertionError) as error:
        raise ValueError(f"malformed config {origin}: {error}") from error


def load_config(
    path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()
) -> ExperimentConfig:
    """Defaults, then the YAML file at ``path``, then ``KEY=VALUE`` overrides (dotted keys,
    YAML values: ``reinforce.learning_rate=0.01``); validated.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ValueError: for malformed YAML, unknown keys, wrongly typed values or invalid settings.
    """
    text = None
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no config file at {path}")
        text = path.read_text(encoding="utf-8")
        if not text.strip():
            raise ValueError(f"config file {path} is empty; expected a YAML mapping of settings")
    system = _setting_of("system", text, overrides, str(path))
    config = defaults_for(system, _setting_of("learner", text, overrides, str(path)))
    if text is not None:
        config = _parse(text, ExperimentConfig, config, str(path))
    config = _apply_overrides(config, overrides)
    return config.validate()


def process_worker_overrides(num_workers: int) -> list[str]:
    """The overrides that collect rollouts on ``num_workers`` local processes (none for
    one: the serial worker), as ``--workers N`` of the command line does."""
    if num_workers <= 1:
        return []
    return ["workers.backend=process", f"workers.num_workers={num_workers}"]


def defaults_for(system: str, learner: str | None = None) -> ExperimentConfig:
    """ExperimentConfig's defaults with ``system``'s own (``SYSTEM_DEFAULTS``) applied, then
    those of ``learner`` on it (``SYSTEM_LEARNER_DEFAULTS``; None: the system's default
    learner)."""
    if system not in SYSTEM_DEFAULTS:
        raise ValueError(f"system {system!r} unknown; expected one of {tuple(SYSTEM_DEFAULTS)}")
    config = _apply_overrides(ExperimentConfig(system=system), _items(SYSTEM_DEFAULTS[system]))
    learner = config.learner if learner is None else learner
    extra = SYSTEM_LEARNER_DEFAULTS.get((system, learner), {})
    return _apply_overrides(config, _items(extra))


def _items(settings: dict[str, Any]) -> list[str]:
    """``KEY=VALUE`` overrides of a settings dict, each value as YAML (None is ``null``)."""
    return [f"{key}={json.dumps(value)}" for key, value in settings.items()]


def _setting_of(
    name: str, text: str | None, overrides: list[str] | tuple[str, ...], origin: str
) -> str | None:
    """A top-level setting (``system``, ``learner``) of a config: the last ``name=``
    override, else the file's; None when neither gives it (``system``: its default)."""
    for item in reversed(list(overrides)):
        key, sep, value = item.partition("=")
        if sep and key.strip() == name:
            return value.strip()
    if text is not None:
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise ValueError(f"malformed config {origin}: {error}") from error
        if isinstance(data, dict) and isinstance(data.get(name), str):
            return data[name]
    return ExperimentConfig.system if name == "system" else None


def _apply_overrides(config: ExperimentConfig, overrides) -> ExperimentConfig:
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"override {item!r} must look like KEY=VALUE (e.g. seed=3)")
        try:
            nested: Any = yaml.safe_load(value) if value.strip() else None
        except yaml.YAMLError as error:
            raise ValueError(f"malformed config override {item!r}: {error}") from error
        for part in reversed(key.strip().split(".")):
            nested = {part: nested}
        config = _parse(yaml.safe_dump(nested), ExperimentConfig, config, f"override {item!r}")
    return config


def dump_config(config: ExperimentConfig) -> str:
    """The config as YAML text that :func:`load_config` reads back to an equal config."""
    return yaml_dump_typed(config)
