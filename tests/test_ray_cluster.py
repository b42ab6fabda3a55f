"""Training on an existing Ray cluster given its address (the ``ray`` extra): the test
starts a Ray head node the way a user does (``ray start --head``), trains on it through
the command line, and stops it."""

import os
import socket
import subprocess
import sys
import time

import pytest
from process_tree import descendants

ray = pytest.importorskip("ray", reason="the ray extra is not installed")

from fbl_drake.experiments.config import load_config  # noqa: E402

#: The ``ray`` command of this interpreter's Ray (the console script may not be on PATH).
RAY = [sys.executable, "-m", "ray.scripts.scripts"]
START_S = 120.0


def token_auth() -> bool:
    """Whether this Ray has token authentication (and its ``ray get-auth-token``)."""
    try:
        from ray._raylet import AuthenticationTokenLoader  # noqa: F401
    except ImportError:
        return False
    return True


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A one-node Ray cluster of 2 CPUs, started by ``ray start --head --block`` in its own
    process group and stopped (with every process it started) at the end."""
    assert not ray.is_initialized()
    port = free_port()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    folder = tmp_path_factory.mktemp("ray-head")
    log = folder / "head.log"
    if token_auth():
        # Ray >= 2.61 starts a head node with token authentication and asks for the token
        # first: made once in ~/.ray/auth_token (kept if there is one, which is what a bare
        # ``ray.init()`` also uses), read by the head and by the run that connects.
        made = subprocess.run([*RAY, "get-auth-token", "--generate"], capture_output=True, env=env)
        assert made.returncode == 0, made.stderr.decode()
    with log.open("w") as out:
        head = subprocess.Popen(
            [*RAY, "start", "--head", "--block", f"--port={port}", "--num-cpus=2"]
            + ["--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={folder}"],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
    address = f"127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + START_S
        while True:
            assert head.poll() is None, log.read_text()
            status = subprocess.run(
                [*RAY, "status", f"--address={address}"], capture_output=True, env=env
            )
            if status.returncode == 0:
                break
            assert time.monotonic() < deadline, f"no Ray head at {address}:\n{log.read_text()}"
            time.sleep(1.0)
        yield address, head, folder / "session_latest" / "logs"
    finally:
        head.terminate()  # --block: stops the node's processes, then exits
        try:
            head.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, 9)
            head.wait()


@pytest.mark.slow  # a cluster of its own (`ray start --head`) and two runs; local Ray: test_ray_worker
def test_train_on_an_existing_cluster_prints_the_serial_run(cluster, tmp_path):
    from test_workers_config import SMALL, figures_of, metrics_of, train

    address, head, logs = cluster
    serial, on_cluster = tmp_path / "serial", tmp_path / "cluster"
    code, serial_stdout, stderr = train(serial, *SMALL)
    assert code == 0, stderr
    before = set(descendants(os.getpid()))
    code, cluster_stdout, stderr = train(
        on_cluster, "--backend", "ray", "--workers", "2", "-o", f"workers.ray_address={address}",
        *SMALL,
    )  # fmt: skip
    assert code == 0, stderr
    assert load_config(on_cluster / "config.yaml").workers.ray_address == address
    assert figures_of(cluster_stdout) == figures_of(serial_stdout)
    assert metrics_of(on_cluster) == metrics_of(serial)
    # The run connected and disconnected: no Ray of its own left here, the cluster still up.
    assert not ray.is_initialized()
    assert list(logs.glob("python-core-driver-*.log")), "the run did not connect to the cluster"
    assert head.poll() is None, "closing the worker stopped the user's cluster"
    status = subprocess.run([*RAY, "status", f"--address={address}"], capture_output=True)
    assert status.returncode == 0, status.stderr
    # The cluster's own processes (its raylet keeps a pool of workers, and stops a finished
    # job's workers in its own time) are below the head; anything else new is the run's.
    left = set(descendants(os.getpid())) - before - set(descendants(head.pid))
    assert left == set(), "the run left processes of its own"
