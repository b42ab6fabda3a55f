"""How fast the learner answers the robot: the status-to-command path's cost, in this
process and over LCM against the stand-in robot. Prints one ``name: value`` per line.

    python bench/robot_latency.py                 # rates 3 5 8 10 12 15 20, full-budget rounds
    python bench/robot_latency.py --rates 10 12   # those rates alone
    python bench/robot_latency.py --quick         # one short round, to check the script runs

1. **The pieces** (in this process, one BLAS thread): the median cost of one command's
   pieces over ``--samples`` states of X at ``VELOCITY_SHARE`` of its rates (a tenth of
   them 15 % further out) and virtual inputs of V, with a seeded theta and the coverage of seeded transitions:
   ``law_us`` (the nominal law: the model evaluated once at x,
   ``SafetyFilter.CalcDecoupling``, and u_m = beta + alpha v), ``trust_us`` (the
   trusted correction, ``TrustedLinearCorrection.trusted``), ``safety_us``
   (``SafeCommands.bounded`` and ``command``, the safety filter, given that evaluation)
   and ``command_us`` (the three in a row, as ``RobotRolloutWorker`` answers a status);
   ``reference_law_trust_us``, the learned law with its correction and
   ``TrustedCorrection.blend`` (the reference of the first two);
   ``filtered_share``, the share of those commands the filter replaced.
2. **Over LCM** (real processes, each run on an LCM URL of its own): for each rate R of
   ``--rates`` in turn, the stand-in at real-time rate R (``python -m fbl_drake robot
   arm``) and ``train arm --learner least-squares --backend robot`` collecting one round
   of ``--transitions`` (default 13,889: a round of a third of the paper's budget), the
   law learned while the arm moves: ``missed_share_<R>`` (commands that went out after
   the next status had arrived, over all commands), ``latency_median_ms_<R>`` and
   ``latency_p99_ms_<R>`` (the link's, from a status's arrival to its command's
   publication), ``collection_s_<R>``. Rates stop at the first whose missed share is
   over ``MISSED_SHARE``. Then ``learner_latency_median_ms`` (at the first rate) and
   ``stand_in_max_rate``: the highest rate tried before that whose missed share was
   at most ``MISSED_SHARE`` (0 if none).
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from reference_loop import ReferenceLoop
from robot import ROOT, emit, train_on_robot, url_for

from fbl_drake.diagrams.learned_law import LearnedLaw
from fbl_drake.experiments.config import SYSTEMS
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.learning.online_least_squares import coverage_of
from fbl_drake.learning.trusted_linear_correction import TrustedLinearCorrection
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.safe_commands import SafeCommands

#: The largest share of missed commands a rate may have to count as kept up with.
MISSED_SHARE = 1e-3
#: The in-process states' rates, as a share of X's (a collection's joints move at about
#: a fifth of X's rates).
VELOCITY_SHARE = 0.3
#: A round of a third of the paper's budget (41,667 transitions in 3 rounds).
ROUND = 13_889


def piece_costs(samples: int, gram_rows: int) -> None:
    """Phase 1: each piece's median us per command, in this process."""
    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    parameterization, rng = problem.parameterization, np.random.default_rng(0)
    box = (np.asarray(problem.state_box.low), np.asarray(problem.state_box.high))

    def draw(count: int) -> tuple[np.ndarray, np.ndarray]:
        """States of X at the rates a collection moves at, virtual inputs of V."""
        x = problem.state_box.sample(rng, count)
        x[:, problem.num_inputs :] *= VELOCITY_SHARE
        direction = rng.standard_normal((count, problem.num_outputs))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        radius = problem.virtual_input_radius * rng.uniform(0, 1, (count, 1)) ** (
            1 / problem.num_outputs
        )
        return x, radius * direction

    x_gram, v_gram = draw(gram_rows)
    design = parameterization.design(x_gram, v_gram)
    coverage = coverage_of(parameterization, design.T @ design, gram_rows, rng)
    theta = 0.01 * rng.standard_normal(parameterization.num_parameters)
    law = LearnedLaw(problem.make_controller("nominal"), parameterization)
    context = law.CreateDefaultContext()
    law.SetTheta(context, theta)
    trust = TrustedLinearCorrection(parameterization, theta, coverage, box=box)
    safety = SafeCommands(problem, RobotConfig())
    states, virtual = draw(samples)
    states[::10] = box[0] + (states[::10] - box[0]) * 1.15  # a tenth beyond X
    noise = 0.1 * rng.standard_normal((samples, problem.num_inputs)) * problem.input_scale
    times = {name: [] for name in ("law", "trust", "safety", "command", "reference_law_trust")}
    dt = problem.reference.dt
    for k, (x, v, w) in enumerate(zip(states, virtual, noise, strict=True)):
        start = time.perf_counter()
        beta, alpha = decoupling = safety.filter.CalcDecoupling(x)
        u_m = beta + alpha @ v
        law_done = time.perf_counter()
        correction, _ = trust.trusted(x, v)
        trust_done = time.perf_counter()
        u_hat, correction = safety.bounded(u_m + correction, correction)
        safety.command(k * dt, x, u_hat + w, correction, decoupling)
        end = time.perf_counter()
        u_hat = law.CalcInput(context, x, v)
        trust.blend(x, v, u_hat, law.CalcCorrection(context))
        for name, seconds in (("law", law_done - start), ("trust", trust_done - law_done),
                              ("safety", end - trust_done), ("command", end - start),
                              ("reference_law_trust", time.perf_counter() - end)):  # fmt: skip
            times[name].append(seconds)
    for name, seconds in times.items():
        emit(f"{name}_us", 1e6 * statistics.median(seconds))
    emit("filtered_share", safety.filtered_commands / samples)


