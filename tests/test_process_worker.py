"""ProcessRolloutWorker: the same batches as the serial worker, errors, lost processes,
clean shutdown (no orphan process), and resuming under another backend."""

import functools
import multiprocessing
import os
import signal
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from batch_helpers import assert_batches_identical, requests_for
from process_tree import descendants

from fbl_drake.experiments.config import load_config
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.learning.process_worker import ProcessRolloutWorker, RemoteTraceback
from fbl_drake.learning.reinforce import Reinforce, ReinforceConfig
from fbl_drake.learning.rollout_batch import merge_shards
from fbl_drake.learning.rollout_requests import RolloutRequests
from fbl_drake.learning.rollout_worker import SerialRolloutWorker
from fbl_drake.learning.sharded_rollout_worker import (
    LostWorker,
    RolloutWorkerError,
    ShardedRolloutWorker,
    WorkerLostWarning,
)

#: With theta = 30 and state_bound = 10 the double pendulum's rollouts diverge or not
#: depending on x_0 (tests/test_rollouts.py). A penalty below every completed loss makes
#: the batch-wide merge step visible: a diverged step then scores the batch's worst
#: completed loss, which a shard on its own would not know.
BIG_THETA = 30.0
OPTIONS = {"state_bound": 10.0, "divergence_penalty": 1e-3}
STARTUP_S = 240.0


# The paper's RBFs, pinned: the divergence cases here were chosen for them.
PROBLEM_OVERRIDES = ["basis=rbf", "basis.num_functions=10", "seed=3"]


@pytest.fixture(scope="module")
def serial(problem):
    return problem.make_worker("learned", **OPTIONS)


@pytest.fixture(scope="module")
def pool(problem):
    with ProcessRolloutWorker(problem, 2, startup_timeout_s=STARTUP_S, **OPTIONS) as worker:
        yield worker


#: The requests of these tests: with exploration noise unless they say otherwise.
requests_for = functools.partial(requests_for, noise_std=0.3)


def running_children(pids) -> list[int]:
    """Those of ``pids`` still running as worker processes (not zombies). Worker processes
    are children of the fork server, not of the test, so ``/proc`` is asked; the command
    line (multiprocessing's) guards against a reused pid."""
    alive = []
    for pid in pids:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except (FileNotFoundError, ProcessLookupError):
            continue
        state = stat.rsplit(")", 1)[1].split()[0]
        if state not in ("Z", "X") and b"multiprocessing" in cmdline:
            alive.append(pid)
    return alive


def big_theta(problem) -> np.ndarray:
    return np.full(problem.parameterization.num_parameters, BIG_THETA)


def diverging_requests(problem, num_rollouts: int = 9) -> RolloutRequests:
    return requests_for(problem, seed=0, num_rollouts=num_rollouts, noise_std=0.0)


# The merge step, without processes --------------------------------------------------------


class InProcessWorker(ShardedRolloutWorker):
    """The smallest backend, run in this process: each "worker" is a serial worker that
    runs its shard when it is submitted and answers one at a time; it records every shard
    and can be told to lose worker ``index`` at its ``k``-th submission (``losses``:
    {index: k})."""

    unit, noun, plural = "in-process worker", "worker", "workers"

    def __init__(self, problem, num_workers, losses=None, **options):
        super().__init__(problem, num_workers, "learned", None, options)
        self.serial = problem.make_worker("learned", **options)
        self.shards: list[tuple[int, RolloutRequests]] = []
        self.losses, self.answers, self.killed = dict(losses or {}), {}, []

    def _submit(self, index, theta, shard):
        self.shards.append((index, shard))
        if sum(i == index for i, _ in self.shards) == self.losses.get(index):
            raise LostWorker("it was told to")
        try:
            self.answers[index] = self.serial.collect_shard(theta, shard)
        except Exception as error:  # the error raised "in the worker"
            self.answers[index] = error

    def _gather(self, indices, timeout_s):
        return [(indices[0], self.answers.pop(indices[0]))]

    def _kill(self, index):
        self.killed.append(index)

    def _shutdown(self, graceful):
        pass


def shard_bounds(worker: InProcessWorker, requests: RolloutRequests) -> list[tuple[int, int]]:
    """(first, stop) of each shard the worker was sent, found by its first x_0 in
    ``requests`` (the sampled initial states differ)."""
    bounds = []
    for _, shard in worker.shards:
        first = 0
        if shard.num_rollouts:
            first = int(np.flatnonzero((requests.x0 == shard.x0[0]).all(axis=1))[0])
        bounds.append((first, first + shard.num_rollouts))
    return bounds


