"""Benchmark of the robot path (docs/robot.md): the paper's Fig. 2b protocol over LCM against
the stand-in robot, beside the in-process simulated arm on the same settings. Prints one
``name: value`` per line.

    python bench/robot.py --rate 3         # a third of the paper's budget on the robot
    python bench/robot.py --budget 125001  # the paper's whole budget on the robot
    python bench/robot.py --quick          # tiny budgets, to check the script runs
    python bench/robot.py --rate 3 --full-only --set robot.motion=min-jerk  # an ablation
    python bench/robot.py --rate 3 --small-only  # the short run and its two laws' control

Five phases, each real processes (``python -m fbl_drake robot arm`` and the
command line of a user) on an LCM URL of its own:

1. **Real time.** The stand-in at real-time rate 1; ``train arm --backend robot`` collects
   ``--realtime-transitions`` one-step transitions (default 1,200: one minute). Its link's
   figures: ``transitions_per_s`` and ``realtime_factor`` (robot seconds per wall second
   of collection), the status-to-command latency of the learner (``latency_median_ms``,
   ``latency_p99_ms``: wall time from a status's arrival to its command's publication),
   ``missed_commands`` (commands that went out after the next status had arrived),
   ``refused_messages`` (statuses the learner refused plus commands the stand-in
   refused) and the stand-in's ``late_commands`` (commands that arrived after the timing
   effect's delay had passed).
2. **Several robots, one learner** (``--fleet-only`` alone): one round of
   ``--fleet-transitions`` (3,000) with least squares learning while the arms move, on one
   stand-in and then on two (``--lcm`` twice), each at ``--fleet-rate`` (1: real time):
   ``one_robot_collection_s``, ``two_robots_collection_s`` and their ratio
   ``two_robots_speedup``; each run's missed commands, latency, fallback steps and
   updates taken.
3. **A short run** (``small_*``): one round of ``--small`` (2,000) transitions at
   ``--rate``, then ``control RUN`` of the learned and the nominal law on the square wave:
   ``small_tracking_l2_robot`` against ``small_tracking_l2_nominal``.
4. **The budget** (``full_*``): least squares on 3 rounds of ``--budget`` / 3 (default a
   third of the paper's 125,001) against the stand-in at ``--rate``, learning while the
   arm moves (``robot.update_every``) along the designed motion (``robot.motion``), then
   ``control RUN`` at real time for the learned, nominal and ideal laws on the square
   wave: ``tracking_l2_robot``, ``tracking_l2_nominal``, ``tracking_l2_ideal`` (the total
   l2 error, as in-process tracking scores it) and their ratios; the visited Gram
   matrix's ``visited_rank_deficit`` and ``visited_condition``, and the latter on the rows
   inside X and inside X x V (``visited_condition_in_x``, ``visited_condition_in_x_v``,
   with their shares ``visited_share_in_x``, ``visited_share_in_x_v``); ``fallback_share``
   (commands from the fallback or replaced by the filter, over all commands);
   ``authority_floored`` (commands whose correction's gain in v ``robot.authority_floor``
   raised);
   ``safety_stops``; the updates taken while the arm moved.
5. **In process** (``sim_*``): the same config trained in this process's simulator
   (``workers.backend=process``, two workers) on the paper's budget (3 rounds of 41,667)
   and tracked in simulation: ``sim_tracking_l2_learned``, ``sim_tracking_l2_nominal``,
   ``sim_tracking_l2_ideal``, ``sim_visited_condition``; ``robot_over_sim`` =
   ``tracking_l2_robot`` / ``sim_tracking_l2_learned``. Its first transitions (as many as
   the robot's) are replayed through the same online update as the robot's
   (``online_least_squares.replay``), and ``online.png`` draws both runs' coverage and
   held-out loss against the transitions learned from.

The stand-in runs the arm with every effect, ``timing`` included (a 2 +- 1 ms delay from
the status a command answers), which the in-process arm does not simulate.
"""

# ruff: noqa: E402
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from reference_loop import ReferenceLoop

