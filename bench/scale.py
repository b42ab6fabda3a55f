"""Benchmark of rollout collection on every backend, in one run on this machine.
Prints one ``name: value`` per line.

    python bench/scale.py              # the full benchmark (several minutes)
    python bench/scale.py --quick      # tiny sizes, to check the script runs (also --smoke)
    python bench/scale.py --blocks drake   # the training diagram's blocks of Drake's C++ parts

For each case (the double pendulum's REINFORCE epoch, 50 rollouts x 5 steps, and its
least-squares round, 1000 x 5; the quadrotor's 50 x 25 and 250 x 25) and each backend
(``serial``, ``process`` x1 and x2, ``ray`` x2 where Ray is installed) it times one
epoch's collection ``--repeats`` times, the backends taken in turn within each repeat so
that a shared machine's load falls on all of them alike, and prints the medians:

- ``<case>_<backend>_epoch_s`` and ``<case>_<backend>_transitions_per_s``;
- ``<case>_speedup_<backend>``: the serial epoch time over the backend's (wall clock);
- ``<case>_<backend>_critical_cpu_s`` and ``<case>_cpu_speedup_<backend>``: the CPU
  seconds on an epoch's critical path (the main process's plus the busiest worker's, from
  ``/proc``; means over the repeats) and serial's over the backend's: the wall-clock speed-up the split would give
  if every process had a core to itself. On a machine shared with other jobs, wall time
  also holds the time a process waits for a core, so both are printed;
- ``<case>_<backend>_startup_s``: starting the workers (paid once per run);
- ``speedup_process_2``, ``speedup_ray_2``: those of the REINFORCE epoch;
- ``<case>_cpu_speedup_ceiling_2`` (and ``cpu_speedup_ceiling_2``, the REINFORCE
  epoch's): what two processes of a pure-Python loop gain over one on this machine just
  before the case is measured (2.0 on two idle cores; less when others load the machine);
- ``<case>_projected_epoch_s_<W>`` for W = 8, 32, 128 workers: ``t_r ceil(R / W) + c W``,
  with ``t_r`` the serial CPU time per rollout (``<case>_serial_s_per_rollout``) and
  ``c`` the measured fixed cost of one call to one process
  (``<case>_process_call_overhead_s``: the median wall time of a one-rollout call on
  process x1 minus the same on serial; waits for a core on a loaded machine inflate it, so
  it errs high). It assumes one idle core per worker, shards whose
  cost does not shrink with their size (so ``c`` per worker is an upper bound) and a
  parent that talks to its workers one after another; on a cluster, add a network round
  trip per worker to ``c``.

With ``--compare`` (and the ``gym`` extra installed) it also trains the project's
REINFORCE and Stable-Baselines3 PPO through the Gymnasium adapter on the same task with the
same number of transitions: ``own_*`` and ``sb3_*`` wall time, transitions per second and
normalised held-out loss (see ``bench/sb3_comparison.py``).
"""

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from reference_loop import ReferenceLoop

from fbl_drake.diagrams.training_diagram import BLOCK_FORMS
from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem, format_figures
from fbl_drake.learning.make_rollout_worker import make_rollout_worker
from fbl_drake.learning.rollout_requests import RolloutRequests

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: (name, system, rollouts per epoch, noise std): the paper's epoch and round sizes.
CASES = [
    ("dp_reinforce", "double-pendulum", 50, 3.0),
    ("dp_least_squares", "double-pendulum", 1000, 0.5),
    ("quad_reinforce", "quadrotor", 50, 0.5),
    ("quad_least_squares", "quadrotor", 250, 0.5),
]
QUICK_ROLLOUTS = {"dp_reinforce": 8}
PROJECTED_WORKERS = (8, 32, 128)


def emit(name: str, value: float | int) -> None:
    print(format_figures({name: value}), flush=True)


def have_ray() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def backends(quick: bool) -> list[tuple[str, str, int]]:
    """(label, backend, workers) of every backend to measure."""
    chosen = [("serial", "serial", 1), ("process_1", "process", 1), ("process_2", "process", 2)]
    if have_ray() and not quick:
        chosen.append(("ray_2", "ray", 2))
    return chosen