@pytest.mark.parametrize(
    ("num_rollouts", "num_workers", "expected"),
    [
        (7, 3, [(0, 3), (3, 5), (5, 7)]),
        (2, 4, [(0, 1), (1, 2)]),  # no empty shard
        (0, 2, [(0, 0)]),  # one empty shard
        (10, 4, [(0, 3), (3, 6), (6, 8), (8, 10)]),
    ],
)
def test_the_shards_are_numpy_array_split_and_merge_to_the_serial_batch(
    problem, serial, num_rollouts, num_workers, expected
):
    requests = diverging_requests(problem, num_rollouts=num_rollouts)
    worker = InProcessWorker(problem, num_workers, **OPTIONS)
    batch = worker.collect(big_theta(problem), requests)
    assert shard_bounds(worker, requests) == expected
    if num_rollouts:  # the cuts of np.array_split, not empty pieces
        cuts = np.array_split(np.arange(num_rollouts), min(num_workers, num_rollouts))
        assert expected == [(int(c[0]), int(c[-1]) + 1) for c in cuts]
    for (_, shard), (a, b) in zip(worker.shards, expected, strict=True):
        np.testing.assert_array_equal(shard.x0, requests.x0[a:b])
        np.testing.assert_array_equal(shard.v, requests.v[a:b])
        np.testing.assert_array_equal(shard.w, requests.w[a:b])
    assert_batches_identical(batch, serial.collect(big_theta(problem), requests))


def test_an_error_in_a_worker_is_raised_after_the_running_shards_end(problem, serial):
    worker = InProcessWorker(problem, 3, **OPTIONS)
    with pytest.raises(ValueError, match="theta"):
        worker.collect(np.zeros(3), diverging_requests(problem, num_rollouts=6))
    assert worker.answers == {} and worker.num_workers == 3  # drained, and still usable
    requests = diverging_requests(problem, num_rollouts=5)
    assert_batches_identical(worker.collect(None, requests), serial.collect(None, requests))


def test_a_lost_workers_shard_is_split_over_the_workers_left(problem, serial):
    requests = diverging_requests(problem, num_rollouts=9)
    worker = InProcessWorker(problem, 3, losses={1: 1}, **OPTIONS)
    with pytest.warns(WorkerLostWarning, match="in-process worker 1 is lost.*2 remaining"):
        batch = worker.collect(big_theta(problem), requests)
    # Worker 1's shard, rollouts 3..5, ran again on workers 0 and 2: sizes 2 and 1.
    assert shard_bounds(worker, requests) == [(0, 3), (3, 6), (6, 9), (3, 5), (5, 6)]
    assert [index for index, _ in worker.shards] == [0, 1, 2, 0, 2]
    assert worker.killed == [1] and worker.num_workers == 2 and len(worker.lost) == 1
    assert_batches_identical(batch, serial.collect(big_theta(problem), requests))


def test_merged_shards_equal_the_serial_batch_bit_for_bit(problem, serial):
    requests = diverging_requests(problem)
    theta = big_theta(problem)
    whole = serial.collect(theta, requests)
    failed = whole.scored & ~whole.valid
    assert failed.any() and whole.valid.any(), "the seed gives a mix of rollouts"
    # The merge step scored the diverged steps with the batch's worst completed loss.
    np.testing.assert_array_equal(whole.loss[failed], whole.loss[whole.valid].max())
    for cut in ([4], [1, 5], [3, 6, 8]):
        bounds = [0, *cut, requests.num_rollouts]
        shards = [
            serial.collect_shard(
                theta, RolloutRequests(requests.x0[a:b], requests.v[a:b], requests.w[a:b])
            )
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        ]
        assert_batches_identical(merge_shards(shards, OPTIONS["divergence_penalty"]), whole)


# ProcessRolloutWorker: the same batches -----------------------------------------------------


def test_two_processes_give_the_serial_batch_with_and_without_divergence(problem, serial, pool):
    assert pool.num_workers == 2 and len(running_children(pool.pids)) == 2
    theta = np.random.default_rng(1).normal(0.0, 0.5, problem.parameterization.num_parameters)
    requests = requests_for(problem, seed=4, num_rollouts=11)
    calm = pool.collect(theta, requests)
    assert not calm.diverged.any()
    assert_batches_identical(calm, serial.collect(theta, requests))

    requests = diverging_requests(problem)
    batch = pool.collect(big_theta(problem), requests)
    assert batch.diverged.any() and not batch.diverged.all()
    assert_batches_identical(batch, serial.collect(big_theta(problem), requests))