from fbl_drake.experiments.config import SYSTEMS, apply_overrides, dump_config
from fbl_drake.experiments.train_job import format_figures, run_training
from fbl_drake.learning.least_squares import LeastSquaresConfig

ROOT = Path(__file__).resolve().parents[1]
PAPER_ROUNDS, PAPER_ROLLOUTS = 3, 41667
#: The robot's budget by default: a third of the paper's.
BUDGET = 41667


def emit(name: str, value: float | int) -> None:
    print(format_figures({name: value}), flush=True)


class StandIn:
    """The stand-in robot as a subprocess on ``url`` at ``rate``; its stderr kept."""

    def __init__(self, url: str, rate: float, log: Path):
        self._log = log.open("w", encoding="utf-8")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "fbl_drake", "robot", "arm", "--lcm", url,
             "--realtime-rate", str(rate)],
            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        if not self._ready.wait(120):
            self.stop()
            raise RuntimeError("the stand-in did not start: " + "\n".join(self.lines))

    def _read(self) -> None:
        for line in self.process.stderr:
            self._log.write(line)
            self._log.flush()
            self.lines.append(line.rstrip("\n"))
            if line.startswith("stand-in arm on "):
                self._ready.set()

    def stop(self) -> str:
        """SIGTERM, wait; the summary line."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(60)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        time.sleep(0.2)
        return next((ln for ln in reversed(self.lines) if "stand-in arm stopped" in ln), "")


def fbl(*args: str) -> subprocess.CompletedProcess:
    """``python -m fbl_drake ARGS``; raises with its stderr if it fails."""
    done = subprocess.run(
        [sys.executable, "-m", "fbl_drake", *args], cwd=ROOT, capture_output=True, text=True
    )
    if done.returncode != 0:
        raise RuntimeError(f"fbl_drake {' '.join(args)} failed ({done.returncode}):\n{done.stderr}")
    return done


def robot_config(output: Path, name: str, overrides: list[str]) -> Path:
    config = apply_overrides(SYSTEMS["arm"].defaults(LeastSquaresConfig), overrides)
    path = output / f"{name}.yaml"
    path.write_text(dump_config(config.validate()), encoding="utf-8")
    return path


def train_on_robot(
    output: Path,
    name: str,
    url: str | list[str],
    rate: float,
    overrides: list[str],
    resume: bool = False,
):
    """Train against a stand-in at ``rate`` on ``url`` (a list: one stand-in on each, all
    feeding the one learner; ``resume``: continue the run folder); the run folder, its
    metrics and the (first) stand-in's summary line."""
    run, urls = output / name, [url] if isinstance(url, str) else list(url)
    args = ["--resume"] if resume else ["--config", str(robot_config(output, name, overrides))]
    logs = [f"{name}_stand_in{i or ''}{'_resumed' if resume else ''}.log" for i in range(len(urls))]
    stand_ins = [StandIn(u, rate, output / log) for u, log in zip(urls, logs, strict=True)]
    start = time.perf_counter()
    try:
        fbl("train", "arm", *args, "--backend", "robot", *(a for u in urls for a in ("--lcm", u)),
            "--output", str(run), "--no-progress", "--no-render")  # fmt: skip
    finally:
        summary = [stand_in.stop() for stand_in in stand_ins][0]
    wall = time.perf_counter() - start
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    return run, rows, summary, wall


def link_figures(rows: list[dict], dt: float, prefix: str = "") -> None:
    last = rows[-1]
    collected = sum(r["time_simulation_s"] for r in rows)
    transitions = sum(r["transitions"] for r in rows)
    emit(prefix + "transitions", transitions)
    emit(prefix + "transitions_per_s", transitions / collected)
    emit(prefix + "realtime_factor", transitions * dt / collected)
    for name in ("latency_median_ms", "latency_p99_ms", "missed_commands"):
        emit(prefix + name, last[name])
    emit(
        prefix + "refused_messages",
        last["refused_messages"] + last.get("robot_refused_commands", 0),
    )
    emit(prefix + "late_commands", last.get("robot_late_commands", float("nan")))
    emit(prefix + "watchdog_holds", last.get("robot_watchdog_holds", float("nan")))
    emit(prefix + "limit_stops", last.get("robot_limit_stops", float("nan")))


