"""Benchmark of the 7-DOF arm: PPO with the paper's budget and least squares with
as many transitions, the square-wave tracking of the paper's Fig. 2b. Prints one
``name: value`` per line (``inf`` for a diverged tracking run).

    python bench/arm.py                 # the paper's budget (PPO 100 x 1,250 one-step rollouts)
    python bench/arm.py --workers 2     # the same on two worker processes (same numbers)
    python bench/arm.py --quick         # a tiny budget, to check the script runs
    python bench/arm.py --learners ppo  # one learner; --reuse then reads a finished run

The two learners can run as two processes (``--learners ppo`` and ``--learners
least-squares``), and a last ``--reuse`` call prints every figure from their run folders
(their tracking runs are simulated again from the checkpoints: they are deterministic).

Each learner trains through the main job (``fbl_drake train arm``) into a run folder under
``--output`` (default ``bench_output/arm``), whose ``figures/`` hold its own plots; the
bench adds ``fig2b_tracking_error.png`` (the total l2 error over time and per period of
ideal, nominal, PPO, least squares and the desired linear system on one plot) and
``fig2b_joints.png`` (per-joint angle traces). ``tracking_l2_linear`` is the desired linear
system's own error (the reference chain under the same LQR law): the floor of every
controller's ``tracking_l2``.

``wall_s`` is PPO's training time (collection plus updates over all epochs), without the
held-out evaluations and tracking runs of the main job (``run_wall_s``); ``simulation_s``
and ``update_s`` split it (``ls_`` the same for least squares).

``cpu_ms_per_transition`` is the CPU time (``time.process_time`` of this process, one
serial worker) per one-step transition of the first learner's training diagram at its
initial correction, the median of three passes over ``--transitions`` one-step rollouts
from X and V. ``--compare-forms`` measures the continuous plant (``arm.time_step=0``) in
the same passes, interleaved (``cpu_ms_per_transition_continuous``), and how far the two
forms' one-step transitions are apart on those states: ``forms_max_abs_dq`` and
``forms_max_abs_dv`` (the largest |x_1 - x_1'| of positions and of rates under the nominal
and ideal laws) and ``forms_nominal_loss_rel`` and ``forms_ideal_loss_rel`` (the relative
difference of their mean one-step losses).

    python bench/arm.py --quick --compare-forms   # both forms' cost and deviation
"""

# ruff: noqa: E402
import os

# One BLAS thread unless set: numpy's OpenBLAS threads in the training process spin on the
# cores the rollout workers need (the quadrotor's PPO: 0.307 s per epoch on two workers
# with one thread, 0.373 s with OpenBLAS's default; docs/quadrotor.md).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import math
import statistics
import time
from pathlib import Path

import numpy as np
from reference_loop import ReferenceLoop

from fbl_drake.experiments.config import EvaluationConfig, load_config, process_worker_overrides
from fbl_drake.experiments.evaluation import Evaluator, heldout_requests, track_all
from fbl_drake.experiments.figures import plot_tracking, plot_tracking_error
from fbl_drake.experiments.train_job import build_problem, format_figures, load_run, run_training
from fbl_drake.plants import ArmFactory

QUICK_COMMON = ["basis.num_state_samples=200", "evaluation.num_samples=40", "tracking.duration=1.0"]
#: Each learner's tiny budget (PPO on the arm's MLP, least squares on its polynomials).
QUICK = {
    "ppo": [
        "learner.epochs=2",
        "learner.rollouts_per_epoch=20",
        "learner.minibatch_size=20",
        "learner.optimisation_epochs=2",
        *QUICK_COMMON,
    ],
    "least-squares": [
        "learner.rounds=2",
        "learner.rollouts_per_round=40",
        "basis.degree=1",
        *QUICK_COMMON,
    ],
}


def emit(name: str, value: float | int) -> None:
    print(format_figures({name: value}), flush=True)


def train(
    learner: str, overrides: list[str], output: Path, reuse: bool
) -> tuple[dict[str, float], dict, float]:
    """One run of the main job (or, with ``reuse``, the finished one in its folder);
    returns its figures, its tracking results and its training time (s)."""
    run_dir = output / learner
    if reuse and (run_dir / "evaluation.json").is_file():
        config, problem, trained = load_run(run_dir)
        figures = json.loads((run_dir / "evaluation.json").read_text(encoding="utf-8"))
        figures = {k: math.inf if v is None else v for k, v in figures.items()}
        tracking = track_all(problem, trained.theta, config.tracking)
    else:
        config = load_config(overrides=["system=arm", f"learner={learner}", *overrides])
        if (run_dir / "checkpoint.pt").exists():
            (run_dir / "checkpoint.pt").unlink()  # a bench run starts afresh
        result = run_training(config, run_dir, progress=False, render=False, log=lambda _: None)
        figures, tracking = result.summary(), result.tracking
    lines = (run_dir / "metrics.jsonl").read_text(encoding="utf-8").splitlines()
    rows = [json.loads(line) for line in lines if line.strip()]
    simulation = sum(r["time_simulation_s"] for r in rows)
    update = sum(r["time_update_s"] for r in rows)
    figures = {**figures, "simulation_s": simulation, "update_s": update}
    return figures, tracking, simulation + update


