"""Benchmark of the robot path (docs/robot.md): the paper's Fig. 2b protocol over LCM against
the stand-in robot, beside the in-process simulated arm on the same settings. Prints one
``name: value`` per line.

    python bench/robot.py                  # the paper's budget (least squares, 125,001)
    python bench/robot.py --rate 5         # the full budget's real-time rate (default 5)
    python bench/robot.py --quick          # tiny budgets, to check the script runs

Three phases, each a real pair of processes (``python -m fbl_drake robot arm`` and the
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
2. **The full budget** (``full_*``): least squares at the paper's budget (3 rounds of
   41,667 one-step transitions) against the stand-in at ``--rate``, then ``control RUN``
   at real time for the learned, nominal and ideal laws on the square wave:
   ``tracking_l2_robot``, ``tracking_l2_nominal``, ``tracking_l2_ideal`` (the total l2
   error, as in-process tracking scores it) and their ratio ``robot_over_nominal``.
3. **In process** (``sim_*``): the same config trained in this process's simulator
   (``workers.backend=process``, two workers) and tracked in simulation:
   ``sim_tracking_l2_learned``, ``sim_tracking_l2_nominal``, ``sim_tracking_l2_ideal``;
   ``robot_over_sim`` = ``tracking_l2_robot`` / ``sim_tracking_l2_learned``.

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
    output: Path, name: str, url: str, rate: float, overrides: list[str], resume: bool = False
):
    """Train against a stand-in at ``rate`` (``resume``: continue the run folder); the run
    folder, its metrics and the stand-in's summary line."""
    run = output / name
    args = ["--resume"] if resume else ["--config", str(robot_config(output, name, overrides))]
    log = output / f"{name}_stand_in{'_resumed' if resume else ''}.log"
    stand_in = StandIn(url, rate, log)
    start = time.perf_counter()
    try:
        fbl("train", "arm", *args, "--backend", "robot", "--lcm", url,
            "--output", str(run), "--no-progress", "--no-render")  # fmt: skip
    finally:
        summary = stand_in.stop()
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
    parser.add_argument("--rate", type=float, default=5.0, help="the full budget's rate")
    parser.add_argument("--realtime-transitions", type=int, default=1200)
    parser.add_argument(
        "--realtime-only", action="store_true", help="phase 1 alone (the real-time figures)"
    )
    parser.add_argument(
        "--resume-full",
        action="store_true",
        help="skip phase 1 and continue phase 2's run folder (a run that stopped)",
    )
    parser.add_argument(
        "--boundary",
        action="store_true",
        help="the boundary's figures: fuzzing, an unstable law through control, the "
        "filter's cost, then the real-time phase (bench/robot_boundary.py)",
    )
    parser.add_argument("--fuzz-count", type=int, default=10_000, help="with --boundary")
    parser.add_argument("--output", type=Path, default=ROOT / "bench_output" / "robot")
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


def full_phase(args, dt: float, budget: list[str]) -> float:
    """Phase 2: the full budget at ``--rate``, then ``control`` of each law; the learned
    law's tracking l2."""
    run, rows, summary, wall = train_on_robot(
        args.output, "full", url_for(1), args.rate, budget, resume=args.resume_full
    )
    emit("full_rate", args.rate)
    emit("full_wall_s", wall)
    emit("full_collection_s", sum(r["time_simulation_s"] for r in rows))
    emit("full_update_s", sum(r["time_update_s"] for r in rows))
    link_figures(rows, dt, "full_")
    print(f"stand-in: {summary}", file=sys.stderr, flush=True)
    duration = 2.0 if args.quick else None
    tracking = {c: control(run, url_for(2 + i), c, args.output, duration)
                for i, c in enumerate(("learned", "nominal", "ideal"))}  # fmt: skip
    robot_l2 = tracking["learned"]["tracking_l2_learned"]
    emit("tracking_l2_robot", robot_l2)
    emit("tracking_l2_nominal", tracking["nominal"]["tracking_l2_nominal"])
    emit("tracking_l2_ideal", tracking["ideal"]["tracking_l2_ideal"])
    emit("robot_over_nominal", robot_l2 / tracking["nominal"]["tracking_l2_nominal"])
    emit("control_latency_p99_ms", tracking["learned"].get("latency_p99_ms", float("nan")))
    emit("control_missed_commands", tracking["learned"].get("missed_commands", float("nan")))
    return robot_l2


def sim_phase(args, budget: list[str], robot_l2: float) -> None:
    """Phase 3: the same settings trained and tracked in process."""
    sim = apply_overrides(
        SYSTEMS["arm"].defaults(LeastSquaresConfig),
        [*budget, "workers.backend=process", "workers.num_workers=2"],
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


def main() -> None:
    args = parse_arguments()
    args.output.mkdir(parents=True, exist_ok=True)
    reference = ReferenceLoop(emit=emit).start()
    if args.boundary:
        boundary(args)
    dt = SYSTEMS["arm"].defaults().dt
    if not args.resume_full:
        realtime_phase(args, dt)
    if not (args.realtime_only or args.boundary):
        rounds, rollouts = (1, 150) if args.quick else (PAPER_ROUNDS, PAPER_ROLLOUTS)
        budget = [f"learner.rounds={rounds}", f"learner.rollouts_per_round={rollouts}"]
        if args.quick:
            budget.append("basis.degree=1")
        sim_phase(args, budget, full_phase(args, dt, budget))
    reference.finish()


if __name__ == "__main__":
    main()
