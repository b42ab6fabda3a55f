"""The robot boundary's figures (``python bench/robot.py --boundary``): fuzzing, an unstable
law through ``control``, the safety filter's cost. Each phase is real processes on an LCM
URL of its own; every figure is printed as ``name: value``.

1. **Fuzzing** (``fuzz_*``): ``train arm --backend robot`` collects from the stand-in at
   rate 2 while a :class:`StatusFuzzer` publishes ``--fuzz-count`` malformed statuses
   (every kind in turn) between the real ones. ``fuzz_messages`` (sent),
   ``fuzz_heard`` (in the learner's LCM log), ``fuzz_crashes`` (1 if the learner did not
   exit 0), ``fuzz_refused`` (the learner's refusals) against ``fuzz_expected_refused``
   (every message heard that is not one of the robot's statuses, or a copy of one),
   ``fuzz_refused_<kind>``, and ``fuzz_learned_from`` (transitions whose x or x_next is no
   state the robot reported).
2. **An unstable law** (``unstable_*``): least squares from one round of 2,000
   transitions (a law that extrapolates wildly), then ``control RUN`` at real time on the
   square wave with the correction untrusted (``robot.trust_coverage=false``: the filter
   alone between the law and the arm): ``unstable_exit_code`` (0 tracked safely, 4
   stopped safely), ``unstable_limit_stops`` (the driver's, this run),
   ``unstable_filtered_commands``, ``unstable_correction_clipped``, and
   ``tracking_l2_unstable`` if it was scored; then with the default trust by coverage
   (``trusted_*``) and the nominal law (``tracking_l2_nominal_same_stand_in``).
3. **The filter's cost** (``filter_us_per_command``): the median over 2,000 states and
   commands drawn in X x V of one :meth:`SafetyFilter.Filter` call, in this process; and
   ``filter_us_per_replacement``, the same over states whose shoulder is 0.1-0.3 rad from
   its upper limit moving out at 1-2.5 rad/s, every command replaced (the QP's cost).
"""

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from fbl_drake.experiments.config import SYSTEMS
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.safe_commands import MakeSafetyFilter
from fbl_drake.robot.status_fuzzer import StatusFuzzer, learned_from_fuzz, split_log
from fbl_drake.robot.transition_log import read_transitions

ROOT = Path(__file__).resolve().parents[1]


def fuzz_phase(stand_in_type, emit, url: str, output: Path, count: int) -> None:
    """Phase 1: a learner against the stand-in with ``count`` malformed statuses."""
    run = output / "fuzz"
    transitions = max(200, count // 16)  # at rate 2: 40 per s, 800 statuses per s of fuzz
    stand_in = stand_in_type(url, 2.0, output / "fuzz_stand_in.log")
    learner = subprocess.Popen(
        [sys.executable, "-m", "fbl_drake", "train", "arm", "--learner", "least-squares",
         "--backend", "robot", "--lcm", url, "--output", str(run), "--no-progress",
         "--no-render", "-o", "learner.rounds=1", "-o", f"learner.rollouts_per_round={transitions}",
         "-o", "basis.degree=1"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    fuzzer = None
    try:
        log = run / "transitions" / "transitions.f64"
        while learner.poll() is None and not (log.exists() and log.stat().st_size > 0):
            time.sleep(0.01)
        fuzzer = StatusFuzzer(url, "IIWA_STATUS", count, np.random.default_rng(0)).start()
        while learner.poll() is None and not fuzzer.done:
            time.sleep(0.05)
        _, err = learner.communicate(timeout=600)
    finally:
        if fuzzer is not None:
            fuzzer.stop()
        learner.kill()
        stand_in.stop()
    emit("fuzz_messages", sum(fuzzer.kinds.values()))
    emit("fuzz_crashes", int(learner.returncode != 0))
    if learner.returncode != 0:
        print(err[-3000:], file=sys.stderr)
        return
    robot, fuzz, heard = split_log(run / "lcm.log", "IIWA_STATUS", fuzzer.sent)
    metrics = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    emit("fuzz_heard", heard - len(robot))
    emit("fuzz_refused", metrics["refused_messages"])
    emit("fuzz_expected_refused", heard - len(robot))
    for name in sorted(
        key for key in metrics if key.startswith("refused_") and key != "refused_messages"
    ):
        emit(f"fuzz_{name}", metrics[name])
    emit("fuzz_clock_resyncs", metrics["clock_resyncs"])
    emit("fuzz_learned_from", learned_from_fuzz(read_transitions(run / "transitions"), robot))


def unstable_phase(train_on_robot, control, emit, urls, output: Path, rate: float) -> None:
    """Phase 2: the law of one 2,000-transition round through ``control``."""
    run, rows, _, _ = train_on_robot(
        output, "unstable", urls[0], rate, ["learner.rounds=1", "learner.rollouts_per_round=2000"]
    )
    emit("unstable_transitions", sum(r["transitions"] for r in rows))
    emit("unstable_training_filtered_commands", rows[-1]["filtered_commands"])
    untrusted = ("robot.trust_coverage=false",)
    for prefix, overrides, url in (("unstable", untrusted, urls[1]), ("trusted", (), urls[2])):
        code, figures = control(run, url, "learned", output, None, False, overrides, prefix)
        emit(f"{prefix}_exit_code", code)
        for name in ("robot_limit_stops", "filtered_commands", "correction_clipped",
                     "commands", "missed_commands"):  # fmt: skip
            emit(f"{prefix}_{name.removeprefix('robot_')}", figures.get(name, float("nan")))
        emit(f"tracking_l2_{prefix}", figures.get("tracking_l2_learned", float("nan")))
    figures = control(run, urls[3], "nominal", output, None)
    emit("tracking_l2_nominal_same_stand_in", figures["tracking_l2_nominal"])


def filter_cost(emit, samples: int = 2000) -> None:
    """Phase 3: one safety-filter call's cost, the median over states and commands in
    X x V (the arm's nominal law for v ~ 3 V)."""
    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    block = MakeSafetyFilter(problem, RobotConfig())
    controller = problem.make_controller("nominal")
    rng = np.random.default_rng(0)
    states = problem.state_box.sample(rng, samples)
    commands = [controller.CalcControl(x, rng.uniform(-3, 3, 7)) for x in states]
    emit("filter_us_per_command", _median_us(block, states, commands)[0])
    emit("filter_replaced_share_x_by_3v", _median_us(block, states, commands)[1])
    high = problem.factory.position_limits[1][0]
    states[:, 0] = high - rng.uniform(0.1, 0.3, samples)
    states[:, 7] = rng.uniform(1.0, 2.5, samples)
    commands = [controller.CalcControl(x, rng.uniform(-3, 3, 7)) for x in states]
    cost, share = _median_us(block, states, commands)
    emit("filter_us_per_replacement", cost)
    emit("filter_replaced_share_near_limit", share)


def _median_us(block, states, commands) -> tuple[float, float]:
    """(the median us of one Filter call, the share of commands replaced)."""
    times, replaced = [], 0
    for x, u in zip(states, commands, strict=True):
        start = time.perf_counter()
        verdict = block.Filter(x, u)
        times.append(time.perf_counter() - start)
        replaced += verdict.intervened
    return 1e6 * statistics.median(times), replaced / len(times)
