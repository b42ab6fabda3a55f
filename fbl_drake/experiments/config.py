"""The experiment configuration's public face: the typed :class:`ExperimentConfig`
(``config_schema``), the registries of plant families and learners (``systems``,
``learners``), overrides (``config_overrides``) and YAML (``config_yaml``).

``load_config(path, overrides)`` gives the system's defaults, then the file, then the
``KEY=VALUE`` overrides, validated; ``dump_config`` writes what it reads back.
"""

from fbl_drake.bases.basis_config import BasisConfig, MlpConfig, PolynomialConfig, RbfConfig
from fbl_drake.experiments.config_overrides import (
    PAPER_RBF_BASIS,
    apply_overrides,
    apply_section_overrides,
    process_worker_overrides,
    with_epochs,
)
from fbl_drake.experiments.config_schema import (
    ATTITUDES,
    EvaluationConfig,
    ExperimentConfig,
    WorkersConfig,
    defaults_for,
)
from fbl_drake.experiments.config_yaml import dump_config, load_config
from fbl_drake.experiments.learners import LEARNERS, LearnerConfig, LearnerEntry
from fbl_drake.experiments.systems import SYSTEMS, SystemEntry
from fbl_drake.experiments.tracking_config import (
    REFERENCES,
    CircleConfig,
    CorkscrewConfig,
    FigureEightConfig,
    ReferenceConfig,
    SinusoidConfig,
    SquareWaveConfig,
    TrackingConfig,
)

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
    "apply_section_overrides",
    "defaults_for",
    "dump_config",
    "load_config",
    "process_worker_overrides",
    "with_epochs",
]
