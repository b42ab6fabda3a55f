"""The registry of learners, :data:`LEARNERS`: a learner is one class, one settings class
and one entry here; :data:`LearnerConfig` is the union of their settings (the experiment
config's tagged ``learner``)."""

from dataclasses import dataclass

from fbl_drake.learning.learner import Learner
from fbl_drake.learning.least_squares import LeastSquares, LeastSquaresConfig
from fbl_drake.learning.natural_gradient import NaturalGradient, NaturalGradientConfig
from fbl_drake.learning.ppo import PPO, PPOConfig
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig

__all__ = ["LEARNERS", "LearnerConfig", "LearnerEntry"]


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


#: Every learner by name.
LEARNERS: dict[str, LearnerEntry] = {
    "least-squares": LearnerEntry(LeastSquares, LeastSquaresConfig, "rounds"),
    "reinforce": LearnerEntry(Reinforce, ReinforceConfig, "epochs"),
    "ppo": LearnerEntry(PPO, PPOConfig, "epochs"),
    "natural-gradient": LearnerEntry(NaturalGradient, NaturalGradientConfig, "epochs"),
}
#: Any learner's settings; the first is the default's. NaturalGradientConfig comes before
#: the ReinforceConfig it extends, so that a dump finds its own tag first.
LearnerConfig = LeastSquaresConfig | NaturalGradientConfig | ReinforceConfig | PPOConfig
