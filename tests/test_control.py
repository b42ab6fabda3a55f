"""``fbl_drake control`` against a robot in another process, over LCM.

Until the stand-in robot (``python -m fbl_drake robot arm``) is on main, the robot is a
small fake written here, run as this file (``python tests/test_control.py URL ...``): it
simulates the run's ArmPlant with a Simulator, publishes ``lcmt_iiwa_status`` every 5 ms
of its time and applies the latest ``lcmt_iiwa_command``'s torques. To be fast and
repeatable it waits (a little) for the command that answers a control-period status
before it simulates on: the controller is never late, so the run is the in-process
tracking run's, up to when the torque takes effect.
"""

import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from lcm_helpers import unique_lcm_url

#: The fake robot's status period (s): Drake's kIiwaLcmStatusPeriod.
STATUS_PERIOD = 0.005


def fake_robot(run_dir: str, url: str, x0: list[float], dt: float) -> None:
    """The fake robot's loop (runs in its own process until killed)."""
    import lcm
    from drake import lcmt_iiwa_command, lcmt_iiwa_status
    from pydrake.systems.analysis import Simulator

    from fbl_drake.diagrams.linearizing_law import SetPlantState
    from fbl_drake.experiments.config import load_config
    from fbl_drake.experiments.train_job import build_factory
    from fbl_drake.plant_interface import PlantInputPort, PlantStatePort

    factory = build_factory(load_config(Path(run_dir) / "config.yaml"))
    plant = factory.make_plant(factory.true_params())
    simulator = Simulator(plant)
    context = simulator.get_mutable_context()
    SetPlantState(plant, context, np.asarray(x0))
    n = factory.num_outputs
    torque, answered = np.asarray(plant.HoldTorque(np.asarray(x0)), float), [-1.0]

    def on_command(channel, data):
        message = lcmt_iiwa_command.decode(data)
        torque[:] = message.joint_torque
        answered[0] = message.utime * 1e-6

    bus = lcm.LCM(url)
    bus.subscribe("IIWA_COMMAND", on_command).set_queue_capacity(1000)
    for step in itertools.count():
        t = step * STATUS_PERIOD
        x = PlantStatePort(plant).Eval(context)
        status = lcmt_iiwa_status()
        status.utime, status.num_joints = int(round(t * 1e6)), n
        status.joint_position_measured = list(x[:n])
        status.joint_velocity_estimated = list(x[n:])
        status.joint_torque_measured = list(torque)
        for name in ("joint_position_commanded", "joint_position_ipo", "joint_torque_commanded",
                     "joint_torque_external"):  # fmt: skip
            setattr(status, name, [0.0] * n)
        bus.publish("IIWA_STATUS", status.encode())
        owed = answered[0] < t - dt + 1e-7  # a control period since the last command
        deadline = time.monotonic() + (2.0 if answered[0] >= 0 else 0.05)
        while owed and answered[0] < t - 1e-7 and time.monotonic() < deadline:
            bus.handle_timeout(10)
        while bus.handle_timeout(0) > 0:
            pass
        PlantInputPort(plant).FixValue(context, torque)
        simulator.AdvanceTo(t + STATUS_PERIOD)


class FakeRobot:
    """The fake robot as a second process; killed on exit, checked to have exited."""

    def __init__(self, run_dir: Path, url: str, x0: np.ndarray, dt: float):
        args = [str(run_dir), url, json.dumps([float(v) for v in x0]), str(dt)]
        self.process = subprocess.Popen([sys.executable, __file__, *args])

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.process.kill()
        self.process.wait(timeout=30)
        assert self.process.poll() is not None


@pytest.fixture(scope="module")
def arm_run(tmp_path_factory):
    """A least-squares run folder of the arm, its correction at its initial theta (what
    ``control`` reads: config.yaml and checkpoint.pt)."""
    from fbl_drake.experiments.config import dump_config, load_config
    from fbl_drake.experiments.train_job import build_problem, make_learner

    run = tmp_path_factory.mktemp("arm_run")
    overrides = ["system=arm", "learner=least-squares", "tracking.duration=1.0"]
    config = load_config(None, overrides + ["robot.status_timeout_s=3", "robot.status_wait_s=1"])
    problem = build_problem(config)
    make_learner(config, problem).save(run / "checkpoint.pt")
    (run / "config.yaml").write_text(dump_config(config), encoding="utf-8")
    return run, config, problem


