"""Every (system, learner) default of ``python -m fbl_drake train SYSTEM --learner L`` learns:
over a short budget its held-out loss falls below the nominal controller's, no run is
stopped as diverging, and its rollouts do not diverge (REINFORCE's settings tuned on the
paper's RBFs diverged from the second epoch on the double pendulum's default basis;
docs/defaults.md).

The budgets are the defaults' own settings with fewer epochs (rounds for least squares);
the seeds are fixed, so each figure repeats exactly. The double pendulum's pairs run in the
default suite; the others take minutes and run in the slow job.
"""

import pytest

from fbl_drake.experiments.config import EvaluationConfig, load_config, with_epochs
from fbl_drake.experiments.evaluation import Evaluator
from fbl_drake.experiments.train_job import build_problem, make_learner, run_training

#: (system, learner) -> (epochs, other overrides of the short budget, normalised loss bound)
SHORT = {
    ("double-pendulum", "reinforce"): (15, [], 1.0),
    ("double-pendulum", "natural-gradient"): (15, [], 0.8),
    ("double-pendulum", "ppo"): (15, [], 0.8),
    ("double-pendulum", "least-squares"): (2, ["learner.rollouts_per_round=200"], 0.01),
}
SLOW = {
    ("quadrotor", "reinforce"): (30, [], 0.9),
    ("quadrotor", "least-squares"): (2, [], 0.1),
    ("quadrotor", "ppo"): (60, [], 1.0),
    ("arm", "ppo"): (4, [], 1.0),
    ("arm", "least-squares"): (2, ["learner.rollouts_per_round=1500"], 0.5),
    ("arm", "reinforce"): (4, [], 0.98),
    ("arm", "natural-gradient"): (4, [], 0.98),
}


def short_run(system: str, learner: str, epochs: int, overrides: list[str]) -> tuple:
    config = load_config(overrides=[f"system={system}", f"learner={learner}", *overrides])
    config = with_epochs(config, epochs)
    problem = build_problem(config)
    trained = make_learner(config, problem)
    history = trained.learn()  # raises LearningDiverged if the stop fires
    evaluator = Evaluator(problem, EvaluationConfig(num_samples=300))
    return history, evaluator.evaluate(trained.theta).normalised


def check(system, learner, epochs, overrides, bound):
    history, normalised = short_run(system, learner, epochs, overrides)
    assert len(history) == epochs
    diverged = sum(int(row["diverged"]) for row in history)
    rollouts = sum(int(row["rollouts"]) for row in history)
    assert diverged <= 0.01 * rollouts, f"{diverged} of {rollouts} rollouts diverged"
    assert normalised < bound, (
        f"{system} {learner}: held-out loss {normalised:.3g} x the nominal's after {epochs} "
        f"epochs (bound {bound})"
    )


@pytest.mark.parametrize(("system", "learner"), list(SHORT))
def test_the_default_command_learns_over_a_short_budget(system, learner):
    check(system, learner, *SHORT[(system, learner)])


@pytest.mark.slow
@pytest.mark.parametrize(("system", "learner"), list(SLOW))
def test_the_default_command_learns_over_a_short_budget_slow(system, learner):
    check(system, learner, *SLOW[(system, learner)])


#: A tiny run of the main job on the quadrotor.
TINY = [
    "learner.epochs=1",
    "learner.rollouts_per_epoch=4",
    "basis.degree=1",
    "evaluation.num_samples=20",
    "tracking.duration=0.2",
]


def test_a_pair_not_found_to_learn_says_so_when_it_starts(tmp_path):
    lines = []
    for learner in ("natural-gradient", "reinforce"):
        config = load_config(overrides=["system=quadrotor", f"learner={learner}", *TINY])
        run_training(config, tmp_path / learner, progress=False, render=False, log=lines.append)
    notes = [line for line in lines if line.startswith("note:")]
    assert len(notes) == 1, lines  # the natural gradient's; reinforce learns there
    assert notes[0].startswith("note: the natural gradient was not found to learn on the quad")
