"""Choosing the rollout backend: WorkersConfig, make_rollout_worker, --workers/--backend,
and a run interrupted under one backend resumed under another."""

import contextlib
import io
import json
import multiprocessing

import pytest

from fbl_drake.cli import main
from fbl_drake.experiments.config import load_config, process_worker_overrides
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.experiments.worker_backends import WORKER_BACKENDS, build_worker
from fbl_drake.learning.checkpoint import load_checkpoint
from fbl_drake.learning.make_rollout_worker import make_rollout_worker
from fbl_drake.learning.process_worker import ProcessRolloutWorker
from fbl_drake.learning.rollout_worker import SerialRolloutWorker

SMALL = [
    "-o", "learner.rounds=2",
    "-o", "learner.rollouts_per_round=60",
    "-o", "evaluation.num_samples=50",
    "-o", "tracking.duration=0.5",
]  # fmt: skip
#: Figures that depend on the machine's speed, not on the batches.
TIMINGS = ("wall_time_s",)


def run_cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def train(output, *extra) -> tuple[int, str, str]:
    return run_cli(
        "train", "double-pendulum", "--output", output, "--no-progress", "--no-render", *extra
    )


def figures_of(stdout: str) -> dict[str, str]:
    pairs = (line.split(": ", 1) for line in stdout.splitlines() if ": " in line)
    return {name: value for name, value in pairs if name not in TIMINGS + ("run folder",)}


def metrics_of(output) -> list[dict]:
    rows = [json.loads(line) for line in (output / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if not k.startswith("time_")} for row in rows]


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    output = tmp_path_factory.mktemp("serial") / "run"
    code, stdout, stderr = train(output, *SMALL)
    assert code == 0, stderr
    return output, stdout


# Config ---------------------------------------------------------------------------------


def test_the_default_is_one_serial_worker():
    workers = load_config().workers
    assert (workers.backend, workers.num_workers, workers.ray_address) == ("serial", 1, "")
    config = load_config(overrides=["workers.backend=process", "workers.num_workers=2"])
    assert (config.workers.backend, config.workers.num_workers) == ("process", 2)


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        (["workers.backend=mpi"], "mpi"),
        (["workers.backend=process", "workers.num_workers=0"], "workers.num_workers"),
        (["workers.num_workers=2"], "workers.backend=process"),
        (["workers.ray_address=auto"], "workers.ray_address"),
    ],
)
def test_bad_worker_settings_are_rejected_naming_them(overrides, named):
    with pytest.raises(ValueError, match="workers") as info:
        load_config(overrides=overrides)
    assert named in str(info.value)


def test_make_rollout_worker_rejects_bad_arguments():
    problem = build_problem(load_config())
    with pytest.raises(ValueError, match="backend 'mpi'"):
        make_rollout_worker(problem, "mpi")
    with pytest.raises(ValueError, match="serial backend runs one worker"):
        make_rollout_worker(problem, "serial", 2)
    with pytest.raises(ValueError, match="ray_address"):
        make_rollout_worker(problem, "process", 2, ray_address="auto")
    with pytest.raises(ValueError, match="num_workers"):
        make_rollout_worker(problem, "process", 0)


def test_one_registry_names_every_backend():
    from fbl_drake.cli import _parser

    assert tuple(WORKER_BACKENDS) == ("serial", "process", "ray", "robot")
    train = next(
        action.choices["train"]
        for action in _parser()._actions
        if getattr(action, "choices", None) and "train" in action.choices
    )
    backend = next(a for a in train._actions if a.dest == "backend")
    assert tuple(backend.choices) == tuple(WORKER_BACKENDS)
    assert [n for n, b in WORKER_BACKENDS.items() if not b.simulated] == ["robot"]


def test_build_worker_follows_the_config():
    config = load_config()
    problem = build_problem(config)
    with build_worker(config, problem) as worker:
        assert isinstance(worker, SerialRolloutWorker)
    config = load_config(overrides=["workers.backend=process", "workers.num_workers=2"])
    with build_worker(config, problem) as worker:
        assert isinstance(worker, ProcessRolloutWorker) and worker.num_workers == 2


# Command line -------------------------------------------------------------------------------


def assert_the_serial_run(output, stdout, serial_run, backend: str, num_workers: int) -> None:
    """``output`` ran on ``backend`` with ``num_workers`` and gave ``serial_run``'s figures
    and metrics."""
    workers = load_config(output / "config.yaml").workers
    assert (workers.backend, workers.num_workers) == (backend, num_workers)
    serial_output, serial_stdout = serial_run
    assert figures_of(stdout) == figures_of(serial_stdout)
    assert metrics_of(output) == metrics_of(serial_output)


def test_workers_alone_selects_processes_and_gives_the_serial_run(serial_run, tmp_path):
    output = tmp_path / "run"
    code, stdout, stderr = train(output, "--workers", "2", *SMALL)
    assert code == 0, stderr
    assert_the_serial_run(output, stdout, serial_run, "process", 2)


def test_bad_workers_flags_exit_2(tmp_path):
    code, _, stderr = train(tmp_path / "run", "--workers", "0")
    assert code == 2 and "--workers" in stderr
    code, _, stderr = train(tmp_path / "run", "--workers", "2", "--backend", "serial")
    assert code == 2 and "workers.num_workers=2" in stderr


def test_a_run_interrupted_under_processes_resumes_under_serial(
    serial_run, tmp_path, interrupt_round_two
):
    before = {p.pid for p in multiprocessing.active_children()}
    output = tmp_path / "run"
    code, _, stderr = train(output, "--workers", "2", *SMALL)
    assert code == 130 and "--resume" in stderr
    assert load_checkpoint(output / "checkpoint.pt")["epoch"] == 1
    # The worker processes were stopped with the run.
    assert {p.pid for p in multiprocessing.active_children()} - before == set()

    interrupt_round_two()  # restored
    code, stdout, stderr = train(output, "--resume", "--backend", "serial")
    assert code == 0, stderr
    assert_the_serial_run(output, stdout, serial_run, "serial", 1)


def test_process_worker_overrides_select_processes_beyond_one_worker():
    assert process_worker_overrides(1) == []
    workers = load_config(overrides=process_worker_overrides(3)).workers
    assert (workers.backend, workers.num_workers) == ("process", 3)