def transition_costs(
    learner: str, overrides: list[str], num: int, compare: bool
) -> dict[str, float]:
    """CPU ms per one-step transition of the configured form (and, with ``compare``, of
    the continuous one, timed interleaved), and the two forms' deviations."""
    forms = {"": []} if not compare else {"": [], "_continuous": ["arm.time_step=0"]}
    problems = {
        name: build_problem(
            load_config(overrides=["system=arm", f"learner={learner}", *overrides, *extra])
        )
        for name, extra in forms.items()
    }
    requests = heldout_requests(problems[""], EvaluationConfig(num_samples=num, seed=11))
    workers = {name: problem.make_worker("learned") for name, problem in problems.items()}
    times = {name: [] for name in forms}
    for _ in range(3):  # interleaved: the machine's load moves
        for name, worker in workers.items():
            start = time.process_time()
            worker.collect(None, requests)
            times[name].append((time.process_time() - start) / num * 1e3)
    figures = {f"cpu_ms_per_transition{name}": statistics.median(times[name]) for name in forms}
    if compare:
        figures.update(form_deviations(problems[""], problems["_continuous"], requests))
    return figures


def form_deviations(discrete, continuous, requests) -> dict[str, float]:
    """max |x_1 - x_1'| (positions, rates) and the relative mean-loss differences of the
    two problems' plants under the nominal and ideal laws."""
    figures, dq, dv = {}, 0.0, 0.0
    for controller in ("nominal", "ideal"):
        a = discrete.make_worker(controller).collect(None, requests)
        b = continuous.make_worker(controller).collect(None, requests)
        delta = np.abs(a.x[:, 1] - b.x[:, 1])
        dq, dv = max(dq, float(delta[:, :7].max())), max(dv, float(delta[:, 7:].max()))
        loss_a, loss_b = float(a.loss.mean()), float(b.loss.mean())
        figures[f"forms_{controller}_loss_rel"] = (loss_a - loss_b) / loss_b
    return {"forms_max_abs_dq": dq, "forms_max_abs_dv": dv, **figures}


def ideal_without_lag(overrides: list[str]) -> float:
    """The ideal controller's held-out loss on the arm without its actuator lag (the hold's
    floor), on the same held-out set."""
    config = load_config(overrides=["system=arm", *overrides])
    effects = [e for e in config.arm.effects if e != "actuator_lag"]
    config = load_config(overrides=["system=arm", *overrides, f"arm.effects={effects}"])
    return Evaluator(build_problem(config), config.evaluation).mean_loss("ideal")