def control(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "fbl_drake", "control", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def _start(problem, config) -> np.ndarray:
    from fbl_drake.experiments.evaluation import build_tracking, initial_state

    tracking = build_tracking(problem, "nominal", None, config.tracking)
    return initial_state(problem, tracking, config.tracking.initial_error)


def test_control_tracks_as_in_process_tracking(arm_run, tmp_path):
    from fbl_drake.experiments.evaluation import track

    run, config, problem = arm_run
    url, out = unique_lcm_url(), tmp_path / "out"
    # The robot starts where in-process tracking does, and no settling: the same run.
    with FakeRobot(run, url, _start(problem, config), config.dt) as robot:
        result = control(str(run), "--lcm", url, "--controller", "nominal", "--settle", "0",
                         "--output", str(out))  # fmt: skip
        assert robot.process.poll() is None  # it was running all along
    assert result.returncode == 0, result.stderr[-3000:]
    figures = json.loads((out / "control_nominal.json").read_text())
    samples = np.load(out / "control_nominal.npz")
    assert samples["x"].shape == (21, 14) and samples["u"].shape == (21, 7)  # 1 s at 0.05
    np.testing.assert_allclose(samples["robot_time"], samples["time"], atol=1e-6)
    in_process = track(problem, "nominal", None, config.tracking)
    np.testing.assert_allclose(samples["x"][0], in_process.x[0], atol=1e-12)
    outputs = problem.factory.tracking_outputs
    # The fake applies a command from its status's time, in-process tracking's discrete arm
    # from its next step (2 ms later): the figures agree to about 1 %.
    l2 = in_process.total_l2_error(outputs)
    assert figures["tracking_l2_nominal"] == pytest.approx(l2, rel=0.02)
    assert figures["tracking_rms_nominal"] == pytest.approx(in_process.rms_error, rel=0.02)
    assert (figures["commands"], figures["refused_messages"]) == (21, 0)
    assert figures["settings"]["lcm_url"] == url
    assert (out / "tracking_square-wave_nominal.png").is_file()
    assert (out / "tracking_square-wave_nominal_error.png").is_file()


def test_control_settles_the_robot_at_the_start_first(arm_run, tmp_path):
    run, config, problem = arm_run
    x0 = _start(problem, config)
    away = x0.copy()
    away[:7] += 0.1  # every joint 0.1 rad off the start
    url = unique_lcm_url()
    with FakeRobot(run, url, away, config.dt):
        # The default settling: 3 s.
        result = control(str(run), "--lcm", url, "--controller", "ideal", "--duration", "0.2",
                         "--output", str(tmp_path))  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    samples = np.load(tmp_path / "control_ideal.npz")
    # The ideal law and the LQR gain brought every joint from 0.1 rad off towards the start
    # (mean 0.019 rad; the light wrist's Coulomb friction, against an LQR law without
    # integral action, holds it 0.075 rad off).
    error = np.abs(samples["x"][0, :7] - x0[:7])
    assert np.all(error < 0.09) and np.mean(error) < 0.03
    assert json.loads((tmp_path / "control_ideal.json").read_text())["commands"] == 60 + 5


def test_control_without_a_robot_exits_4_and_scores_nothing(arm_run):
    run = arm_run[0]
    started = time.monotonic()
    result = control(str(run), "--lcm", unique_lcm_url(), "--duration", "0.5", "--settle", "0")
    assert result.returncode == 4, result.stderr[-3000:]
    assert "no status from the robot" in result.stderr and "nothing was scored" in result.stderr
    assert time.monotonic() - started < 60
    assert [path.name for path in (run / "robot").iterdir()] == ["lcm.log"]  # the traffic


def test_control_against_the_stand_in_robot(arm_run, tmp_path):
    """The deployed law against the stand-in (the driver, its watchdog and timing effect):
    every dt one command, answered on time, the arm brought to the start and tracking."""
    from lcm_helpers import running_stand_in

    run, config, problem = arm_run
    with running_stand_in("--realtime-rate", "2") as stand_in:
        result = control(str(run), "--lcm", stand_in.url, "--controller", "ideal",
                         "--duration", "1.0", "--output", str(tmp_path))  # fmt: skip
        assert stand_in.process.poll() is None
    assert result.returncode == 0, result.stderr[-3000:]
    figures = json.loads((tmp_path / "control_ideal.json").read_text())
    assert figures["commands"] == 60 + 21 and figures["refused_messages"] == 0  # 3 s settling
    assert figures["robot_refused_commands"] == 0 and figures["robot_limit_stops"] == 0
    samples = np.load(tmp_path / "control_ideal.npz")
    x0 = _start(problem, config)
    # Settled from 0.25 rad off to about 0.05 (the wrist's friction against LQR without
    # integral action, and the timing effect's delay, keep it from the last few hundredths).
    assert np.mean(np.abs(samples["x"][0, :7] - x0[:7])) < 0.1
    assert np.isfinite(figures["tracking_l2_ideal"]) and figures["tracking_rms_ideal"] < 0.3


def test_control_refuses_to_score_a_run_that_did_not_settle(arm_run, tmp_path):
    run, config, problem = arm_run
    away = _start(problem, config)
    away[6] += 1.0  # the wrist 1 rad off the start, and no time to settle
    url = unique_lcm_url()
    with FakeRobot(run, url, away, config.dt):
        result = control(str(run), "--lcm", url, "--controller", "nominal", "--duration", "0.2",
                         "--settle", "0.05", "--output", str(tmp_path))  # fmt: skip
    assert result.returncode == 4, result.stderr[-3000:]
    assert "settling ended 1" in result.stderr and "robot.settle_tolerance 0.6" in result.stderr
    assert "nothing was scored" in result.stderr
    assert sorted(path.name for path in tmp_path.glob("control_*")) == [
        "control_nominal_stopped.json",
        "control_nominal_stopped.npz",
    ]  # what was sent, and why it stopped; no score
    stopped = json.loads((tmp_path / "control_nominal_stopped.json").read_text())
    assert stopped["stopped"].startswith("settling ended 1") and stopped["commands"] == 1


if __name__ == "__main__":
    fake_robot(sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), float(sys.argv[4]))