def test_fewer_rollouts_than_processes_and_theta_none(problem, serial, pool):
    one = requests_for(problem, seed=5, num_rollouts=1)
    assert_batches_identical(pool.collect(None, one), serial.collect(None, one))
    none = RolloutRequests(one.x0[:0], one.v[:0], one.w[:0])
    assert pool.collect(None, none).num_rollouts == 0


def test_an_error_in_a_process_is_raised_with_its_type_and_traceback(problem, serial, pool):
    with pytest.raises(ValueError, match="theta") as raised:
        pool.collect(np.zeros(3), requests_for(problem, seed=0, num_rollouts=4))
    assert isinstance(raised.value.__cause__, RemoteTraceback)
    assert "collect_shard" in raised.value.__cause__.text
    assert any("rollout worker process" in note for note in raised.value.__notes__)
    # The processes stay usable.
    requests = requests_for(problem, seed=6, num_rollouts=5)
    assert pool.num_workers == 2
    assert_batches_identical(pool.collect(None, requests), serial.collect(None, requests))


@pytest.mark.parametrize(("num_workers", "start_method"), [(1, "spawn"), (3, "forkserver")])
def test_other_process_counts_give_the_serial_batch(problem, serial, num_workers, start_method):
    requests = diverging_requests(problem, num_rollouts=8)
    with ProcessRolloutWorker(
        problem, num_workers, start_method=start_method, startup_timeout_s=STARTUP_S, **OPTIONS
    ) as worker:
        batch = worker.collect(big_theta(problem), requests)
    assert_batches_identical(batch, serial.collect(big_theta(problem), requests))


def test_quadrotor_batches_are_the_serial_ones():
    # The quadrotor's factory drops its derived linearization when pickled: each process
    # derives it again, and must reach the same numbers.
    quadrotor = build_problem(load_config(overrides=["system=quadrotor"]))
    requests = requests_for(quadrotor, seed=8, num_rollouts=5, noise_std=0.2)
    theta = np.random.default_rng(2).normal(0.0, 0.01, quadrotor.parameterization.num_parameters)
    with ProcessRolloutWorker(quadrotor, 2, startup_timeout_s=STARTUP_S) as worker:
        batch = worker.collect(theta, requests)
    assert batch.valid.any()
    assert_batches_identical(batch, quadrotor.make_worker("learned").collect(theta, requests))


# Settings and start-up ------------------------------------------------------------------


def test_bad_settings_raise_before_any_process_starts(problem):
    with pytest.raises(ValueError, match="never fork"):
        ProcessRolloutWorker(problem, 2, start_method="fork")
    with pytest.raises(ValueError, match="num_workers"):
        ProcessRolloutWorker(problem, 0)
    with pytest.raises(ValueError, match="controller"):
        ProcessRolloutWorker(problem, 1, controller="best")
    with pytest.raises(ValueError, match="call_timeout_s"):
        ProcessRolloutWorker(problem, 1, call_timeout_s=0.0)


def test_a_process_that_cannot_build_its_worker_fails_start_up_cleanly(problem):
    before = {p.pid for p in multiprocessing.active_children()}
    with pytest.raises(RolloutWorkerError, match="could not build its worker") as raised:
        ProcessRolloutWorker(problem, 2, startup_timeout_s=STARTUP_S, no_such_option=1)
    assert "no_such_option" in str(raised.value)
    assert isinstance(raised.value.__cause__, RemoteTraceback)
    # A process left running would still be listed (active_children joins finished ones).
    assert {p.pid for p in multiprocessing.active_children()} - before == set()


# Shutdown and lost processes ----------------------------------------------------------------


def test_close_and_errors_leave_no_process(problem):
    with ProcessRolloutWorker(problem, 2, startup_timeout_s=STARTUP_S) as worker:
        pids = worker.pids
        assert len(running_children(pids)) == 2
    assert running_children(pids) == []
    worker.close()  # twice is fine
    with pytest.raises(RolloutWorkerError, match="closed"):
        worker.collect(None, requests_for(problem, seed=0, num_rollouts=2))

    with pytest.raises(KeyError, match="stop"):
        with ProcessRolloutWorker(problem, 1, startup_timeout_s=STARTUP_S) as worker:
            pids = worker.pids
            raise KeyError("stop")
    assert running_children(pids) == []