def parse_arguments() -> argparse.Namespace:
    """The command line; ``learners`` becomes the list of learners named."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tiny budget (smoke test)")
    parser.add_argument("--workers", type=int, default=1, help="rollout worker processes")
    parser.add_argument(
        "--learners",
        default="ppo,least-squares",
        help="comma-separated: ppo, least-squares (default both)",
    )
    parser.add_argument(
        "--reuse", action="store_true", help="read finished runs in --output instead of training"
    )
    parser.add_argument("--output", type=Path, default=Path("bench_output/arm"))
    parser.add_argument(
        "--transitions", type=int, default=200, help="one-step rollouts timed per pass"
    )
    parser.add_argument(
        "--compare-forms",
        action="store_true",
        help="also time the continuous plant (arm.time_step=0) and measure the deviation",
    )
    parser.add_argument("-o", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    args.learners = [name.strip() for name in args.learners.split(",") if name.strip()]
    unknown = set(args.learners) - {"ppo", "least-squares"}
    if unknown:
        parser.error(f"--learners {sorted(unknown)} unknown; expected ppo, least-squares")
    return args


def emit_costs(prefix: str, figures: dict[str, float], training: float) -> None:
    """A run's training time, its split into simulation and update, and its transitions
    (``prefix``: ``ls_`` for least squares)."""
    emit(f"{prefix}wall_s", training)
    emit(f"{prefix}simulation_s", figures["simulation_s"])
    emit(f"{prefix}update_s", figures["update_s"])
    emit(f"{prefix}transitions", figures["transitions"])


def ppo_phase(overrides: list[str], output: Path, reuse: bool, results: dict) -> None:
    """PPO's run: its costs, losses, tracking and effort figures; its tracking results
    into ``results``."""
    figures, tracking, training = train("ppo", overrides, output, reuse)
    emit_costs("", figures, training)
    emit("transitions_per_s", figures["transitions"] / training if training > 0 else 0.0)
    emit("diverged_rollouts", figures["diverged_rollouts"])
    emit("nominal_loss", figures["nominal_loss"])
    emit("ideal_loss", figures["ideal_loss"])
    emit("ideal_normalised_loss", figures["ideal_loss"] / figures["nominal_loss"])
    emit(
        "ideal_normalised_loss_without_lag",
        ideal_without_lag(overrides) / figures["nominal_loss"],
    )
    emit("normalised_loss", figures["normalised_loss"])
    emit("gap_closed", figures["gap_closed"])
    for name in ("ideal", "nominal", "learned"):
        emit(f"tracking_l2_{name}", tracking[name].total_l2_error())
    emit("effort_limit_share", figures["effort_limit_share_training"])
    limits = ArmFactory().effort_limits
    for name in ("ideal", "nominal", "learned"):
        emit(f"effort_limit_share_tracking_{name}", tracking[name].share_at_limits(limits))
    results.update(
        ideal=tracking["ideal"],
        nominal=tracking["nominal"],
        ppo=tracking["learned"],
        linear=tracking["linear"],
    )


def least_squares_phase(overrides: list[str], output: Path, reuse: bool, results: dict) -> None:
    """Least squares' run (``ls_*``); its tracking results into ``results`` beside PPO's."""
    figures, tracking, training = train("least-squares", overrides, output, reuse)
    emit_costs("ls_", figures, training)
    emit("ls_normalised_loss", figures["normalised_loss"])
    emit("ls_gap_closed", figures["gap_closed"])
    emit("tracking_l2_ls", tracking["learned"].total_l2_error())
    emit("ls_effort_limit_share", figures["effort_limit_share_training"])
    limits = ArmFactory().effort_limits
    emit("effort_limit_share_tracking_ls", tracking["learned"].share_at_limits(limits))
    results.setdefault("ideal", tracking["ideal"])
    results.setdefault("nominal", tracking["nominal"])
    results["least squares"] = tracking["learned"]
    results.setdefault("linear", tracking["linear"])


def tracking_figures(results: dict, overrides: list[str], learner: str, output: Path) -> None:
    """``tracking_l2_linear`` and Fig. 2b's two plots of every controller's tracking."""
    # The desired linear system: the floor the reference model and LQR put under every
    # controller (no law can make the arm track better than the system it linearizes to).
    results["linear"] = results.pop("linear")  # drawn last, dotted
    emit("tracking_l2_linear", results["linear"].total_l2_error())
    config = load_config(overrides=["system=arm", f"learner={learner}", *overrides])
    labels = ArmFactory.output_labels
    period = config.tracking.reference.period
    title = f"arm, square wave (period {period:g} s)"
    error_path = plot_tracking_error(
        results,
        output / "fig2b_tracking_error.png",
        title=title,
        period=period,
    )
    joints_path = plot_tracking(
        results, output / "fig2b_joints.png", title=title, output_labels=labels
    )
    print(f"figure: {error_path}\nfigure: {joints_path}")


def main() -> None:
    args = parse_arguments()
    reference_loop = ReferenceLoop(emit=emit).start()
    common = list(args.overrides) + process_worker_overrides(args.workers)
    overrides = {name: (QUICK[name] if args.quick else []) + common for name in QUICK}
    args.output.mkdir(parents=True, exist_ok=True)
    learners = args.learners
    costs = transition_costs(
        learners[0], overrides[learners[0]], args.transitions, args.compare_forms
    )
    for name, value in costs.items():
        emit(name, value)
    results = {}
    if "ppo" in learners:
        ppo_phase(overrides["ppo"], args.output, args.reuse, results)
    if "least-squares" in learners:
        least_squares_phase(overrides["least-squares"], args.output, args.reuse, results)
    tracking_figures(results, overrides[learners[0]], learners[0], args.output)
    reference_loop.finish()
    for name, value in costs.items():
        if name.startswith("cpu_ms"):  # the target is a multiple of the reference loop
            emit(f"{name}_per_reference_loop_s", value / reference_loop.seconds)


if __name__ == "__main__":
    main()
