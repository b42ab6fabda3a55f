"""Benchmark of any Drake plant as a plant family: Drake's own ``PendulumPlant`` and
``AcrobotPlant`` with their parameters in the Context, the cart-pole (a MultibodyPlant,
y = cart position, the pole its zero dynamics) and the 7-joint arm's hand on a circle
(task-space outputs derived numerically). Prints one ``name: value`` per line, each part
as it finishes.

    python bench/plants.py            # every target's figures (under 15 minutes here)
    python bench/plants.py --smoke    # the reduced budgets of the test suite
    python bench/plants.py --only hand --only cartpole   # some parts

Targets: ``pendulum_rms_learned`` <= 1.5 x ``pendulum_rms_ideal`` with
``pendulum_user_lines`` < 40; ``acrobot_rms_learned`` <= 2 x ``acrobot_rms_ideal`` and
``cartpole_rms_learned`` <= 2 x ``cartpole_rms_ideal`` with the internal states bounded
(``*_internal_range``, beside ``*_rms_nominal``); ``arm_hand_rms_learned`` <= 0.5 x
``arm_hand_rms_nominal`` and ``arm_hand_derivative_check_error`` <= 1e-6. The parts are
``bench/plants_drake.py``, ``bench/plants_cartpole.py`` and ``bench/plants_hand.py``, each a
``measure(quick)`` that this script calls.
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import importlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from fbl_drake.experiments.train_job import format_figures

#: Each part: its module under bench/.
PARTS = {"drake": "plants_drake", "cartpole": "plants_cartpole", "hand": "plants_hand"}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--smoke", action="store_true", help="the test suite's reduced budgets (a minute or two)"
    )
    parser.add_argument(
        "--only", action="append", choices=sorted(PARTS), help="run only this part (repeatable)"
    )
    args = parser.parse_args()
    start = time.perf_counter()
    for part in args.only or list(PARTS):
        began = time.perf_counter()
        figures = importlib.import_module(PARTS[part]).measure(quick=args.smoke)
        figures[f"{part}_wall_s"] = time.perf_counter() - began
        print(format_figures(figures), flush=True)
    print(format_figures({"plants_wall_s": time.perf_counter() - start}), flush=True)


if __name__ == "__main__":
    main()