class DyingProblem(LinearizationProblem):
    """The problem of a test whose worker processes crash mid-call (no reply, no
    clean-up): the first process to claim the file ``marker`` crashes in its first call
    (the others serve on), or, with ``die_at_call=k``, every process crashes in its k-th
    call."""

    def __init__(
        self, problem: LinearizationProblem, marker: Path | None = None, die_at_call: int = 0
    ):
        self.__dict__.update(problem.__dict__)
        self.marker, self.die_at_call = marker, die_at_call

    def make_worker(self, controller="learned", **options):
        return DyingWorker(super().make_worker(controller, **options), self)


class DyingWorker:
    def __init__(self, worker: SerialRolloutWorker, problem: DyingProblem):
        self.worker, self.problem, self.calls = worker, problem, 0

    def collect_shard(self, theta, requests):
        self.calls += 1
        if self.problem.marker is not None:
            try:
                os.close(os.open(self.problem.marker, os.O_CREAT | os.O_EXCL))
                os._exit(17)
            except FileExistsError:
                pass
        if self.calls == self.problem.die_at_call:
            os._exit(17)
        return self.worker.collect_shard(theta, requests)


def test_a_process_dying_mid_call_is_reported_and_its_shard_rerun(problem, serial, tmp_path):
    dying = DyingProblem(problem, marker=tmp_path / "died")
    requests = diverging_requests(problem, num_rollouts=9)
    with ProcessRolloutWorker(dying, 2, startup_timeout_s=STARTUP_S, **OPTIONS) as worker:
        pids = worker.pids
        with pytest.warns(WorkerLostWarning, match=r"exit code 17.*1 remaining"):
            batch = worker.collect(big_theta(problem), requests)
        assert worker.num_workers == 1 and len(worker.lost) == 1
        assert len(running_children(pids)) == 1
        # Nothing completed was lost: the batch is the serial one.
        assert_batches_identical(batch, serial.collect(big_theta(problem), requests))
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no further loss
            again = worker.collect(big_theta(problem), requests)
        assert_batches_identical(again, batch)
    assert running_children(pids) == []


def test_a_process_killed_between_epochs_does_not_change_the_run(problem):
    config = ReinforceConfig(epochs=3, rollouts_per_epoch=6, sigma=0.5, sigma_final=0.5)
    reference = Reinforce(problem, config, worker=problem.make_worker("learned"), seed=2)
    reference.learn()

    with ProcessRolloutWorker(problem, 2, startup_timeout_s=STARTUP_S) as worker:
        pids = worker.pids

        def kill_one(learner, metrics):
            if learner.epoch == 1:
                os.kill(pids[0], signal.SIGKILL)

        learner = Reinforce(problem, config, worker=worker, seed=2)
        with pytest.warns(WorkerLostWarning, match="lost"):
            learner.learn(callback=kill_one)
        assert worker.num_workers == 1
    np.testing.assert_array_equal(learner.theta, reference.theta)
    assert running_children(pids) == []


def test_losing_every_process_stops_the_run_with_its_checkpoint_intact(problem, tmp_path):
    """Every process crashes in the third epoch: the run raises, no process is left, the
    checkpoint holds epoch 2, and resuming it under the serial worker ends where an
    uninterrupted serial run ends."""
    config = ReinforceConfig(epochs=4, rollouts_per_epoch=6, sigma=0.5, sigma_final=0.5)
    reference = Reinforce(problem, config, worker=problem.make_worker("learned"), seed=4)
    reference.learn()

    checkpoint = tmp_path / "checkpoint.pt"
    dying = DyingProblem(problem, die_at_call=3)
    with ProcessRolloutWorker(dying, 2, startup_timeout_s=STARTUP_S) as worker:
        pids = worker.pids
        learner = Reinforce(problem, config, worker=worker, seed=4)
        with pytest.warns(WorkerLostWarning), pytest.raises(RolloutWorkerError, match="every"):
            learner.learn(checkpoint_path=checkpoint)
        assert learner.epoch == 2
        assert running_children(pids) == []

    resumed = Reinforce(problem, config, worker=problem.make_worker("learned"), seed=99)
    resumed.load(checkpoint)
    assert resumed.epoch == 2
    resumed.learn()
    np.testing.assert_array_equal(resumed.theta, reference.theta)


