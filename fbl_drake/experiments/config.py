"""The typed experiment configuration, loaded from YAML (safely) with overrides.

No ``from __future__ import annotations`` here or in modules of config dataclasses:
Drake's typed YAML loader reads the field types, which must not be strings.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

from fbl_drake.bases.make_parameterization import BASIS_KINDS
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.learning.natural_gradient import NaturalGradientConfig
from fbl_drake.learning.reinforce import ReinforceConfig

LEARNERS = ("least-squares", "reinforce", "natural-gradient")
REFERENCES = ("sinusoid", "square-wave")


@dataclass
class BasisConfig:
    """The learned correction's basis.

    The default, polynomials of degree 4 on (sin q, cos q, q'), is the basis study's pick
    for the double pendulum (``bench/basis_study.py``, docs/analysis.md): the least-squares
    learner reaches a held-out l-bar 2e-7 of the nominal's with it, against 3.9e-4 with
    the paper's 150 RBFs (``-o basis.kind=rbf``, what the REINFORCE reproduction uses).

    Attributes:
        kind: ``polynomial`` or ``rbf``.
        num_functions: number of RBFs (paper: 150).
        width_scale: RBF width as a multiple of the median distance between centres.
        degree: polynomial degree.
        num_state_samples: samples of X used to standardise features and place centres.
    """

    kind: str = "polynomial"
    num_functions: int = 150
    width_scale: float = 1.0
    degree: int = 4
    num_state_samples: int = 4096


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
class ExperimentConfig:
    """One training-and-evaluation experiment.

    Attributes:
        system: the plant family (``double-pendulum``).
        seed: the seed of every random draw of training (basis centres, rollouts).
        learner: ``least-squares`` (default for linear bases), ``reinforce`` (the paper's)
            or ``natural-gradient`` (REINFORCE preconditioned by the Fisher matrix).
        nominal_scale: nominal model parameters = true ones times this (paper: 0.5).
        dt: sample period of the zero-order hold (s).
        num_steps: samples per training rollout (paper: 0.25 s / 0.05 s = 5).
        rate_limit: initial joint rates are drawn from U(-rate_limit, rate_limit).
        divergence_penalty: the loss a diverged rollout's failing step gets.
        integrator_accuracy: target accuracy of the error-controlled integrator.
        checkpoint_every: epochs between atomic checkpoints.
    """

    system: str = "double-pendulum"
    seed: int = 0
    learner: str = "least-squares"
    nominal_scale: float = 0.5
    dt: float = 0.05
    num_steps: int = 5
    rate_limit: float = 0.5
    divergence_penalty: float = 100.0
    integrator_accuracy: float = 1e-4
    checkpoint_every: int = 1
    basis: BasisConfig = field(default_factory=BasisConfig)
    reinforce: ReinforceConfig = field(default_factory=ReinforceConfig)
    natural_gradient: NaturalGradientConfig = field(default_factory=NaturalGradientConfig)
    least_squares: LeastSquaresConfig = field(default_factory=LeastSquaresConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def validate(self) -> "ExperimentConfig":
        """Check every setting; raise ValueError naming the first bad one."""
        from fbl_drake.plants import PLANT_FACTORIES

        if self.system not in PLANT_FACTORIES:
            raise ValueError(
                f"system {self.system!r} unknown; expected one of {tuple(PLANT_FACTORIES)}"
            )
        if self.learner not in LEARNERS:
            raise ValueError(f"learner {self.learner!r} unknown; expected one of {LEARNERS}")
        if self.basis.kind not in BASIS_KINDS:
            raise ValueError(
                f"basis.kind {self.basis.kind!r} unknown; expected one of {BASIS_KINDS}"
            )
        if self.tracking.reference not in REFERENCES:
            raise ValueError(
                f"tracking.reference {self.tracking.reference!r} unknown; expected one of {REFERENCES}"
            )
        positive = {
            "nominal_scale": self.nominal_scale,
            "dt": self.dt,
            "integrator_accuracy": self.integrator_accuracy,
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
        if not (math.isfinite(self.rate_limit) and self.rate_limit >= 0):
            raise ValueError(f"rate_limit must be finite and >= 0, got {self.rate_limit!r}")
        self.reinforce.validate()
        self.natural_gradient.validate()
        self.least_squares.validate()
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
    config = ExperimentConfig()
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no config file at {path}")
        text = path.read_text(encoding="utf-8")
        if not text.strip():
            raise ValueError(f"config file {path} is empty; expected a YAML mapping of settings")
        config = _parse(text, ExperimentConfig, config, str(path))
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
    return config.validate()


def dump_config(config: ExperimentConfig) -> str:
    """The config as YAML text that :func:`load_config` reads back to an equal config."""
    return yaml_dump_typed(config)