def control(
    run: Path,
    url: str,
    controller: str,
    output: Path,
    duration: float | None,
    check=True,
    overrides: tuple[str, ...] = (),
    name: str = "",
):
    """``control RUN`` against a stand-in at real time (``-o`` ``overrides``): its JSON
    figures (``check``: raise if it fails), or (its exit code, its figures) with ``check``
    False; its output in ``control_<run>_<controller><name>``."""
    stand_in = StandIn(url, 1.0, output / f"control_{controller}{name}_stand_in.log")
    folder = output / f"control_{run.name}_{controller}{name}"
    args = ["control", str(run), "--lcm", url, "--controller", controller, "--output", str(folder)]
    args += [a for o in overrides for a in ("-o", o)]
    if duration is not None:
        args += ["--duration", str(duration)]
    try:
        done = subprocess.run([sys.executable, "-m", "fbl_drake", *args], cwd=ROOT,
                              capture_output=True, text=True)  # fmt: skip
    finally:
        stand_in.stop()
    if check and done.returncode != 0:
        raise RuntimeError(f"control failed ({done.returncode}):\n{done.stderr}")
    print(done.stderr[-2000:], file=sys.stderr, flush=True)
    found = list(folder.glob("control_*.json"))
    figures = json.loads(found[0].read_text()) if found else {}
    return figures if check else (done.returncode, figures)


def fleet_phase(args) -> None:
    """Several robots, one learner: the same round (least squares learning while the arms
    move) on one stand-in, then on two, each at ``--fleet-rate``; the collection's wall
    time, the speed-up and the link's figures of each."""
    count = 300 if args.quick else args.fleet_transitions
    settings = ["learner.rounds=1", f"learner.rollouts_per_round={count}"]
    if args.quick:
        settings += ["basis.degree=1", "robot.update_every=100", "robot.update_holdout=20"]
    emit("fleet_rate", args.fleet_rate)
    emit("fleet_transitions", count)
    collection = {}
    for label, urls in (("one_robot", [url_for(15)]), ("two_robots", [url_for(16), url_for(17)])):
        _, rows, _, _ = train_on_robot(
            args.output, f"fleet_{label}", urls, args.fleet_rate, settings
        )
        last = rows[-1]
        collection[label] = sum(r["time_simulation_s"] for r in rows)
        emit(f"{label}_collection_s", collection[label])
        for name in ("missed_commands", "latency_median_ms", "latency_p99_ms", "fallback_steps",
                     "online_updates_taken"):  # fmt: skip
            emit(f"{label}_{name}", last.get(name, float("nan")))
    emit("two_robots_speedup", collection["one_robot"] / collection["two_robots"])


def boundary(args) -> None:
    """The boundary's phases (bench/robot_boundary.py), before the real-time phase."""
    import robot_boundary

    count = 300 if args.quick else args.fuzz_count
    robot_boundary.fuzz_phase(StandIn, emit, url_for(5), args.output, count)
    if not args.quick:
        urls = tuple(url_for(index) for index in range(6, 10))
        robot_boundary.unstable_phase(train_on_robot, control, emit, urls, args.output, args.rate)
    robot_boundary.filter_cost(emit, 200 if args.quick else 2000)


def url_for(index: int) -> str:
    return f"udpm://239.255.76.67:{23000 + (os.getpid() % 1000) * 7 + index}?ttl=0"