def test_a_run_under_processes_resumes_under_serial_to_the_same_result(problem, pool, tmp_path):
    # The pool's workers have OPTIONS; the serial ones here are built with the same.
    config = ReinforceConfig(epochs=4, rollouts_per_epoch=7, sigma=0.5, sigma_final=0.5)
    reference = Reinforce(problem, config, worker=problem.make_worker("learned", **OPTIONS), seed=5)
    reference.learn()
    checkpoint = tmp_path / "checkpoint.pt"
    first = Reinforce(problem, config, worker=pool, seed=5)
    first.learn(2, checkpoint_path=checkpoint)  # "interrupted" after two epochs
    resumed = Reinforce(problem, config, worker=problem.make_worker("learned", **OPTIONS), seed=0)
    resumed.load(checkpoint)
    resumed.learn()
    np.testing.assert_array_equal(resumed.theta, reference.theta)
    losses = [[h["batch_loss"] for h in run.history] for run in (resumed, reference)]
    assert losses[0] == losses[1]


# The script turns Ctrl-C on itself: a process started in the background by a
# non-interactive shell (`pytest ... &`, some CI runners) inherits SIGINT ignored, and
# Python then leaves it ignored, so without this line the SIGINT below would do nothing.
CTRL_C_SCRIPT = textwrap.dedent(
    """
    import signal
    import sys
    import numpy as np
    from fbl_drake.experiments.config import load_config
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.process_worker import ProcessRolloutWorker
    from fbl_drake.learning.rollout_requests import RolloutRequests

    if __name__ == "__main__":
        signal.signal(signal.SIGINT, signal.default_int_handler)
        problem = build_problem(load_config(overrides=["basis=rbf", "basis.num_functions=10"]))
        rng = np.random.default_rng(0)
        requests = RolloutRequests.sample(rng, problem.state_box, 400, 5, 2, 0.1)
        with ProcessRolloutWorker(problem, 2, startup_timeout_s=240.0) as worker:
            try:
                print(" ".join(map(str, worker.pids)), flush=True)
                while True:
                    worker.collect(None, requests)
            except KeyboardInterrupt:
                print("interrupted", flush=True)
                raise
    """
)


def test_ctrl_c_stops_every_process(tmp_path):
    script = tmp_path / "ctrl_c.py"
    script.write_text(CTRL_C_SCRIPT, encoding="utf-8")
    parent = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
        assert len(pids) == 2, parent.stderr.read()
        parent.send_signal(signal.SIGINT)  # mid-call: the script collects without pause
        out, err = parent.communicate(timeout=120)
    finally:
        parent.kill()
    assert "interrupted" in out, err
    assert "KeyboardInterrupt" in err
    assert running_children(pids) == [], "worker processes outlived their parent"


@pytest.mark.slow  # a whole `train --workers 2` process; the shutdown path: test_ctrl_c_stops_every_process
def test_sigterm_stops_a_training_run_like_ctrl_c(tmp_path):
    """``kill PID`` of ``train --workers 2``: the run exits with 143 and its message, its
    checkpoint holds the epochs completed, and no worker process (nor the fork server)
    outlives it."""
    output = tmp_path / "run"
    command = [sys.executable, "-m", "fbl_drake", "train", "double-pendulum"]
    command += ["--learner", "reinforce", "--workers", "2", "--no-progress", "--no-render"]
    command += ["--output", str(output), "-o", "learner.epochs=10000"]
    parent = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # a stray signal to the group cannot reach the test
    )
    try:
        deadline = time.monotonic() + STARTUP_S
        metrics = output / "metrics.jsonl"
        while not (metrics.exists() and metrics.read_text().count("\n") >= 2):
            assert parent.poll() is None, parent.communicate()
            assert time.monotonic() < deadline, "no epoch finished"
            time.sleep(0.2)
        pids = descendants(parent.pid)
        assert len(running_children(pids)) >= 2, pids  # the fork server and two workers
        parent.send_signal(signal.SIGTERM)
        _, err = parent.communicate(timeout=120)
    finally:
        parent.kill()
    assert parent.returncode == 143, err
    assert err.strip().splitlines()[-1].startswith("terminated: the last checkpoint is kept")
    deadline = time.monotonic() + 10.0
    while running_children(pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert running_children(pids) == [], "processes outlived the terminated run"
    assert torch.load(output / "checkpoint.pt", weights_only=True)["epoch"] >= 1
