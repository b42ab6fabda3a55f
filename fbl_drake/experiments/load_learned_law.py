"""A run's linearizing law as one Drake System, to place in any diagram."""

from pathlib import Path

import numpy as np

from fbl_drake import checks
from fbl_drake.diagrams.learned_law import LearnedLaw
from fbl_drake.experiments.config import ExperimentConfig
from fbl_drake.experiments.train_job import CHECKPOINT_FILE, CONFIG_FILE, load_run
from fbl_drake.learning.learner import Learner
from fbl_drake.learning.problem import CONTROLLERS, LinearizationProblem


def check_run_folder(run_dir: str | Path) -> Path:
    """``run_dir`` as a Path if it is a run folder (``config.yaml`` and ``checkpoint.pt``).

    Raises:
        FileNotFoundError: naming what is missing and what writes a run folder.
    """
    run_dir = Path(run_dir)
    missing = [name for name in (CONFIG_FILE, CHECKPOINT_FILE) if not (run_dir / name).is_file()]
    if missing:
        what = "does not exist" if not run_dir.is_dir() else f"has no {' and no '.join(missing)}"
        raise FileNotFoundError(
            f"{run_dir} is not a run folder: it {what} (a run folder is written by "
            "`python -m fbl_drake train` or `python -m fbl_drake fit`)"
        )
    return run_dir


def law_of(problem: LinearizationProblem, controller: str, theta: np.ndarray | None) -> LearnedLaw:
    """The ``controller``'s law of ``problem`` (``learned``: the nominal law and the
    correction with ``theta``; ``nominal`` or ``ideal``: that model's law alone)."""
    checks.one_of("controller", controller, CONTROLLERS)
    if controller != "learned":
        return LearnedLaw(problem.make_controller(controller))
    return LearnedLaw(problem.make_controller("nominal"), problem.parameterization, theta)


def load_deployment(
    run_dir: str | Path, controller: str = "learned", overrides: tuple[str, ...] = ()
) -> tuple[ExperimentConfig, LinearizationProblem, LearnedLaw, Learner]:
    """The run's config (with ``overrides``), problem, ``controller``'s law and the learner
    its checkpoint restored (its fit's ridge, for ``control``'s trust).

    Raises:
        FileNotFoundError: if ``run_dir`` is not a run folder.
        ConfigError: for an unknown controller, or a checkpoint that cannot be read.
    """
    checks.one_of("controller", controller, CONTROLLERS)
    config, problem, learner = load_run(check_run_folder(run_dir), overrides)
    return config, problem, law_of(problem, controller, learner.theta), learner


def LoadLearnedLaw(run_dir: str | Path, controller: str = "learned") -> LearnedLaw:
    """The linearizing law of a run folder as one Drake System (ports ``x``, ``v`` -> ``u``).

    The run's config builds the plant family, the nominal model and the correction's family
    (with the run's seed, so its basis is the run's); theta is read from the run's
    checkpoint without executing anything in it (torch ``weights_only``), as
    ``python -m fbl_drake evaluate`` does. Place the law in a diagram of your own, with a
    ``ZeroOrderHold`` of the run's ``dt`` in front of the plant and any outer loop making
    v (``examples/deploy_learned_law.py``), or evaluate it alone with
    :meth:`LearnedLaw.CalcInput`.

    Args:
        run_dir: a run folder written by ``python -m fbl_drake train`` or ``fit``.
        controller: ``learned`` (the nominal law plus the run's correction), ``nominal``
            (the nominal model's law alone) or ``ideal`` (the true model's law alone).

    Raises:
        FileNotFoundError: if ``run_dir`` is not a run folder (no ``config.yaml`` or no
            ``checkpoint.pt``).
        ConfigError: for an unknown ``controller``, or a checkpoint that is corrupt or not
            of the run's learner and basis.
    """
    return load_deployment(run_dir, controller)[2]