def parse_arguments() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", "--smoke", action="store_true", help="tiny budgets")
    parser.add_argument("--rate", type=float, default=5.0, help="the stand-in's rate in training")
    parser.add_argument(
        "--realtime-transitions", type=int, default=1200,
        help="phase 1's transitions at real time (1,200: one minute)",
    )  # fmt: skip
    parser.add_argument("--budget", type=int, default=BUDGET, help="the robot's transitions")
    parser.add_argument("--small", type=int, default=2000, help="the short run's transitions")
    parser.add_argument(
        "--realtime-only", action="store_true", help="phase 1 alone (the real-time figures)"
    )
    parser.add_argument(
        "--resume-full",
        action="store_true",
        help="skip phases 1 to 3 and continue phase 4's run folder (a run that stopped)",
    )
    parser.add_argument(
        "--boundary",
        action="store_true",
        help="the boundary's figures: fuzzing, an unstable law through control, the "
        "filter's cost, then the real-time phase (bench/robot_boundary.py)",
    )
    parser.add_argument("--fuzz-count", type=int, default=10_000, help="with --boundary")
    parser.add_argument(
        "--fleet-only", action="store_true", help="the phase of two robots, one learner, alone"
    )
    parser.add_argument(
        "--fleet-transitions", type=int, default=3000, help="the round of that phase"
    )
    parser.add_argument(
        "--fleet-rate", type=float, default=1.0, help="the stand-ins' rate in that phase"
    )
    parser.add_argument(
        "--small-only", action="store_true",
        help="the short run alone (its training and the control of its learned and nominal laws)",
    )  # fmt: skip
    parser.add_argument(
        "--full-only", action="store_true",
        help="the budget phase alone (its training and the control of each law)",
    )  # fmt: skip
    parser.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE",
        help="a setting for the short run, the budget and the in-process run (repeatable), "
        "for an ablation: --set robot.motion=min-jerk",
    )  # fmt: skip
    parser.add_argument(
        "--output", type=Path, default=ROOT / "bench_output" / "robot",
        help="the folder for the phases' run folders, logs and figures",
    )  # fmt: skip
    return parser.parse_args()


def realtime_phase(args, dt: float) -> None:
    """Phase 1: one round at real time; the link's figures."""
    small = ["basis.degree=1", "learner.rounds=1"]
    count = 60 if args.quick else args.realtime_transitions
    _, rows, summary, _ = train_on_robot(
        args.output, "realtime", url_for(0), 1.0, [*small, f"learner.rollouts_per_round={count}"]
    )
    link_figures(rows, dt)
    print(f"stand-in: {summary}", file=sys.stderr, flush=True)


def small_phase(args, budget: list[str]) -> None:
    """Phase 2: a short run, and whether its law leaves the user worse off than the
    nominal one."""
    count = 150 if args.quick else args.small
    run, rows, _, _ = train_on_robot(
        args.output, "small", url_for(10), args.rate,
        [*budget, "learner.rounds=1", f"learner.rollouts_per_round={count}"],
    )  # fmt: skip
    emit("small_transitions", sum(r["transitions"] for r in rows))
    duration = 2.0 if args.quick else None
    tracking = {c: control(run, url_for(11 + i), c, args.output, duration)
                for i, c in enumerate(("learned", "nominal"))}  # fmt: skip
    learned, nominal = (tracking[c][f"tracking_l2_{c}"] for c in ("learned", "nominal"))
    emit("small_tracking_l2_robot", learned)
    emit("small_tracking_l2_nominal", nominal)
    emit("small_robot_over_nominal", learned / nominal)
    emit("small_trust_weight_mean", tracking["learned"].get("trust_weight_mean", float("nan")))


def run_figures(rows: list[dict]) -> None:
    """The budget run's coverage, fallback and updates, from its metrics."""
    last = rows[-1]
    commands = sum(r["transitions"] for r in rows)
    for name in ("visited_rank", "visited_rank_deficit", "visited_condition"):
        emit(name, last.get(name, float("nan")))
    emit("fallback_steps", last["fallback_steps"])
    emit("filtered_commands", last["filtered_commands"])
    emit("fallback_share", (last["fallback_steps"] + last["filtered_commands"]) / commands)
    emit("authority_floored", last.get("authority_floored", 0))
    emit("safety_stops", 0)  # a safety stop ends the run with exit code 4: fbl() raised
    for name in ("online_updates", "online_updates_taken", "designed_segments", "designed_misses"):
        emit(name, last.get(name, 0))


