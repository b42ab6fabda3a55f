"""Benchmark of the cart-pole (docs/underactuated.md): least squares on the
family's defaults (``python -m fbl_drake train cart-pole``), then tracking by the ideal,
nominal and learned laws with the pole's range; and the violent reference that drives the
pole over, where the learned run stops. Seeded: the same numbers on every run.

    python bench/plants_cartpole.py          # the defaults' budget (about 30 s here)
    python bench/plants_cartpole.py --quick  # a small budget (about 10 s)

``measure`` is what ``bench/plants.py`` calls.
"""

import argparse
import math
import time

import numpy as np

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.evaluation import Evaluator, track, track_all
from fbl_drake.experiments.train_job import build_problem, format_figures, make_learner

#: The quick budget: one round of 200 rollouts, 200 held-out samples, 5 s of tracking.
QUICK = [
    "learner.rounds=1",
    "learner.rollouts_per_round=200",
    "evaluation.num_samples=200",
    "tracking.duration=5.0",
]
#: A reference near the pole's own frequency (4.4 rad/s): the pole passes the horizontal.
VIOLENT = ["tracking.reference.frequency=4.0"]


def measure(quick: bool = False, seed: int = 0) -> dict[str, float]:
    """Train least squares on the cart-pole's defaults (``quick``: a small budget), and
    measure its held-out loss, the tracking RMS of each law, the pole's range in the
    learned run and when the learned run of the violent reference stops.

    Returns:
        ``cartpole_rms_learned``, ``cartpole_rms_ideal``, ``cartpole_rms_nominal``,
        ``cartpole_rms_linear`` (the desired linear system's), ``cartpole_internal_range``
        (max |pole angle| of the learned run, rad), ``cartpole_internal_rate_range`` (max
        |pole rate|, rad/s), ``cartpole_stopped_learned`` (1 if that run stopped),
        ``cartpole_normalised_loss`` (held-out, learned / nominal),
        ``cartpole_violent_stop_time`` (s; inf if it did not stop), ``cartpole_wall_s``.
    """
    start = time.perf_counter()
    config = load_config(overrides=["system=cart-pole", f"seed={seed}", *(QUICK if quick else [])])
    problem = build_problem(config)
    learner = make_learner(config, problem)
    learner.learn()
    losses = Evaluator(problem, config.evaluation, learned_worker=learner.worker).evaluate(
        learner.theta
    )
    results = track_all(problem, learner.theta, config.tracking)
    learned = results["learned"]
    violent = load_config(overrides=["system=cart-pole", *VIOLENT]).tracking
    stopped = track(problem, "learned", learner.theta, violent).stop
    return {
        "cartpole_rms_learned": results["learned"].rms_error,
        "cartpole_rms_ideal": results["ideal"].rms_error,
        "cartpole_rms_nominal": results["nominal"].rms_error,
        "cartpole_rms_linear": results["linear"].rms_error,
        "cartpole_internal_range": float(np.max(np.abs(learned.internal_ranges["pole_q"]))),
        "cartpole_internal_rate_range": float(np.max(np.abs(learned.internal_ranges["pole_w"]))),
        "cartpole_stopped_learned": float(learned.stopped),
        "cartpole_normalised_loss": losses.normalised,
        "cartpole_violent_stop_time": math.inf if stopped is None else stopped.time,
        "cartpole_wall_s": time.perf_counter() - start,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a small budget")
    parser.add_argument("--seed", type=int, default=0, help="the training seed")
    args = parser.parse_args()
    print(format_figures(measure(quick=args.quick, seed=args.seed)))


if __name__ == "__main__":
    main()
