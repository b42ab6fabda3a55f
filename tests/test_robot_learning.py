"""Learning on a robot over LCM: the learner against the stand-in robot, two real processes
on an LCM URL of their own (docs/robot.md): a short learning run, the learner killed and
resumed with nothing lost, the robot killed mid-epoch, malformed statuses refused, a law
that runs the wrist away losing that joint's correction alone."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import lcm
import numpy as np
import pytest
from drake import lcmt_iiwa_status
from lcm_helpers import ROOT, running_stand_in, wait_until
from process_tree import descendants

from fbl_drake.experiments.config import SYSTEMS, apply_overrides
from fbl_drake.experiments.train_job import build_problem, run_training
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.robot.transition_log import read_transitions

#: The stand-in runs at this multiple of real time in these tests.
RATE = "5"
#: Numbers in one arm transition record: batch, row, step, time, valid, x, v, u_hat, u, x_next, loss.
RECORD_WIDTH = 5 + 14 + 7 + 7 + 7 + 14 + 1
RECORD_FIELDS = ("x", "v", "u_hat", "u", "x_next", "loss")


def _records(run: Path) -> int:
    path = run / "transitions" / "transitions.f64"
    return path.stat().st_size // (8 * RECORD_WIDTH) if path.exists() else 0


def _learner(run: Path, url: str, *overrides: str, resume: bool = False) -> subprocess.Popen:
    """``python -m fbl_drake train arm --backend robot`` (least squares, one round) as a
    subprocess writing to ``run``."""
    args = [sys.executable, "-m", "fbl_drake", "train", "arm", "--learner", "least-squares",
            "--backend", "robot", "--lcm", url, "--output", str(run), "--no-progress",
            "--no-render", "-o", "learner.rounds=1", *(a for o in overrides for a in ("-o", o))]  # fmt: skip
    if resume:
        args.append("--resume")
    return subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip


def _finish(process: subprocess.Popen, timeout: float = 120) -> tuple[int, str]:
    try:
        _, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        _, err = process.communicate()
    return process.returncode, err


def test_a_short_learning_run_learns_from_what_it_logged(tmp_path):
    """Two epochs of PPO against the stand-in; every transition learned from is in the
    log, bit for bit, and the LCM log holds the traffic."""
    batches = []
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        config = apply_overrides(
            SYSTEMS["arm"].defaults(),
            ["learner.epochs=2", "learner.rollouts_per_epoch=40", "workers.backend=robot",
             f"robot.lcm_url={stand_in.url}"],
        )  # fmt: skip
        result = run_training(
            config, tmp_path / "run", progress=False, render=False, log=lambda _: None,
            callback=lambda learner, _: batches.append(learner.last_batch),
        )  # fmt: skip
    summary = result.summary()
    assert summary["transitions"] == 80 and summary["refused_messages"] == 0
    assert summary["commands"] == 80 and summary["statuses"] >= 80 * 10  # every 5 ms
    log = read_transitions(tmp_path / "run" / "transitions")
    assert len(log["row"]) == 80
    for number, batch in enumerate(batches):
        mine = log["batch"] == number
        assert list(log["row"][mine]) == list(range(40))
        for name in RECORD_FIELDS:
            logged = log[name][mine]
            learned = batch.x[:, 1] if name == "x_next" else getattr(batch, name)[:, 0]
            if name == "x":
                learned = batch.x[:, 0]
            np.testing.assert_array_equal(logged, learned)
    # Consecutive steps of the robot's own motion: each ends where the next begins.
    np.testing.assert_array_equal(log["x_next"][:39], log["x"][1:40])
    assert not np.array_equal(batches[0].u_hat, batches[1].u_hat)
    metrics = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").open()]
    assert [m["epoch"] for m in metrics] == [1, 2] and metrics[1]["commands"] == 80
    channels = [event.channel for event in lcm.EventLog(str(tmp_path / "run" / "lcm.log"))]
    assert channels.count("IIWA_COMMAND") == 80
    assert channels.count("IIWA_STATUS") >= 80 * 10


def test_a_killed_learner_resumes_with_nothing_lost(tmp_path):
    run = tmp_path / "run"
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        learner = _learner(run, stand_in.url, "learner.rollouts_per_round=300")
        try:
            wait_until(lambda: _records(run) >= 60 or learner.poll() is not None,
                       what="60 logged transitions")  # fmt: skip
            assert learner.poll() is None, learner.communicate()[1]
            below = descendants(learner.pid)
            learner.send_signal(signal.SIGKILL)
            learner.wait(30)
        finally:
            learner.kill()
        assert [pid for pid in below if Path(f"/proc/{pid}").exists()] == []
        stand_in.wait_for_line("watchdog: no command for")  # the stand-in holds the arm
        before = read_transitions(run / "transitions")
        kept = len(before["row"])
        assert kept >= 60 and not (run / "checkpoint.pt").exists()
        code, err = _finish(_learner(run, stand_in.url, "learner.rollouts_per_round=300",
                                     resume=True))  # fmt: skip
    assert code == 0, err
    assert f"resumed a batch: {kept} transitions of it were already logged" in err
    after = read_transitions(run / "transitions")
    assert list(after["row"]) == list(range(300))  # the kept rows first, then the rest
    for name in RECORD_FIELDS:
        np.testing.assert_array_equal(after[name][:kept], before[name])
    evaluation = json.loads((run / "evaluation.json").read_text())
    assert evaluation["transitions"] == 300


def test_a_killed_robot_stops_the_learner_cleanly_with_its_transitions_kept(tmp_path):
    run = tmp_path / "run"
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        learner = _learner(run, stand_in.url, "learner.rollouts_per_round=2000",
                           "robot.status_wait_s=0.5", "robot.status_timeout_s=3.0")  # fmt: skip
        try:
            wait_until(lambda: _records(run) >= 30 or learner.poll() is not None,
                       what="30 logged transitions")  # fmt: skip
            assert learner.poll() is None, learner.communicate()[1]
            stand_in.process.send_signal(signal.SIGKILL)
            started = time.monotonic()
            code, err = _finish(learner)
        finally:
            learner.kill()
    assert code == 4, err
    assert time.monotonic() - started < 30
    assert "waiting for the robot: no status on IIWA_STATUS" in err
    assert "robot: no status from the robot on IIWA_STATUS" in err
    assert "the transitions collected are kept in the run folder" in err
    kept = read_transitions(run / "transitions")
    assert len(kept["row"]) >= 30 and np.all(np.isfinite(kept["x_next"]))


def _bad_status(kind: str) -> bytes:
    message = lcmt_iiwa_status()
    joints = 6 if kind == "joints" else 7
    message.utime, message.num_joints = (1 if kind == "stale" else 10**12), joints
    value = float("nan") if kind == "nan" else 0.0
    for name in ("joint_position_measured", "joint_velocity_estimated", "joint_position_commanded",
                 "joint_position_ipo", "joint_torque_measured", "joint_torque_commanded",
                 "joint_torque_external"):  # fmt: skip
        setattr(message, name, [value] * joints)
    return message.encode()


def test_malformed_statuses_are_refused_named_and_counted(tmp_path):
    run = tmp_path / "run"
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        learner = _learner(run, stand_in.url, "learner.rollouts_per_round=200")
        try:
            wait_until(lambda: _records(run) >= 20 or learner.poll() is not None,
                       what="20 logged transitions")  # fmt: skip
            bus = lcm.LCM(stand_in.url)
            for kind in ("joints", "nan", "stale"):
                bus.publish("IIWA_STATUS", _bad_status(kind))
            code, err = _finish(learner)
        finally:
            learner.kill()
    assert code == 0, err
    assert "refused a status message (size): status num_joints is 6, expected 7" in err
    assert "(non-finite): status joint_position_measured[0] is nan, expected finite" in err
    assert "(stale): status time 0.000001 s is not after the last accepted one" in err
    metrics = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    assert metrics["refused_messages"] == 3 and metrics["transitions"] == 200
    assert metrics["refused_size"] == metrics["refused_non_finite"] == 1
    assert metrics["refused_stale"] == 1
    # The visited Gram matrix, live: 200 transitions cannot span 1,968 functions.
    assert 0 < metrics["visited_rank"] <= 200
    assert metrics["visited_rank"] + metrics["visited_rank_deficit"] == 1968
    assert metrics["visited_lambda_min"] > 0 and metrics["visited_condition"] >= 1
    assert (run / "figures" / "coverage.png").read_bytes().startswith(b"\x89PNG")


@pytest.mark.parametrize(
    "override, message",
    [
        ("workers.num_workers=2", "workers.backend=robot drives one robot"),
        ("robot.lcm_url=nowhere", "robot.lcm_url must be an LCM URL"),
        ("robot.update_holdout=1000", r"robot.update_holdout \(1000\) must be less than"),
        ("robot.update_every=0", "robot.motion=designed chooses segments by the Gram"),
    ],
)
def test_bad_robot_settings_are_refused_before_anything_starts(tmp_path, override, message):
    config = SYSTEMS["arm"].defaults(LeastSquaresConfig)
    with pytest.raises(ValueError, match=message):
        overrides = ["workers.backend=robot", "robot.motion=designed", override]
        apply_overrides(config, overrides).validate()
    double = SYSTEMS["double-pendulum"].defaults()
    with pytest.raises(ValueError, match="speaks Drake's iiwa protocol for seven-joint arms"):
        apply_overrides(double, ["workers.backend=robot"]).validate()


def test_a_round_starts_inside_x_after_the_arm_was_left_outside(tmp_path):
    """A client pushes the shoulder out of X and lets the watchdog hold it there (as after
    a safety stop); the learner brings it back with the nominal law before it collects."""
    from lcm_helpers import ArmClient

    run = tmp_path / "run"
    config = SYSTEMS["arm"].defaults(LeastSquaresConfig)
    box = build_problem(config).state_box
    low, high = np.asarray(box.low), np.asarray(box.high)
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        client = ArmClient(stand_in.url)
        client.wait(lambda: client.statuses, "a first status")
        push = [15.0, 0, 0, 0, 0, 0, 0]  # about the vertical axis: no gravity to fight
        client.answer(push, lambda: client.statuses[-1].joint_position_measured[0] > high[0] + 0.3,
                      "the shoulder 0.3 rad past X")  # fmt: skip
        stand_in.wait_for_line("watchdog: no command for")
        code, err = _finish(_learner(run, stand_in.url, "learner.rollouts_per_round=40"))
    assert code == 0, err
    assert "brought the arm back into X with the nominal law in" in err
    first = read_transitions(run / "transitions")["x"][0]
    assert low[0] <= first[0] <= high[0], (first[0], low[0], high[0])
    metrics = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    assert metrics["return_to_x_s"] > 0 and metrics["fallback_steps"] == 0


def test_a_law_that_runs_the_wrist_away_loses_the_wrists_correction_alone():
    """Over LCM against the stand-in: a law whose correction pushes the wrist's last joint
    out of X (a constant 0.3 N m on it) has that joint's correction taken away from the
    command after it is beyond X + robot.fallback_margin, to the batch's end (no fit: no
    proposal to end it); the shoulder keeps its own (a constant 0.5 N m); no stop."""
    from lcm_helpers import running_stand_in

    from fbl_drake.learning.rollout_requests import RolloutRequests
    from fbl_drake.robot.robot_config import RobotConfig
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    parameterization, m = problem.parameterization, problem.num_inputs
    assert not parameterization.basis.exponents[0].any()  # phi_0 = 1: a constant correction
    theta = np.zeros((m, parameterization.num_design))
    theta[0, 0], theta[6, 0] = 0.5, 0.3
    R, N = 4, 25
    requests = RolloutRequests(np.zeros((R, 14)), np.zeros((R, N, m)), np.zeros((R, N, m)))
    said = []
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        config = RobotConfig(lcm_url=stand_in.url, motion="min-jerk", update_every=0,
                             log_lcm=False)  # fmt: skip
        worker = RobotRolloutWorker(problem, config, log=said.append)
        try:
            batch = worker.collect(theta.ravel(), requests)
        finally:
            worker.close()
    told = [line for line in said if line.startswith("fallback: ")]
    assert len(told) == 1 and told[0].startswith("fallback: joint 7 is at "), said
    assert "until the end of this batch" in told[0]
    nominal = problem.make_controller("nominal")
    high = problem.state_box.high[6] + config.fallback_margin
    x, v, u_hat = (a.reshape(R * N, -1) for a in (batch.x[:, :-1], batch.v, batch.u_hat))
    out = np.flatnonzero(x[:, 6] > high)  # the statuses the fallback answered
    assert out.size and worker.fallback_steps == R * N - out[0], (out, worker.fallback_steps)
    for k in range(R * N):
        correction = u_hat[k] - nominal.CalcControl(x[k], v[k])
        np.testing.assert_allclose(correction[0], 0.5, atol=1e-9)  # the shoulder keeps it
        np.testing.assert_allclose(correction[6], 0.3 if k < out[0] else 0.0, atol=1e-9)
        np.testing.assert_allclose(correction[1:6], 0.0, atol=1e-9)


def test_a_driver_that_restarts_resynchronises_the_clock_and_the_run_says_so(tmp_path):
    """The stand-in killed after 10 s of robot time and started again on the same bus,
    its clock back at zero: the learner waits, believes the new clock once five statuses
    agree, says so, and collects on from where the arm is."""
    from lcm_helpers import StandIn, unique_lcm_url

    run, url = tmp_path / "run", unique_lcm_url()
    first = StandIn(url, "--realtime-rate", RATE)
    second = None
    try:
        first.wait_for_line("stand-in arm on ")
        learner = _learner(run, url, "learner.rollouts_per_round=240", "basis.degree=1",
                           "robot.status_timeout_s=60")  # fmt: skip
        try:  # a restart to zero is told from a replay once the clock is 10 s on
            wait_until(lambda: _records(run) >= 205 or learner.poll() is not None,
                       what="205 logged transitions")  # fmt: skip
            first.stop(signal.SIGKILL)
            second = StandIn(url, "--realtime-rate", RATE)
            code, err = _finish(learner, timeout=180)
        finally:
            learner.kill()
    finally:
        for stand_in in (first, second):
            if stand_in is not None:
                stand_in.stop()
    assert code == 0, err[-3000:]
    assert "re-synchronised (a driver that restarted?)" in err
    log = read_transitions(run / "transitions")
    lost = int((~log["valid"]).sum())  # the step across the gap is not dt long
    assert len(log["row"]) == 240 and lost >= 1
    metrics = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
    assert metrics["clock_resyncs"] == 1 and metrics["transitions"] == 240 - lost


def test_the_law_changes_while_the_arm_moves_along_the_designed_motion(tmp_path):
    """One round of 600 transitions, a proposal every 150: each is judged on the most
    recent 30, the law in use changes mid-batch (the commands' corrections are zero until
    the first proposal taken, then not), the motion's segments are chosen by the design,
    and the run writes online.jsonl and its figure.

    150 transitions cover little, so the coverage trust would blend every correction to
    ~0: it is off here, and the correction is bounded to 0.3 x the input scale instead, so
    that a law fitted to 150 transitions (held-out rms in the hundreds, measured) moves
    the commands without flinging the arm into a safety stop."""
    run = tmp_path / "run"
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        code, err = _finish(_learner(
            run, stand_in.url, "learner.rollouts_per_round=600", "basis.degree=1",
            "robot.motion=designed", "robot.update_every=150", "robot.update_holdout=30",
            "robot.design_candidates=4", "robot.target_period=1.0",
            "robot.trust_coverage=false", "robot.max_correction=0.3",
        ))  # fmt: skip
    assert code == 0, err
    rows = [json.loads(line) for line in (run / "online.jsonl").read_text().splitlines()]
    assert [r["transitions"] for r in rows] == [150, 300, 450, 600]
    assert all(r["holdout"] == 30 for r in rows) and rows[0]["accepted"]
    assert rows[0]["candidate_rms"] < rows[0]["current_rms"]
    assert "update at 150 transitions: held-out rms" in err
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").open()][-1]
    assert metrics["online_updates"] == 4
    assert metrics["online_updates_taken"] == sum(r["accepted"] for r in rows)
    assert metrics["designed_segments"] >= 1
    assert metrics["designed_segments"] + metrics["designed_misses"] >= 3
    # The commands: the nominal law's until the first proposal taken reached the loop,
    # then the proposal's correction.
    log = read_transitions(run / "transitions")
    problem = build_problem(
        apply_overrides(SYSTEMS["arm"].defaults(LeastSquaresConfig), ["basis.degree=1"])
    )
    nominal = problem.make_controller("nominal")
    corrections = np.array([
        np.abs(u_hat - nominal.CalcControl(x, v)).max()
        for x, v, u_hat in zip(log["x"], log["v"], log["u_hat"], strict=True)
    ])  # fmt: skip
    assert corrections[:150].max() < 1e-9 and corrections[150:].max() > 1e-6
    assert (run / "figures" / "online.png").read_bytes().startswith(b"\x89PNG")


def test_collection_stops_on_a_coverage_certificate(tmp_path):
    """With robot.coverage_target, the first proposal whose Gram matrix has full rank
    and a condition within the target ends collection and training, whatever the count
    asked for."""
    run = tmp_path / "run"
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        code, err = _finish(_learner(
            run, stand_in.url, "learner.rollouts_per_round=900", "basis.degree=1",
            "learner.rounds=3", "robot.update_every=150", "robot.update_holdout=30",
            "robot.coverage_target=1e14",
        ))  # fmt: skip
    assert code == 0, err
    rows = [json.loads(line) for line in (run / "online.jsonl").read_text().splitlines()]
    certified = [
        r for r in rows if r["visited_rank_deficit"] == 0 and r["visited_condition"] <= 1e14
    ]
    assert certified and certified[0] is rows[-1]
    stopped_at = rows[-1]["transitions"]
    assert f"coverage certificate after {stopped_at} transitions" in err
    assert _records(run) < 900  # the rest of the round was not collected
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").open()]
    # The steps taken while the certifying proposal was computed were collected too.
    assert len(metrics) == 1 and stopped_at <= metrics[0]["transitions"] < 450