def domain_figures(run: Path) -> None:
    """The commanded (x, v)'s Gram matrix on the rows inside X and inside X x V, beside
    ``visited_condition`` of all rows: rows outside X (the arm's excursions, where the
    motion's feedback asks for a large v) set its largest eigenvalue, a row's weight
    growing as |v|^4 in a degree-2 basis."""
    import numpy as np

    from fbl_drake.analysis import RunningGram
    from fbl_drake.analysis.visited_transitions import VisitedTransitions
    from fbl_drake.experiments.config import load_config
    from fbl_drake.experiments.train_job import build_problem

    if not (run / "visited.npz").exists():
        return
    problem = build_problem(load_config(run / "config.yaml"))
    visited = VisitedTransitions.load(run / "visited.npz")
    low, high = (
        np.asarray(bound, float) for bound in (problem.state_box.low, problem.state_box.high)
    )
    in_x = ((visited.x >= low) & (visited.x <= high)).all(axis=1)
    in_v = np.linalg.norm(visited.v, axis=1) <= problem.virtual_input_radius * (1 + 1e-9)
    for name, rows in (("in_x", in_x), ("in_x_v", in_x & in_v)):
        emit(f"visited_share_{name}", float(rows.mean()))
        if rows.any():
            gram = RunningGram(problem.parameterization)
            gram.add(visited.x[rows], visited.v[rows])
            emit(f"visited_condition_{name}", gram.report().range_condition_number)


def full_phase(args, dt: float, budget: list[str]) -> tuple[float, Path]:
    """Phase 3: the budget at ``--rate``, then ``control`` of each law; the learned
    law's tracking l2 and the run folder."""
    run, rows, summary, wall = train_on_robot(
        args.output, "full", url_for(1), args.rate, budget, resume=args.resume_full
    )
    emit("full_rate", args.rate)
    emit("full_wall_s", wall)
    emit("full_collection_s", sum(r["time_simulation_s"] for r in rows))
    emit("full_update_s", sum(r["time_update_s"] for r in rows))
    link_figures(rows, dt, "full_")
    run_figures(rows)
    domain_figures(run)
    print(f"stand-in: {summary}", file=sys.stderr, flush=True)
    duration = 2.0 if args.quick else None
    tracking = {c: control(run, url_for(2 + i), c, args.output, duration)
                for i, c in enumerate(("learned", "nominal", "ideal"))}  # fmt: skip
    robot_l2 = tracking["learned"]["tracking_l2_learned"]
    emit("tracking_l2_robot", robot_l2)
    for c in ("nominal", "ideal"):
        emit(f"tracking_l2_{c}", tracking[c][f"tracking_l2_{c}"])
        emit(f"robot_over_{c}", robot_l2 / tracking[c][f"tracking_l2_{c}"])
    emit("trust_weight_mean", tracking["learned"].get("trust_weight_mean", float("nan")))
    emit("control_latency_p99_ms", tracking["learned"].get("latency_p99_ms", float("nan")))
    emit("control_missed_commands", tracking["learned"].get("missed_commands", float("nan")))
    return robot_l2, run


def sim_phase(args, budget: list[str], robot_l2: float, robot_run: Path) -> None:
    """Phase 4: the settings trained and tracked in process on the paper's budget; its
    first transitions replayed through the robot's online update; both curves drawn."""
    sim = apply_overrides(
        SYSTEMS["arm"].defaults(LeastSquaresConfig),
        [*budget, "workers.backend=process", "workers.num_workers=2", "record_transitions=true"],
    )
    if args.quick:
        sim = apply_overrides(sim, ["tracking.duration=2.0"])
    start = time.perf_counter()
    result = run_training(
        sim, args.output / "sim", progress=False, render=False, log=lambda _: None
    )
    emit("sim_wall_s", time.perf_counter() - start)
    figures = result.summary()
    for name in ("learned", "nominal", "ideal"):
        emit(f"sim_tracking_l2_{name}", figures[f"tracking_l2_{name}"])
    emit("sim_transitions", figures["transitions"])
    emit("robot_over_sim", robot_l2 / figures["tracking_l2_learned"])
    online_curves(args, sim, args.output / "sim", robot_run)


