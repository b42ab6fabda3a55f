"""Several robots, one learner: two stand-in robots, each a real process on an LCM URL of
its own, feeding one ``train arm --backend robot`` (``--lcm`` repeated): one transition
log, one fit whose proposals every robot takes, and a robot killed mid-batch whose shard
runs on the other."""

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from lcm_helpers import ROOT, StandIn, running_stand_in, unique_lcm_url, wait_until

from fbl_drake.experiments.config import SYSTEMS, apply_overrides
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.robot.transition_log import read_transitions

#: The stand-ins run at this multiple of real time in these tests.
RATE = "3"
ROLLOUTS = 600


def _learner(run: Path, urls: list[str], *overrides: str) -> subprocess.Popen:
    """``train arm --backend robot`` (least squares, one round of ``ROLLOUTS``, a degree-1
    basis, a proposal every 150 transitions) on every bus of ``urls``."""
    args = [sys.executable, "-m", "fbl_drake", "train", "arm", "--learner", "least-squares",
            "--backend", "robot", *(a for url in urls for a in ("--lcm", url)),
            "--output", str(run), "--no-progress", "--no-render"]  # fmt: skip
    for override in ("learner.rounds=1", f"learner.rollouts_per_round={ROLLOUTS}",
                     "basis.degree=1", "robot.update_every=150", "robot.update_holdout=30",
                     "robot.design_candidates=4", *overrides):  # fmt: skip
        args += ["-o", override]
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip


def _finish(process: subprocess.Popen, timeout: float = 180) -> tuple[int, str, str]:
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        out, err = process.communicate()
    return process.returncode, out, err


def _corrections(log: dict[str, np.ndarray]) -> np.ndarray:
    """Each logged command's largest departure from the nominal law (the correction)."""
    config = apply_overrides(SYSTEMS["arm"].defaults(LeastSquaresConfig), ["basis.degree=1"])
    nominal = build_problem(config).make_controller("nominal")
    return np.array([
        np.abs(u_hat - nominal.CalcControl(x, v)).max()
        for x, v, u_hat in zip(log["x"], log["v"], log["u_hat"], strict=True)
    ])  # fmt: skip


def test_two_robots_feed_one_log_and_one_fit_whose_laws_both_take(tmp_path):
    """Each robot collects its half of the round (a batch of its own in the log, its own
    LCM log); the fit's proposals count every robot's transitions, and once the first is
    taken both robots' commands carry its correction.

    150 transitions cover little, so the coverage trust would blend the corrections to ~0:
    it is off here, and the correction is bounded to 0.3 x the input scale instead, so a
    law fitted to 150 transitions moves the commands without flinging an arm into a safety
    stop (it did once, at full bound)."""
    run = tmp_path / "run"
    with (
        running_stand_in("--realtime-rate", RATE) as first,
        running_stand_in("--realtime-rate", RATE) as second,
    ):
        code, out, err = _finish(_learner(run, [first.url, second.url],
                                          "robot.trust_coverage=false",
                                          "robot.max_correction=0.3"))  # fmt: skip
    assert code == 0, err
    log = read_transitions(run / "transitions")
    assert sorted(np.unique(log["batch"]).tolist()) == [0, 1]
    halves = [log["batch"] == b for b in (0, 1)]
    assert [int(h.sum()) for h in halves] == [ROLLOUTS // 2] * 2
    assert (run / "lcm.log").stat().st_size > 0 and (run / "lcm-robot1.log").stat().st_size > 0
    rows = [json.loads(line) for line in (run / "online.jsonl").read_text().splitlines()]
    assert [r["transitions"] for r in rows] == [150, 300, 450, 600]  # both robots' rows
    assert rows[0]["accepted"]
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").open()][-1]
    assert metrics["robots"] == 2 and metrics["online_updates"] == 4
    assert metrics["robot0_commands"] >= ROLLOUTS // 2 <= metrics["robot1_commands"]
    # Both robots' commands: the nominal law's until the first proposal (at 150 of both
    # robots' transitions, about 75 of each) reached their loops, then its correction.
    corrections = _corrections(log)
    for half in halves:
        first_corrected = int(np.argmax(corrections[half] > 1e-6))
        assert 10 < first_corrected <= 150, first_corrected
        assert corrections[half][:first_corrected].max() < 1e-9
    # Each proposal is noted once, by whichever robot's loop took it from the fit (which
    # one is the threads' timing), under that robot's name and URL.
    noted = re.findall(r"robot [01] \(udpm://[^)]*\): update at (\d+) transitions", err)
    assert sorted(int(n) for n in noted) == [150, 300, 450, 600], err


@pytest.mark.slow  # about 25 s: the default run keeps the fleet's other test
def test_a_robot_lost_mid_batch_leaves_its_shard_to_the_other(tmp_path):
    """The second stand-in is killed after some transitions: the learner says that robot
    is lost, the first robot continues its shard after the rows it logged, and the round
    ends with every rollout collected once."""
    run = tmp_path / "run"
    with running_stand_in("--realtime-rate", RATE) as first:
        second = StandIn(unique_lcm_url(), "--realtime-rate", RATE)
        try:
            second.wait_for_line("stand-in arm on ")
            learner = _learner(run, [first.url, second.url], "robot.status_wait_s=0.5",
                               "robot.status_timeout_s=2.0")  # fmt: skip
            path = run / "transitions" / "transitions.f64"
            wait_until(lambda: (path.exists() and path.stat().st_size > 8 * 56 * 100)
                       or learner.poll() is not None, what="100 logged transitions")  # fmt: skip
            assert learner.poll() is None, learner.communicate()[1]
            second.process.send_signal(signal.SIGKILL)
            code, out, err = _finish(learner)
        finally:
            second.stop()
    assert code == 0, err
    assert "robot 1 is lost: no status from the robot" in err
    assert "its rollouts run again on the 1 remaining robots" in err
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").open()][-1]
    assert metrics["robots"] == 1
    # The shard is the same batch of the log: the first robot continues it after the rows
    # the lost one logged, so none is collected twice.
    assert "resumed a batch: " in err
    log = read_transitions(run / "transitions")
    assert metrics["transitions"] == ROLLOUTS == len(log["row"])
    assert sorted(np.unique(log["batch"]).tolist()) == [0, 1]