def _busy(iterations: int) -> float:
    start = time.perf_counter()
    total = 0
    for i in range(iterations):
        total += i
    return time.perf_counter() - start


def measure_ceiling(repeats: int, quick: bool) -> float:
    """What 2 processes can gain on this machine now: the time of a pure-Python loop alone
    over its time when 2 copies run at once (2 on idle cores; less when others load the
    machine), median of ``repeats`` interleaved trials."""
    import multiprocessing

    iterations = 200_000 if quick else 3_000_000
    ratios = []
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(_busy, [1000, 1000])  # started
        for _ in range(repeats):
            alone = pool.apply(_busy, (iterations,))
            together = max(pool.map(_busy, [iterations, iterations]))
            ratios.append(2 * alone / together)
    return statistics.median(ratios)


def process_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` has used (Linux ``/proc``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure_case(
    name: str,
    system: str,
    num_rollouts: int,
    noise_std: float,
    repeats: int,
    quick: bool,
    blocks: str = "drake",
) -> dict[str, float]:
    problem = build_problem(load_config(overrides=[f"system={system}", f"workers.blocks={blocks}"]))
    rng = np.random.default_rng(0)
    # The same requests on every backend; a fresh set for each repeat (and the warm-up).
    requests = [
        RolloutRequests.sample(
            rng, problem.state_box, num_rollouts, problem.num_steps, problem.num_inputs, noise_std
        )
        for _ in range(repeats + 1)
    ]
    theta = problem.parameterization.initial_parameters()
    figures: dict[str, float] = {}
    workers = {}
    try:
        for label, backend, count in backends(quick):
            start = time.perf_counter()
            workers[label] = make_rollout_worker(problem, backend, count)
            figures[f"{name}_{label}_startup_s"] = time.perf_counter() - start
            workers[label].collect(theta, requests[0])  # warm-up
        times, critical_cpu, transitions = time_epochs(workers, theta, requests[1:])
        round_trips = time_round_trips(workers, theta, requests[0], quick)
    finally:
        for worker in workers.values():
            worker.close()
    # Means: /proc counts CPU time in ticks of 10 ms, too coarse for one small epoch.
    serial_cpu = statistics.fmean(critical_cpu["serial"])
    figures.update(epoch_figures(name, times, critical_cpu, serial_cpu, transitions, repeats))
    figures.update(projected_figures(name, serial_cpu, num_rollouts, round_trips))
    return figures


def time_epochs(workers: dict, theta, requests: list) -> tuple[dict, dict, dict]:
    """Each worker's wall seconds and critical-path CPU seconds (the main process's plus
    the busiest worker's) of each of ``requests``, the workers taken in turn within each;
    and the transitions each collected."""
    times = {label: [] for label in workers}
    critical_cpu = {label: [] for label in workers}
    transitions = {}
    for epoch_requests in requests:
        for label, worker in workers.items():
            pids = getattr(worker, "pids", [])
            cpu_before = [process_cpu_s(pid) for pid in pids]
            parent_before = time.process_time()
            start = time.perf_counter()
            batch = worker.collect(theta, epoch_requests)
            times[label].append(time.perf_counter() - start)
            parent = time.process_time() - parent_before
            busiest = max(
                (process_cpu_s(pid) - b for pid, b in zip(pids, cpu_before, strict=True)),
                default=0.0,
            )
            critical_cpu[label].append(parent + busiest)
            transitions[label] = transitions.get(label, 0) + batch.num_transitions
    return times, critical_cpu, transitions


def time_round_trips(workers: dict, theta, requests: RolloutRequests, quick: bool) -> dict:
    """The fixed cost of one call to one process: a one-rollout request, many times, on
    serial and on process x1."""
    one = RolloutRequests(requests.x0[:1], requests.v[:1], requests.w[:1])
    round_trips = {"serial": [], "process_1": []}
    for _ in range(5 if quick else 40):
        for label in round_trips:
            start = time.perf_counter()
            workers[label].collect(theta, one)
            round_trips[label].append(time.perf_counter() - start)
    return round_trips


def epoch_figures(
    name: str, times, critical_cpu, serial_cpu: float, transitions, repeats: int
) -> dict:
    """Each backend's epoch time, transitions per second, critical CPU and speed-ups."""
    figures = {}
    serial = statistics.median(times["serial"])
    for label, samples in times.items():
        epoch = statistics.median(samples)
        figures[f"{name}_{label}_epoch_s"] = epoch
        figures[f"{name}_{label}_transitions_per_s"] = transitions[label] / repeats / epoch
        figures[f"{name}_{label}_critical_cpu_s"] = statistics.fmean(critical_cpu[label])
        if label != "serial":
            figures[f"{name}_speedup_{label}"] = serial / epoch
            figures[f"{name}_cpu_speedup_{label}"] = serial_cpu / statistics.fmean(
                critical_cpu[label]
            )
    return figures


def projected_figures(name: str, serial_cpu: float, num_rollouts: int, round_trips) -> dict:
    """The serial CPU per rollout, the call overhead and the projected epoch times."""
    figures = {}
    per_rollout = serial_cpu / num_rollouts  # on a core of its own
    overhead = max(
        0.0, statistics.median(round_trips["process_1"]) - statistics.median(round_trips["serial"])
    )
    figures[f"{name}_serial_s_per_rollout"] = per_rollout
    figures[f"{name}_process_call_overhead_s"] = overhead
    for count in PROJECTED_WORKERS:
        projected = per_rollout * math.ceil(num_rollouts / count) + overhead * count
        figures[f"{name}_projected_epoch_s_{count}"] = projected
    return figures


def parse_arguments() -> argparse.Namespace:
    """The command line; ``cases`` becomes the list of cases chosen."""
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--quick",
        "--smoke",
        dest="quick",
        action="store_true",
        help="tiny sizes and one repeat: only checks the script runs",
    )
    parser.add_argument("--repeats", type=int, default=5, help="timed epochs per backend")
    parser.add_argument(
        "--cases",
        default=",".join(c[0] for c in CASES),
        help="comma-separated cases to run (default: all)",
    )
    parser.add_argument(
        "--blocks",
        choices=BLOCK_FORMS,
        default=load_config().workers.blocks,
        help="the forms of the training diagram's blocks (workers.blocks)",
    )
    parser.add_argument(
        "--compare",
        action="store_true",
        help="also compare the project's REINFORCE with SB3 PPO (needs the gym extra)",
    )
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    args.cases = args.cases.split(",")
    unknown = set(args.cases) - {c[0] for c in CASES}
    if unknown:
        parser.error(f"unknown cases {sorted(unknown)}; expected some of {[c[0] for c in CASES]}")
    return args


def case_phase(case: tuple, repeats: int, quick: bool, blocks: str) -> None:
    """One case: the machine's ceiling just before, then its figures on every backend."""
    name, system, num_rollouts, noise_std = case
    rollouts = QUICK_ROLLOUTS[name] if quick else num_rollouts
    figures = {f"{name}_cpu_speedup_ceiling_2": measure_ceiling(repeats, quick)}
    figures.update(measure_case(name, system, rollouts, noise_std, repeats, quick, blocks))
    for key, value in figures.items():
        emit(key, value)
    if name == "dp_reinforce":
        emit("speedup_process_2", figures[f"{name}_speedup_process_2"])
        emit("speedup_ray_2", figures.get(f"{name}_speedup_ray_2", math.nan))
        emit("cpu_speedup_ceiling_2", figures[f"{name}_cpu_speedup_ceiling_2"])


def main() -> None:
    args = parse_arguments()
    reference_loop = ReferenceLoop(emit=emit).start()
    total = time.perf_counter()
    repeats = 1 if args.quick else args.repeats
    emit("repeats", repeats)
    if not have_ray():
        print(
            "ray is not installed: no ray figures (pip install 'fbl-drake[ray]')", file=sys.stderr
        )
    for case in CASES:
        if case[0] in args.cases and not (args.quick and case[0] not in QUICK_ROLLOUTS):
            case_phase(case, repeats, args.quick, args.blocks)
    if args.compare:
        from sb3_comparison import compare

        for key, value in compare(quick=args.quick).items():
            emit(key, value)
    emit("bench_wall_s", time.perf_counter() - total)
    reference_loop.finish()


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
