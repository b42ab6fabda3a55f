"""RayRolloutWorker on a local Ray instance that the tests start and stop: the serial
batches, errors, a killed actor, and shutdown (the ``ray`` extra)."""

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="the ray extra is not installed")

from batch_helpers import assert_batches_identical, requests_for  # noqa: E402

from fbl_drake.checks import ConfigError  # noqa: E402
from fbl_drake.experiments.config import load_config  # noqa: E402
from fbl_drake.learning.make_rollout_worker import make_rollout_worker  # noqa: E402
from fbl_drake.learning.ray_worker import RayRolloutWorker, _check_reachable  # noqa: E402
from fbl_drake.learning.sharded_rollout_worker import (  # noqa: E402
    RolloutWorkerError,
    WorkerLostWarning,
)

OPTIONS = {"state_bound": 10.0, "divergence_penalty": 1e-3}  # as in test_process_worker.py


@pytest.fixture(scope="module")
def local_ray():
    """A local Ray instance for this module only."""
    assert not ray.is_initialized()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    # Logical CPUs: room for every test's actors at once (module fixtures stay up).
    ray.init(num_cpus=8, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


# The paper's RBFs, pinned: the divergence cases here were chosen for them.
PROBLEM_OVERRIDES = ["basis=rbf", "basis.num_functions=10", "seed=3"]


@pytest.fixture(scope="module")
def actors(local_ray, problem):
    worker = RayRolloutWorker(problem, 2, **OPTIONS)
    yield worker
    worker.close()


def running(pids) -> list[int]:
    alive = []
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except FileNotFoundError:
            continue
        if state not in ("Z", "X"):
            alive.append(pid)
    return alive


def test_actors_give_the_serial_batch_with_a_diverging_rollout(problem, actors):
    theta = np.full(problem.parameterization.num_parameters, 30.0)
    requests = requests_for(problem, seed=0, num_rollouts=9)
    batch = actors.collect(theta, requests)
    assert batch.diverged.any() and not batch.diverged.all()
    assert_batches_identical(
        batch, problem.make_worker("learned", **OPTIONS).collect(theta, requests)
    )
    calm = requests_for(problem, seed=4, num_rollouts=1, noise_std=0.3)
    assert_batches_identical(
        actors.collect(None, calm), problem.make_worker("learned", **OPTIONS).collect(None, calm)
    )


def test_an_error_in_an_actor_keeps_its_type(problem, actors):
    with pytest.raises(ValueError, match="theta"):
        actors.collect(np.zeros(3), requests_for(problem, seed=0, num_rollouts=4))
    assert actors.num_workers == 2
    requests = requests_for(problem, seed=1, num_rollouts=3)
    assert actors.collect(None, requests).num_rollouts == 3


def test_a_killed_actor_is_reported_and_its_shard_rerun(local_ray, problem):
    requests = requests_for(problem, seed=0, num_rollouts=9)
    theta = np.full(problem.parameterization.num_parameters, 30.0)
    serial = problem.make_worker("learned", **OPTIONS).collect(theta, requests)
    with make_rollout_worker(problem, "ray", 2, **OPTIONS) as worker:
        pids = worker.pids
        worker.kill_actor(0)
        with pytest.warns(WorkerLostWarning, match="Ray actor 0"):
            batch = worker.collect(theta, requests)
        assert worker.num_workers == 1
        assert_batches_identical(batch, serial)
        worker.kill_actor(1)
        with pytest.warns(WorkerLostWarning), pytest.raises(RolloutWorkerError, match="every"):
            worker.collect(theta, requests)
    deadline = time.monotonic() + 30.0
    while running(pids) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert running(pids) == [], "actor processes outlived close()"
    with pytest.raises(RolloutWorkerError, match="closed"):
        worker.collect(theta, requests)


@pytest.mark.slow  # two whole runs; the actors' batches equal the serial ones above
def test_train_on_ray_prints_the_serial_run(local_ray, tmp_path):
    from test_workers_config import SMALL, figures_of, metrics_of, train

    serial, ray_run = tmp_path / "serial", tmp_path / "ray"
    code, serial_stdout, stderr = train(serial, *SMALL)
    assert code == 0, stderr
    code, ray_stdout, stderr = train(ray_run, "--backend", "ray", "--workers", "2", *SMALL)
    assert code == 0, stderr
    assert load_config(ray_run / "config.yaml").workers.backend == "ray"
    assert figures_of(ray_stdout) == figures_of(serial_stdout)
    assert metrics_of(ray_run) == metrics_of(serial)
    assert ray.is_initialized(), "a Ray instance the worker did not start is left running"


class _Stop(Exception):
    pass


@pytest.mark.parametrize(
    ("given", "environment", "expected"),
    [
        (None, "ray://{listening}", "ray://{listening}"),  # as ray.init: RAY_ADDRESS
        ("auto", "ray://{listening}", "auto"),  # an address given wins
        (None, None, "local"),  # neither: a new local instance
    ],
)
def test_the_address_comes_from_the_argument_then_ray_address(
    problem, monkeypatch, given, environment, expected
):
    calls = []

    def fake_init(**options):
        calls.append(options)
        raise _Stop

    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", fake_init)
    # A port that accepts connections: the worker's check before ray.init passes.
    with socket.create_server(("127.0.0.1", 0)) as listener:
        listening = f"127.0.0.1:{listener.getsockname()[1]}"
        if environment is None:
            monkeypatch.delenv("RAY_ADDRESS", raising=False)
        else:
            monkeypatch.setenv("RAY_ADDRESS", environment.format(listening=listening))
        with pytest.raises(_Stop):
            RayRolloutWorker(problem, 2, address=given)
    assert calls[0]["address"] == expected.format(listening=listening)
    assert ("num_cpus" in calls[0]) == (expected == "local")  # a cluster keeps its own


def unreachable_cluster_run(tmp_path, address: str) -> tuple[subprocess.CompletedProcess, float]:
    """``train --backend ray`` at ``address`` as a user runs it, with a Ray token (where
    Ray has one, an unanswered ``ray.init`` retries for minutes): (the run, its seconds)."""
    env = {**os.environ, "RAY_AUTH_TOKEN": "0123456789abcdef0123456789abcdef"}
    start = time.monotonic()
    result = subprocess.run(
        [sys.executable, "-m", "fbl_drake", "train", "double-pendulum", "--backend", "ray",
         "--workers", "2", "-o", f"workers.ray_address={address}", "--epochs", "1",
         "--output", str(tmp_path / "run"), "--no-progress", "--no-render"],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    return result, time.monotonic() - start


def assert_one_line_error(result: subprocess.CompletedProcess, address: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith(f"error: no Ray cluster answers at {address} (workers.ray_address)")


def test_an_unreachable_cluster_is_one_line_and_exit_2_at_once(tmp_path):
    result, seconds = unreachable_cluster_run(tmp_path, "127.0.0.1:1")  # nothing listens
    assert_one_line_error(result, "127.0.0.1:1")
    assert "Connection refused" in result.stderr and "ray start --head" in result.stderr
    assert seconds < 60
    assert not (tmp_path / "run").exists(), "nothing is written when the backend cannot start"


@pytest.mark.slow  # one connection attempt of ray.init: about 45 s
def test_a_port_that_is_not_a_ray_cluster_is_exit_2_within_a_minute(tmp_path):
    with socket.create_server(("127.0.0.1", 0)) as listener:  # accepts, speaks no Ray
        address = f"127.0.0.1:{listener.getsockname()[1]}"
        result, seconds = unreachable_cluster_run(tmp_path, address)
    assert result.returncode == 2, result.stderr
    # Ray's own warnings of its one attempt may come first; the error is the last line.
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: Ray could not connect to a cluster at {address} (workers.")
    assert seconds < 60


def test_an_address_that_does_not_resolve_or_answer_is_a_config_error():
    # The check before ray.init (the worker skips it where Ray is running already, as the
    # module's local instance may be).
    with pytest.raises(ConfigError, match=r"at ray://no-such-host\.invalid:10001 .*not known"):
        _check_reachable("ray://no-such-host.invalid:10001", 1.0)
    with pytest.raises(ConfigError, match=r"at 127\.0\.0\.1:1 .*Connection refused"):
        _check_reachable("127.0.0.1:1", 1.0)
    with socket.create_server(("127.0.0.1", 0)) as listener:
        _check_reachable(f"127.0.0.1:{listener.getsockname()[1]}", 1.0)  # answers: no error
    _check_reachable("auto", 1.0)  # Ray's to resolve
