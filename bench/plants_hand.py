"""Part of ``bench/plants.py``: the arm's hand on a circle (``arm-hand``, docs/task_space.md).

``measure(quick)`` trains least squares on ``arm-hand`` with its defaults (3 rounds of
5,000 one-step rollouts of the true arm, every unmodelled effect on, polynomials of degree
2), tracks the 0.15 m circle for 10 s with the ideal, nominal and learned laws, and checks
the task-space linearization against the plant's own derivatives:

- ``arm_hand_rms_learned``, ``arm_hand_rms_nominal``, ``arm_hand_rms_ideal``: the hand's
  tracking RMS (m);
- ``arm_hand_derivative_check_error``: the largest error of b, A, b + A u and y' against
  central differences of the continuous MultibodyPlant's own motion
  (:func:`~fbl_drake.linearization.task_space_linearization.check_task_space_derivatives`,
  the true rigid body with its friction, 8 states of X, 4 inputs each);
- ``arm_hand_train_wall_s``: the training's wall time (s).

``quick``: 1 round of 4,000 rollouts, a 5 s tracking run (under a minute). Seeded: the
same numbers on every run.

    python bench/plants_hand.py [--quick]
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time

import numpy as np

from fbl_drake.experiments.config import apply_overrides, defaults_for
from fbl_drake.experiments.evaluation import track_all
from fbl_drake.experiments.train_job import build_problem, make_learner
from fbl_drake.linearization.task_space_linearization import check_task_space_derivatives
from fbl_drake.plants.arm_hand import MakeHandLinearization
from fbl_drake.plants.arm_plant import ArmFrictionForces, MakeArmModel

#: The quick budget's overrides of the family's defaults.
QUICK = ("learner.rounds=1", "learner.rollouts_per_round=4000", "tracking.duration=5.0")


def derivative_check_error(factory, num_states: int = 8, seed: int = 0) -> float:
    """The largest error of the true rigid body's task-space terms against its plant."""
    params = factory.true_params().rigid_body()
    rng = np.random.default_rng(seed)
    states = factory.default_state_box().sample(rng, num_states)
    limits = np.asarray(factory.effort_limits)
    inputs = rng.uniform(-0.75 * limits, 0.75 * limits, size=(4, len(limits)))
    errors = check_task_space_derivatives(
        MakeHandLinearization(params),
        MakeArmModel(params),
        states,
        inputs,
        generalized_forces=ArmFrictionForces(params),
    )
    return errors["max"]


def measure(quick: bool = False) -> dict[str, float]:
    """The arm-hand figures (see the module docstring), seeded."""
    config = defaults_for("arm-hand")
    if quick:
        config = apply_overrides(config, QUICK)
    problem = build_problem(config)
    figures = {"arm_hand_derivative_check_error": derivative_check_error(problem.factory)}
    start = time.perf_counter()
    learner = make_learner(config, problem)
    learner.learn()
    figures["arm_hand_train_wall_s"] = time.perf_counter() - start
    results = track_all(problem, learner.theta, config.tracking, ("ideal", "nominal", "learned"))
    for name in ("learned", "nominal", "ideal"):
        figures[f"arm_hand_rms_{name}"] = float(results[name].rms_error)
    return figures


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a small budget (under a minute)")
    args = parser.parse_args(argv)
    for name, value in measure(args.quick).items():
        print(f"{name}: {value:.6g}")


if __name__ == "__main__":
    main()
