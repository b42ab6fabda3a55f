"""Malformed statuses between a stand-in's real ones while a learner collects from it: the
learner neither crashes nor learns from any, and counts every one by kind (three real
processes on an LCM URL of their own: the stand-in, the learner, this test's fuzzer)."""

import json
import subprocess
import sys

import numpy as np
from lcm_helpers import ROOT, running_stand_in, wait_until

from fbl_drake.robot.status_fuzzer import FUZZ_KINDS, StatusFuzzer, learned_from_fuzz, split_log
from fbl_drake.robot.transition_log import read_transitions

#: The reduced count of the default suite (``bench/robot.py --boundary`` sends 10,000).
FUZZ_COUNT = 900


def test_no_malformed_status_crashes_the_learner_or_reaches_what_it_learns(tmp_path):
    run = tmp_path / "run"
    with running_stand_in("--realtime-rate", "2") as stand_in:
        learner = subprocess.Popen(
            [sys.executable, "-m", "fbl_drake", "train", "arm", "--learner", "least-squares",
             "--backend", "robot", "--lcm", stand_in.url, "--output", str(run), "--no-progress",
             "--no-render", "-o", "learner.rounds=1", "-o", "learner.rollouts_per_round=200",
             "-o", "basis.degree=1"],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        fuzzer = None
        try:
            log = run / "transitions" / "transitions.f64"
            wait_until(lambda: (log.exists() and log.stat().st_size > 0)
                       or learner.poll() is not None, what="the learner's first transition")  # fmt: skip
            # Listening from now on: every real status the fuzzer copies, the learner heard.
            fuzzer = StatusFuzzer(stand_in.url, "IIWA_STATUS", FUZZ_COUNT, np.random.default_rng(0))
            fuzzer.start()
            wait_until(lambda: fuzzer.done or learner.poll() is not None, what="the fuzzing")
            _, err = learner.communicate(timeout=120)
        finally:
            if fuzzer is not None:
                fuzzer.stop()
            learner.kill()
    assert learner.returncode == 0, err[-3000:]
    assert sum(fuzzer.kinds.values()) == FUZZ_COUNT
    robot, fuzz, heard = split_log(run / "lcm.log", "IIWA_STATUS", fuzzer.sent)
    malformed = set(FUZZ_KINDS) - {"duplicated", "reordered"}  # those are the robot's bytes
    assert set(fuzz) == malformed, fuzz  # every kind reached the learner
    metrics = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    evaluation = json.loads((run / "evaluation.json").read_text())
    # Each of the robot's statuses was believed once (all but the first clock_resync - 1,
    # heard before the clock was: the fuzzing began after the first transition), and
    # nothing else: every other message heard was refused.
    assert metrics["statuses"] == len(robot) - (5 - 1)
    assert metrics["refused_messages"] == heard - len(robot) >= sum(fuzz.values())
    assert evaluation["refused_messages"] == metrics["refused_messages"]
    assert metrics["refused_undecodable"] >= fuzz["truncated"]
    assert metrics["refused_time_jump"] >= fuzz["far-future"]
    assert metrics["refused_stale"] >= fuzzer.kinds["duplicated"] // 2
    for kind in ("size", "non_finite", "position", "rate", "torque"):
        assert metrics[f"refused_{kind}"] > 0, kind
    assert metrics["clock_resyncs"] == 0 and metrics["transitions"] == 200
    assert learned_from_fuzz(read_transitions(run / "transitions"), robot) == 0