def online_curves(args, sim, sim_run: Path, robot_run: Path) -> None:
    """The in-process run's visited condition, its first transitions replayed through
    the robot's online update, and the figure of both runs' curves."""
    import numpy as np

    from fbl_drake.analysis import RunningGram
    from fbl_drake.analysis.visited_transitions import VisitedTransitions
    from fbl_drake.experiments.figures import plot_online
    from fbl_drake.experiments.train_job import build_problem

    problem = build_problem(sim)
    visited = VisitedTransitions.load(sim_run / "visited.npz")
    gram = RunningGram(problem.parameterization)
    gram.add(visited.x, visited.v)
    emit("sim_visited_condition", gram.report().range_condition_number)
    robot_rows = [
        json.loads(line) for line in (robot_run / "online.jsonl").read_text().splitlines()
    ]
    count = robot_rows[-1]["transitions"] if robot_rows else 0
    sim_rows = replay_run(problem, sim, sim_run / "transitions", count, np.random.default_rng(0))
    # The Gram matrix of the rows least squares fits, psi(x, a) with a the virtual input
    # each transition achieved, on as many transitions in each run: the fit's own
    # persistency of excitation (the visited condition above is of the commanded v).
    if robot_rows and sim_rows:
        robot_fit, sim_fit = robot_rows[-1]["visited_condition"], sim_rows[-1]["visited_condition"]
        emit("fit_visited_condition", robot_fit)
        emit("sim_fit_visited_condition", sim_fit)
        emit("fit_condition_over_sim", robot_fit / sim_fit)
    path = plot_online({"robot": robot_rows, "in process": sim_rows}, args.output / "online.png",
                       title="the arm: learning while the transitions arrive")  # fmt: skip
    print(f"figure: {path}", file=sys.stderr, flush=True)


def replay_run(problem, config, transitions: Path, count: int, rng) -> list[dict]:
    """The first ``count`` valid logged transitions of a run, replayed through the online
    update with the robot's settings (``robot.update_every``, ``robot.update_holdout``,
    the learner's ridge grid)."""
    import numpy as np

    from fbl_drake.learning.online_least_squares import OnlineLeastSquares, replay
    from fbl_drake.learning.recursive_least_squares import ridge_grid
    from fbl_drake.robot.transition_log import read_transitions

    records = read_transitions(transitions)
    keep = np.flatnonzero(records["valid"])[:count]
    learner, robot = config.learner, config.robot
    grid = ridge_grid(learner.ridge_min, learner.ridge_max, learner.ridge_count)
    online = OnlineLeastSquares(problem, robot.update_every, robot.update_holdout, grid)
    return replay(online, *(records[k][keep] for k in ("x", "u", "x_next")), rng)


def main() -> None:
    args = parse_arguments()
    args.output.mkdir(parents=True, exist_ok=True)
    reference = ReferenceLoop(emit=emit).start()
    if args.boundary:
        boundary(args)
    dt = SYSTEMS["arm"].defaults().dt
    alone = args.resume_full or args.full_only or args.small_only
    if not (alone or args.fleet_only):
        realtime_phase(args, dt)
    if not (args.realtime_only or args.boundary or alone):
        fleet_phase(args)
    if not (args.realtime_only or args.boundary or args.fleet_only):
        settings = list(args.set)  # every run's: --quick's smaller ones, then --set's
        if args.quick:
            settings[:0] = ["basis.degree=1", "robot.update_every=100", "robot.update_holdout=20"]
        if not (args.resume_full or args.full_only):
            small_phase(args, settings)
        if args.small_only:
            reference.finish()
            return
        total = 450 if args.quick else args.budget
        budget = [*settings, "learner.rounds=3", f"learner.rollouts_per_round={-(-total // 3)}"]
        robot_l2, run = full_phase(args, dt, budget)
        if args.full_only:
            reference.finish()
            return
        rounds, rollouts = (3, 150) if args.quick else (PAPER_ROUNDS, PAPER_ROLLOUTS)
        paper = [*settings, f"learner.rounds={rounds}", f"learner.rollouts_per_round={rollouts}"]
        sim_phase(args, paper, robot_l2, run)
    reference.finish()


if __name__ == "__main__":
    main()