def round_at(args, rate: float, index: int) -> dict[str, float]:
    """One round against the stand-in at ``rate``; its link's figures."""
    overrides = ["learner.rounds=1", f"learner.rollouts_per_round={args.transitions}"]
    if args.quick:
        overrides += ["basis.degree=1", "robot.update_every=100", "robot.update_holdout=20"]
    name = f"rate_{rate:g}".replace(".", "_")
    _, rows, _, _ = train_on_robot(args.output, name, url_for(30 + index), rate, overrides)
    last = rows[-1]
    commands = last["commands"]
    figures = {
        "missed_share": last["missed_commands"] / commands if commands else float("nan"),
        "latency_median_ms": last["latency_median_ms"],
        "latency_p99_ms": last["latency_p99_ms"],
        "collection_s": sum(r["time_simulation_s"] for r in rows),
    }
    for figure, value in figures.items():
        emit(f"{figure}_{rate:g}", value)
    return figures


def parse_arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", "--smoke", action="store_true", help="one short round")
    parser.add_argument("--rates", type=float, nargs="+", default=[3, 5, 8, 10, 12, 15, 20])
    parser.add_argument("--transitions", type=int, default=ROUND, help="a round's transitions")
    parser.add_argument("--samples", type=int, default=2000, help="commands timed in process")
    parser.add_argument("--output", type=Path, default=ROOT / "bench_output" / "robot_latency")
    args = parser.parse_args()
    if args.quick:
        args.rates, args.transitions, args.samples = [5.0], 200, 200
    return args


def main() -> None:
    args = parse_arguments()
    args.output.mkdir(parents=True, exist_ok=True)
    reference = ReferenceLoop(emit=emit).start()
    piece_costs(args.samples, 400 if args.quick else 3000)
    first, fastest = None, 0.0
    for index, rate in enumerate(args.rates):
        figures = round_at(args, rate, index)
        first = first or figures
        if not figures["missed_share"] <= MISSED_SHARE:
            break
        fastest = rate
    emit("learner_latency_median_ms", first["latency_median_ms"])
    emit("stand_in_max_rate", fastest)
    reference.finish()


if __name__ == "__main__":
    main()