def test_the_correction_is_trusted_where_the_run_visited_and_blended_away_elsewhere(tmp_path):
    """``run_trust`` from a run's visited.npz: weight 1 at what it visited, 0 far away
    (points of X x V a narrow run never saw), in a few tens of microseconds a command."""
    from fbl_drake.analysis.visited_transitions import VisitedTransitions
    from fbl_drake.experiments.config import load_config
    from fbl_drake.experiments.control_job import run_trust
    from fbl_drake.experiments.train_job import VISITED_FILE, build_problem
    from fbl_drake.learning.rollout_batch import RolloutBatch

    problem = build_problem(load_config(None, ["system=arm", "learner=least-squares"]))
    rng = np.random.default_rng(0)
    centre = np.r_[problem.factory.reference_centre, np.zeros(7)]
    batch = RolloutBatch.empty(4000, 1, 14, 7)
    batch.x[:, 0] = centre + rng.uniform(-0.05, 0.05, (4000, 14))  # a narrow run
    batch.v[:, 0] = rng.uniform(-0.2, 0.2, (4000, 7))
    batch.valid[:] = True
    visited = VisitedTransitions()
    visited.add(batch)
    visited.save(tmp_path / VISITED_FILE)
    theta = rng.normal(size=problem.parameterization.num_parameters)
    trust = run_trust(tmp_path, problem, theta)
    near = trust.weights(batch.x[:20, 0], batch.v[:20, 0])
    far_x = problem.state_box.sample(rng, 20)
    far = trust.weights(far_x, rng.uniform(-1, 1, (20, 7)))
    assert np.median(near) == 1.0 and np.all(far == 0.0), (near, far)
    assert run_trust(tmp_path / "nowhere", problem, theta) is None  # fit's folders
    # At the ridge a least-squares fit chose (relative to G's mean diagonal), directions
    # the ridge dominates are shrunk toward zero rather than extrapolated: a fit that
    # regularised heavily is trusted far out, a moderate ridge still not where the narrow
    # run never went, and NaN (no fit's ridge) is the cautious trust.
    far_v = rng.uniform(-1, 1, (20, 7))
    for ridge, far_low, far_high in ((10.0, 0.9, 1.0), (1e-2, 0.0, 0.0), (float("nan"), 0.0, 0.0)):
        ridged = run_trust(tmp_path, problem, theta, ridge=ridge)
        assert np.all(ridged.weights(batch.x[:20, 0], batch.v[:20, 0]) == 1.0), ridge
        far = ridged.weights(far_x, far_v)
        assert far.min() >= far_low and far.max() <= far_high, (ridge, far)


def test_control_trusts_the_law_at_the_ridge_its_learner_chose(tmp_path):
    """``control``'s trust takes the least-squares learner's chosen ridge from the run (a
    learner without one, the cautious trust at G's own small ridge)."""
    from fbl_drake.analysis.visited_transitions import VisitedTransitions
    from fbl_drake.cli import _control_trust
    from fbl_drake.experiments.config import load_config
    from fbl_drake.experiments.load_learned_law import law_of
    from fbl_drake.experiments.train_job import VISITED_FILE, build_problem, make_learner
    from fbl_drake.learning.rollout_batch import RolloutBatch

    config = load_config(None, ["system=arm", "learner=least-squares"])
    problem = build_problem(config)
    rng = np.random.default_rng(1)
    centre = np.r_[problem.factory.reference_centre, np.zeros(7)]
    batch = RolloutBatch.empty(3000, 1, 14, 7)
    batch.x[:, 0] = centre + rng.uniform(-0.05, 0.05, (3000, 14))
    batch.v[:, 0] = rng.uniform(-0.2, 0.2, (3000, 7))
    batch.valid[:] = True
    visited = VisitedTransitions()
    visited.add(batch)
    visited.save(tmp_path / VISITED_FILE)
    learner = make_learner(config, problem)
    learner.theta = rng.normal(size=problem.parameterization.num_parameters)
    law = law_of(problem, "learned", learner.theta)
    far_x, far_v = problem.state_box.sample(rng, 20), rng.uniform(-1, 1, (20, 7))
    learner.ridge = 10.0  # a fit that regularised heavily: its correction is shrunk, trusted
    assert _control_trust(tmp_path, config, problem, law, learner).weights(far_x, far_v).min() > 0.9
    learner.ridge = float("nan")  # no fit's ridge: blended away where the run never went
    assert np.all(
        _control_trust(tmp_path, config, problem, law, learner).weights(far_x, far_v) == 0
    )
