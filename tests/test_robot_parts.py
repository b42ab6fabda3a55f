"""The robot path's parts on their own: the transition log, the exploratory motion, the
settings, the iiwa adapter and the link (over a real LCM bus inside this process)."""

import os
import re
from concurrent.futures import Future

import lcm
import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from lcm_helpers import unique_lcm_url

from fbl_drake.linearization.reference_chains import ReferenceModel
from fbl_drake.robot.exploratory_motion import ExploratoryMotion
from fbl_drake.robot.iiwa_adapter import IiwaTorqueAdapter
from fbl_drake.robot.robot_adapter import MessageRefused
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.robot_link import RobotLink, RobotLost
from fbl_drake.robot.transition_log import TransitionLog, batch_key, read_transitions


def _record(rng, n=14, q=7):
    return {
        "x": rng.normal(size=n),
        "v": rng.normal(size=q),
        "u_hat": rng.normal(size=q),
        "u": rng.normal(size=q),
        "x_next": rng.normal(size=n),
        "loss": float(rng.uniform()),
    }


def test_transition_log_reads_back_what_was_appended_and_drops_a_torn_record(tmp_path):
    rng = np.random.default_rng(0)
    records = [_record(rng) for _ in range(5)]
    with TransitionLog(tmp_path, 14, 7, meta={"dt": 0.05}) as log:
        number = log.batch_number("key-a")
        for row, record in enumerate(records):
            log.append(number, row, 0, 0.05 * row, True, **record)
    with open(tmp_path / "transitions.f64", "ab") as f:  # a process killed mid-record
        f.write(b"\x00" * 40)
    read = read_transitions(tmp_path)
    assert read["x"].shape == (5, 14)
    np.testing.assert_array_equal(read["u"], np.array([r["u"] for r in records]))
    np.testing.assert_array_equal(read["loss"], [r["loss"] for r in records])
    assert list(read["row"]) == [0, 1, 2, 3, 4] and read["valid"].all()
    with TransitionLog(tmp_path, 14, 7) as log:  # reopening truncates the torn record
        assert log.batch_number("key-a") == number
        assert log.batch_number("key-b") == number + 1
        log.append(number + 1, 0, 0, 1.0, False, **_record(rng))
        assert len(log.records_of(number)["row"]) == 5
    assert len(read_transitions(tmp_path)["row"]) == 6


def test_transition_log_refuses_another_layout_and_a_missing_log(tmp_path):
    TransitionLog(tmp_path, 14, 7).close()
    with pytest.raises(
        ValueError, match=r"another layout \(n, m, q\) = \(14, 7, 7\), not \(4, 2, 2\)"
    ):
        TransitionLog(tmp_path, 4, 2)
    with pytest.raises(ValueError, match=r"\(14, 7, 7\), not \(14, 7, 3\)"):
        TransitionLog(tmp_path, 14, 7, num_outputs=3)
    with pytest.raises(FileNotFoundError, match="holds no transition log"):
        read_transitions(tmp_path / "elsewhere")


def test_batch_key_tells_batches_apart():
    v, w = np.zeros((3, 1, 2)), np.ones((3, 1, 2))
    assert batch_key(None, v, w) == batch_key(None, v.copy(), w.copy())
    assert batch_key(None, v, w) != batch_key(np.zeros(4), v, w)
    assert batch_key(None, v, w) != batch_key(None, v, w * 2)


@pytest.mark.parametrize("share", [0.1, 0.0])
def test_exploratory_motion_stays_in_its_box_within_its_rate(share):
    reference = ReferenceModel((2, 2, 2), 0.05)
    low, high = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0])
    motion = ExploratoryMotion(reference, low, high, 0.5, np.random.default_rng(3), inset=share)
    samples = [motion.desired(t, (low + high) / 2) for t in np.arange(0.0, 240.0, 0.05)]
    y = np.array([s[0] for s in samples])
    rate = np.array([s[1] for s in samples])
    inset = share * (high - low)
    assert np.all(y >= low + inset - 1e-12) and np.all(y <= high - inset + 1e-12)
    # The targets reach into the inset's margin: the box is the one asked for.
    assert np.all(y.min(0) < low + inset + 0.08 * (high - low))
    assert np.all(y.max(0) > high - inset - 0.08 * (high - low))
    assert np.abs(rate).max() <= 0.8 * 0.5 + 1e-9
    assert np.ptp(y, axis=0).min() > 0.3 * (high - low).min()  # it does move
    # At the desired state the virtual input is the feedforward alone.
    xi = np.empty(6)
    y_d, rate_d, accel_d = motion.desired(241.0, y[-1])
    xi[0::2], xi[1::2] = y_d, rate_d
    fresh = ExploratoryMotion(reference, low, high, 0.5, np.random.default_rng(3), integral=0.0)
    fresh._segment = motion._segment
    np.testing.assert_allclose(fresh.virtual_input(241.0, xi), accel_d, atol=1e-12)


def test_a_state_outside_x_sends_the_motion_to_the_centre_once_per_way_back():
    reference = ReferenceModel((2, 2, 2), 0.05)
    low, high = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0])
    motion = ExploratoryMotion(reference, low, high, 0.5, np.random.default_rng(3), inset=0.0)
    motion.desired(0.0, (low + high) / 2)
    y = np.array([1.2, 0.25, 1.9])  # joints 0 and 2 beyond X
    motion.recentre(1.0, y)
    start_time, duration, start, target = motion._segment
    np.testing.assert_allclose(target, (low + high) / 2)
    assert start_time == 1.0 and (start == y).all()
    assert duration == max(2.0, motion.shortest_duration(y, target))
    motion.recentre(1.5, y + 0.1)  # on the way back: the segment is kept
    assert motion._segment[0] == 1.0
    motion.recentre(1.0 + duration, y)  # a new way back once that one ended
    assert motion._segment[0] == 1.0 + duration and (motion._segment[2] == y).all()


@pytest.mark.parametrize("integral", [1.0, 3.0])
def test_the_motions_integral_hold_is_bounded_in_rad_s2_whatever_its_gain(integral):
    from fbl_drake.robot.exploratory_motion import HOLD_BOUND

    reference = ReferenceModel((2, 2, 2), 0.05)
    low, high = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0])
    motion = ExploratoryMotion(reference, low, high, 0.5, np.random.default_rng(3),
                               inset=0.0, integral=integral)  # fmt: skip
    position_gain = np.diag(motion._K[:, 0::2])
    xi = np.empty(6)
    holds = []
    for k in range(2000):  # 100 s held 0.3 rad above the motion's path: the hold saturates
        y_d, rate_d, _ = motion.desired(0.05 * k, (low + high) / 2)
        xi[0::2], xi[1::2] = y_d + 0.3, rate_d
        holds.append(motion.virtual_input_parts(0.05 * k, xi)[1])
    np.testing.assert_allclose(holds[-1], -HOLD_BOUND * position_gain * (high - low))
    # Before it saturates, the hold is the integral's gain times the error's integral.
    np.testing.assert_allclose(holds[0], -integral * position_gain * 0.3 * 0.05)


def _tracking_damping(motion: ExploratoryMotion, dt: float) -> float:
    """The smallest damping ratio of the motion's closed loop per output on the sampled
    double integrator (the arm under an exact linearization): error e, its rate, and the
    integral z with z_{k+1} = z_k + e_k dt and v_k = -k_p e_k - k_d e_k' - k_i z_{k+1}."""
    smallest = 1.0
    for j, k_i in enumerate(motion._integral_gain):
        k_p, k_d = motion._K[j, 2 * j], motion._K[j, 2 * j + 1]
        a = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [dt, 0.0, 1.0]])
        b = np.array([dt**2 / 2, dt, 0.0])
        poles = np.linalg.eigvals(a - np.outer(b, [k_p + k_i * dt, k_d, k_i]))
        assert np.abs(poles).max() < 1.0
        s = np.log(poles.astype(complex)) / dt
        oscillating = np.abs(s.imag) > 1e-9
        if oscillating.any():
            smallest = min(smallest, float((-s.real / np.abs(s))[oscillating].min()))
    return smallest


def test_the_default_motions_tracking_loop_is_well_damped():
    # A lightly damped loop rings where the segments change the model's error (a few
    # tenths of a hertz) and the feedback then asks for v far beyond V.
    reference = ReferenceModel((2, 2, 2), 0.05)
    low, high = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 0.5, 3.0])
    config = RobotConfig()

    def damping(integral):
        motion = ExploratoryMotion(reference, low, high, 0.5, np.random.default_rng(0),
                                   gain=config.motion_gain, integral=integral)  # fmt: skip
        return _tracking_damping(motion, reference.dt)

    assert damping(config.motion_integral) > 0.35
    assert damping(3.0) < 0.2  # the former default, for contrast


def test_exploratory_motion_needs_relative_degree_two():
    with pytest.raises(ValueError, match=r"relative degree 2 \(y = q\), got \(4, 2\)"):
        ExploratoryMotion(ReferenceModel((4, 2), 0.01), np.zeros(2), np.ones(2), 1.0,
                          np.random.default_rng(0))  # fmt: skip


@pytest.mark.parametrize(
    "override, message",
    [
        ({"lcm_url": "localhost"}, "robot.lcm_url must be an LCM URL"),
        (
            {"lcm_urls": ["udpm://239.255.76.67:7667?ttl=0"] * 2},
            "robot.lcm_urls names 'udpm://239.255.76.67:7667\\?ttl=0' twice: each robot needs a bus",
        ),
        (
            {"lcm_urls": ["udpm://239.255.76.67:7667?ttl=0", "localhost"]},
            "robot.lcm_urls must hold LCM URLs such as .* got 'localhost'",
        ),
        (
            {"lcm_urls": ["udpm://239.255.76.67:7667?ttl=0"]},
            "robot.lcm_urls is for two robots or more.*one robot's bus is robot.lcm_url",
        ),
        ({"status_channel": ""}, "robot.status_channel must be a non-empty channel name"),
        ({"status_timeout_s": 0.5}, r"robot.status_timeout_s \(0.5\) must exceed"),
        ({"safety_margin": -1.0}, "robot.safety_margin must be finite and >= 0"),
        ({"motion_gain": 0.0}, "robot.motion_gain must be a finite number > 0"),
        (
            {"authority_floor": 1.0},
            r"robot.authority_floor must be a number < 1 \(-.inf: off\), got 1.0",
        ),
        ({"authority_floor": "0.5"}, "robot.authority_floor must be a number < 1"),
        (
            {"motion_inset": 0.5},
            r"robot.motion_inset must be a share of X's joint range in \[0, 0.5\), got 0.5",
        ),
        ({"motion_inset": -0.1}, r"robot.motion_inset must be >= 0, got -0.1"),
    ],
)
def test_robot_settings_are_checked(override, message):
    with pytest.raises(ValueError, match=message):
        RobotConfig(**override).validate()


def _status(utime: int, joints: int = 7, value: float = 0.1) -> bytes:
    message = lcmt_iiwa_status()
    message.utime, message.num_joints = utime, joints
    for name in ("joint_position_measured", "joint_velocity_estimated", "joint_position_commanded",
                 "joint_position_ipo", "joint_torque_measured", "joint_torque_commanded",
                 "joint_torque_external"):  # fmt: skip
        setattr(message, name, [value] * joints)
    return message.encode()


def test_iiwa_adapter_decodes_and_encodes_torque_only():
    adapter = IiwaTorqueAdapter()
    status = adapter.decode_status(_status(1_250_000, value=0.5))
    assert status.time == pytest.approx(1.25) and status.x.shape == (14,)
    command = lcmt_iiwa_command.decode(adapter.encode_command(1.25, np.arange(7.0)))
    assert (command.utime, command.num_joints, command.num_torques) == (1_250_000, 0, 7)
    assert list(command.joint_torque) == list(np.arange(7.0))
    with pytest.raises(MessageRefused, match="status num_joints is 6, expected 7"):
        adapter.decode_status(_status(0, joints=6))
    with pytest.raises(MessageRefused, match=r"joint_position_measured\[0\] is nan"):
        adapter.decode_status(_status(0, value=float("nan")))


def test_a_bus_whose_port_another_socket_holds_is_a_clear_error_not_a_crash(tmp_path):
    """The lcm package reports a failed bind only on stderr and by a subscription of
    None: the link raises BusUnavailable naming the URL, and ``train`` says it in one
    line with exit code 2 (before, an AttributeError and the library's bug hint)."""
    import socket
    import subprocess
    import sys

    from fbl_drake.robot.robot_link import BusUnavailable

    url = unique_lcm_url()
    port = int(url.split(":")[2].split("?")[0])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("0.0.0.0", port))  # a plain UDP socket: no sharing of the port
        with pytest.raises(BusUnavailable, match=f"the LCM bus {re.escape(url)} could not"):
            RobotLink(IiwaTorqueAdapter(), RobotConfig(lcm_url=url))
        done = subprocess.run(
            [sys.executable, "-m", "fbl_drake", "train", "arm", "--backend", "robot",
             "--learner", "least-squares", "--lcm", url, "--output", str(tmp_path / "run"),
             "--no-progress", "--no-render"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert done.returncode == 2, done.stderr[-2000:]
    assert f"error: the LCM bus {url} could not be opened" in done.stderr
    assert "Traceback" not in done.stderr


def test_link_refuses_and_counts_bad_statuses_and_times_its_commands(tmp_path):
    url = unique_lcm_url()
    messages = []
    config = RobotConfig(lcm_url=url, status_wait_s=0.1, status_timeout_s=0.4, clock_resync=2)
    link = RobotLink(IiwaTorqueAdapter(), config, lcm_log=tmp_path / "lcm.log", log=messages.append)
    robot = lcm.LCM(url)
    commands = []
    robot.subscribe("IIWA_COMMAND", lambda channel, data: commands.append(data))
    for data in (_status(0), _status(5000, joints=6), _status(5000, value=float("inf")),
                 _status(5000), _status(5000), _status(10000), _status(50000)):  # fmt: skip
        robot.publish("IIWA_STATUS", data)
    status, arrived = link.wait_until(0.05)
    assert status.time == pytest.approx(0.05)
    # The first status is believed once a second agrees with it (clock_resync 2).
    assert {kind: n for kind, n in link.refusals.items() if n} == {
        "size": 1,
        "non-finite": 1,
        "stale": 1,
    }
    assert link.statuses == 3 and len(messages) == 3
    assert "(stale): status time 0.005000 s is not after the last accepted one" in messages[2]
    link.send(status, arrived, np.ones(7))
    robot.handle_timeout(1000)
    assert lcmt_iiwa_command.decode(commands[0]).utime == 50000
    stats = link.statistics()
    assert stats["commands"] == 1 and stats["refused_messages"] == 3
    assert stats["refused_size"] == stats["refused_stale"] == stats["refused_non_finite"] == 1
    assert stats["refused_undecodable"] == stats["refused_time_jump"] == 0
    assert 0 < stats["latency_median_ms"] < 1000
    with pytest.raises(RobotLost, match=r"no status from the robot on IIWA_STATUS at udpm"):
        link.wait_until(1.0)
    assert any(m.startswith("waiting for the robot") for m in messages)
    link.close()
    logged = [event.channel for event in lcm.EventLog(str(tmp_path / "lcm.log"))]
    assert logged.count("IIWA_STATUS") == 7 and logged.count("IIWA_COMMAND") == 1


def test_recentring_keeps_its_segment_so_the_feedback_acts():
    reference = ReferenceModel((2,), 0.05)
    motion = ExploratoryMotion(reference, np.array([0.0]), np.array([1.0]), 0.5,
                               np.random.default_rng(0), integral=0.0)  # fmt: skip
    motion.recentre(0.0, np.array([2.0]))
    segment = motion._segment
    motion.recentre(0.05, np.array([2.1]))  # still outside: the same way back
    assert motion._segment is segment
    v = motion.virtual_input(0.1, np.array([3.0, 0.0]))  # 1 rad off its way back
    assert v[0] < -1.0  # pulls y back toward the box


def test_the_robot_worker_bounds_the_correction_it_sends():
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    worker = RobotRolloutWorker(problem, RobotConfig(lcm_url=unique_lcm_url(), max_correction=2.0))
    theta = np.random.default_rng(0).normal(size=problem.parameterization.num_parameters)
    worker.law.SetTheta(worker._law_context, theta * 100)
    x = np.r_[problem.factory.reference_centre, np.zeros(7)]
    v = np.ones(7)
    u_hat = worker.law.CalcInput(worker._law_context, x, v)
    correction = worker.law.CalcCorrection(worker._law_context)
    nominal = problem.make_controller("nominal").CalcControl(x, v)
    np.testing.assert_allclose(u_hat - correction, nominal, atol=1e-9)
    bounded, kept = worker.safety.bounded(u_hat, correction)
    bound = 2.0 * problem.input_scale
    np.testing.assert_allclose(bounded - nominal, np.clip(correction, -bound, bound), atol=1e-9)
    np.testing.assert_array_equal(kept, np.clip(correction, -bound, bound))
    assert np.abs(correction).max() > bound.max() and worker.safety.correction_clipped == 1
    worker.close()


def test_the_motions_integral_action_is_a_torque_outside_the_corrections_argument():
    import copy
    import time

    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.robot.robot_adapter import RobotStatus
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    config = RobotConfig(lcm_url=unique_lcm_url(), motion="min-jerk", motion_integral=3.0)
    worker = RobotRolloutWorker(problem, config)
    centre = np.asarray(problem.factory.reference_centre, float)
    x = np.r_[centre, np.zeros(7)]
    worker.motion.desired(0.0, centre)  # a segment from the centre
    worker.motion._integral[:] = 0.05  # the integral a model error has built up
    twin = copy.deepcopy(worker.motion)
    acceleration, hold = twin.virtual_input_parts(0.0, problem.xi(x))
    np.testing.assert_allclose(
        copy.deepcopy(worker.motion).virtual_input(0.0, problem.xi(x)), acceleration + hold
    )
    assert np.abs(hold).min() > 0.1  # the integral's offset is there to be kept out of v
    sent, stop = worker._command(RobotStatus(0.0, x), time.monotonic(), np.zeros(7), np.zeros(7))
    _, v, u_hat, u = sent
    nominal = problem.make_controller("nominal")
    assert stop is None and worker.safety.filtered_commands == 0
    np.testing.assert_allclose(v, acceleration, atol=1e-12)  # the correction's argument
    np.testing.assert_allclose(u_hat, nominal.CalcControl(x, acceleration), atol=1e-9)
    # Under the nominal law the command is the one with the hold inside v.
    np.testing.assert_allclose(u, nominal.CalcControl(x, acceleration + hold), atol=1e-9)
    # The request is shortened to keep v in V's ball: the correction is learned on X x V.
    request = np.full(7, 5.0)
    twin_v = twin.virtual_input_parts(0.0, problem.xi(x))[0] + request
    sent, _ = worker._command(RobotStatus(0.0, x), time.monotonic(), request, np.zeros(7))
    radius = problem.virtual_input_radius
    np.testing.assert_allclose(sent[1], twin_v * radius / np.linalg.norm(twin_v), atol=1e-12)
    worker.close()


def test_a_run_away_joint_loses_its_own_correction_and_the_others_keep_theirs():
    """The fallback takes the correction of the joint that ran away, not the whole arm's:
    a learned gravity correction on the shoulder dropped for a wrist beyond X flings the
    shoulder."""
    import time

    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.robot.robot_adapter import RobotStatus
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    worker = RobotRolloutWorker(problem, RobotConfig(lcm_url=unique_lcm_url(), motion="min-jerk"))
    theta = 1e-3 * np.random.default_rng(3).normal(size=problem.parameterization.num_parameters)
    worker.law.SetTheta(worker._law_context, theta)
    x = np.r_[problem.factory.reference_centre, np.zeros(7)]
    nominal = problem.make_controller("nominal")

    def command():
        sent, stop = worker._command(
            RobotStatus(0.0, x), time.monotonic(), np.zeros(7), np.zeros(7)
        )
        assert stop is None
        _, v, u_hat, _ = sent
        full = worker.law.CalcInput(worker._law_context, x, v)
        return u_hat, full, nominal.CalcControl(x, v)

    u_hat, full, _ = command()
    np.testing.assert_allclose(u_hat, full, atol=1e-12)  # no fallback: the whole law
    assert worker.fallback_steps == 0
    worker._fallback[6] = True  # the wrist ran away beyond X
    for _ in range(3):
        u_hat, full, alone = command()
        np.testing.assert_allclose(u_hat[:6], full[:6], atol=1e-12)  # the others keep theirs
        np.testing.assert_allclose(u_hat[6], alone[6], atol=1e-9)  # the wrist: the nominal law
        assert abs(full[6] - alone[6]) > 1e-3  # which differs from the learned one there
    worker._fallback[:] = True  # every joint: the nominal law alone
    u_hat, _, alone = command()
    np.testing.assert_allclose(u_hat, alone, atol=1e-9)
    worker._fallback[:] = False  # back: the whole law at once
    u_hat, full, _ = command()
    np.testing.assert_allclose(u_hat, full, atol=1e-12)
    assert worker.fallback_steps == 4 and worker.safety.correction_clipped == 0
    worker.close()


@pytest.mark.parametrize("floor", [0.25, -np.inf])
def test_a_law_whose_gain_turns_against_v_keeps_the_authority_floor(floor):
    """With the trust, a learned law whose gain in v turns against v on the wrist's joint
    6 (its correction's slope there minus twice the nominal mass matrix's entry) keeps
    ``robot.authority_floor`` of the nominal gain along every v: the law's gain, probed
    with a command per joint, has its smallest share of the nominal's at the floor, its
    correction at v = 0 kept, and each command is counted (``authority_floored``); with
    the floor off (-inf) the law goes out whole."""
    import time

    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.learning.online_least_squares import coverage_of
    from fbl_drake.learning.trusted_linear_correction import TrustedLinearCorrection
    from fbl_drake.robot.robot_adapter import RobotStatus
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    parameterization, nominal = problem.parameterization, problem.make_controller("nominal")
    x = np.r_[problem.factory.reference_centre, np.zeros(7)]
    phi = parameterization.basis(parameterization.features(x))
    beta, alpha = nominal.CalcDecoupling(x)
    # theta's rows in blocks of the basis: input i, then its constant and v_1..v_7 parts.
    blocks = np.zeros((7 * 8, len(phi)))
    blocks[5 * 8] = 0.1 * phi / (phi @ phi)  # 0.1 N m on joint 6 at v = 0
    blocks[5 * 8 + 6] = -2.0 * alpha[5, 5] * phi / (phi @ phi)  # its slope in v_6
    slope = np.zeros((7, 7))
    slope[5, 5] = -2.0 * alpha[5, 5]
    rng = np.random.default_rng(0)
    low, high = (np.asarray(b) for b in (problem.state_box.low, problem.state_box.high))
    rows = parameterization.design(rng.uniform(low, high, (40, 14)), rng.uniform(-1, 1, (40, 7)))
    coverage = coverage_of(parameterization, rows.T @ rows, len(rows), rng)
    config = RobotConfig(lcm_url=unique_lcm_url(), motion="min-jerk", authority_floor=floor)
    worker = RobotRolloutWorker(problem, config)
    worker._trust = TrustedLinearCorrection(
        parameterization, blocks.ravel(), coverage, low=1e9, high=2e9, box=(low, high),
        v_radius=problem.virtual_input_radius, authority_floor=floor,
    )  # fmt: skip

    def learned(request):  # at the segment's start the motion asks for nothing itself
        sent, stop = worker._command(RobotStatus(0.0, x), time.monotonic(), request, np.zeros(7))
        _, v, u_hat, _ = sent
        assert stop is None
        np.testing.assert_allclose(v, request, atol=1e-12)
        return u_hat - (beta + alpha @ v)

    at_zero = learned(np.zeros(7))
    np.testing.assert_allclose(at_zero, 0.1 * np.eye(7)[5], atol=1e-12)
    gain = np.column_stack([learned(np.eye(7)[j]) - at_zero for j in range(7)])
    inverse = np.linalg.inv(np.linalg.cholesky(alpha))
    share = np.linalg.eigvalsh(inverse @ (alpha + 0.5 * (gain + gain.T)) @ inverse.T)[0]
    if floor == -np.inf:
        np.testing.assert_allclose(gain, slope, atol=1e-9 * alpha[5, 5])
        assert share < 0 and worker.authority_floored == 0
    else:
        assert share == pytest.approx(floor, abs=1e-9)
        assert worker.authority_floored == 8 == worker.statistics()["authority_floored"]
    worker.close()


def test_the_bouncing_motion_spreads_its_rates_over_x_and_stays_in_the_box():
    from fbl_drake.robot.bouncing_motion import BouncingMotion

    reference = ReferenceModel((2, 2, 2), 0.05)
    low, high = np.array([-0.5, 0.0, 1.0]), np.array([0.5, 2.0, 1.5])

    def run(seed):
        motion = BouncingMotion(reference, low, high, 0.5, np.random.default_rng(seed))
        y, rows = np.zeros(3), []
        for k in range(4000):
            y_d, rate, accel = motion.desired(0.05 * k, y)
            y = y_d
            rows.append(np.r_[y_d, rate, accel])
        return np.array(rows)

    rows = run(0)
    y_d, rate, accel = rows[:, :3], rows[:, 3:6], rows[:, 6:]
    inner_low, inner_high = low + 0.1 * (high - low), high - 0.1 * (high - low)
    assert np.all(y_d >= inner_low - 0.02) and np.all(y_d <= inner_high + 0.02)
    assert np.all(np.abs(rate) <= 0.45 + 1e-12) and np.all(np.abs(accel) <= 2.0 + 1e-12)
    # Rates spread over +-0.45 (uniform: 0.26); positions over the box.
    assert np.all(rate.std(axis=0) > 0.2), rate.std(axis=0)
    assert np.all(y_d.std(axis=0) > 0.2 * (inner_high - inner_low)), y_d.std(axis=0)
    np.testing.assert_array_equal(rows, run(0))  # the seed decides everything
    motion = BouncingMotion(reference, low, high, 0.5, np.random.default_rng(1))
    motion.desired(0.0, np.zeros(3))
    motion.recentre(0.05, np.array([2.0, -1.0, 1.2]))  # outside, on both sides
    for k in range(2, 30):
        _, rate, _ = motion.desired(0.05 * k, np.zeros(3))
    assert rate[0] < 0 and rate[1] > 0  # back toward the centre


def test_a_proposal_taken_ends_the_fallback_and_one_refused_does_not():
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.learning.online_least_squares import UpdateRecord
    from fbl_drake.learning.recursive_least_squares import ridge_grid
    from fbl_drake.robot.background_fit import FitResult
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    said = []
    worker = RobotRolloutWorker(
        problem,
        RobotConfig(lcm_url=unique_lcm_url()),
        log=said.append,
        ridge_grid=ridge_grid(1e-6, 1, 3),
    )
    worker._fallback[6] = True

    def finished(record, theta):  # what the fit's thread hands back, as the loop polls it
        record = FitResult(record, theta, None)
        worker.fit.online.history.append(record.record)
        worker.fit._pending.append(future := Future())
        future.set_result(record)
        worker._poll_fit()

    finished(UpdateRecord(1000, 200, 0.6, 0.5, False, 1e-3), None)
    assert worker._fallback.any() and worker.updates == 1 and worker.updates_taken == 0
    finished(
        UpdateRecord(2000, 200, 0.4, 0.5, True, 1e-3),
        np.zeros(problem.parameterization.num_parameters),
    )
    assert not worker._fallback.any() and worker.updates_taken == 1
    assert "the proposal at 2000 transitions ends the fallback" in said
    worker.close()


def test_a_batch_starts_with_the_last_proposal_taken_not_the_rounds_refit():
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.learning.online_least_squares import UpdateRecord
    from fbl_drake.learning.recursive_least_squares import ridge_grid
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    said = []
    worker = RobotRolloutWorker(
        problem,
        RobotConfig(lcm_url=unique_lcm_url()),
        log=said.append,
        ridge_grid=ridge_grid(1e-6, 1, 3),
    )
    x = np.r_[problem.factory.reference_centre, np.zeros(7)]
    refit = np.random.default_rng(0).normal(size=problem.parameterization.num_parameters)
    worker.start_online(refit)  # no proposal taken yet: the round's refit
    worker.law.SetTheta(worker._law_context, refit)
    worker.law.CalcInput(worker._law_context, x, np.ones(7))
    assert np.abs(worker.law.CalcCorrection(worker._law_context)).max() > 0
    np.testing.assert_array_equal(worker.fit.theta, refit)
    worker.fit.online.history.append(UpdateRecord(1000, 200, 0.4, 0.5, True, 1e-3))
    worker.fit.use(np.zeros_like(refit))  # the proposal taken: the nominal law here
    worker.start_online(refit)
    worker.law.CalcInput(worker._law_context, x, np.ones(7))
    assert np.abs(worker.law.CalcCorrection(worker._law_context)).max() == 0
    assert any("the batch starts with the law taken at 1000 transitions" in m for m in said)
    worker.close()


def test_with_the_trust_only_a_joint_moving_away_beyond_the_margin_falls_back():
    """With the trust (the law beyond X is the nearest state's), a joint's correction is
    taken away at a step only while that joint, beyond X + robot.fallback_margin, still
    moves away from X; a joint stalled out there, or coming back, keeps the trusted law,
    and the other joints keep theirs."""
    from fbl_drake.analysis import RunningGram
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.learning.recursive_least_squares import TrustedCorrection, ridge_grid
    from fbl_drake.robot.robot_adapter import RobotStatus
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    said = []
    worker = RobotRolloutWorker(
        problem,
        RobotConfig(lcm_url=unique_lcm_url()),
        log=said.append,
        ridge_grid=ridge_grid(1e-6, 1, 3),
    )
    low, high = (np.asarray(b) for b in (problem.state_box.low, problem.state_box.high))
    gram = RunningGram(problem.parameterization)
    rng = np.random.default_rng(0)
    gram.add(rng.uniform(low, high, (20, 14)), rng.uniform(-1, 1, (20, 7)))
    theta = np.zeros(problem.parameterization.num_parameters)
    correction = lambda x, v: problem.parameterization.correction(theta, x, v)  # noqa: E731
    worker._trust = TrustedCorrection(correction, gram, box=(low, high))
    centre = 0.5 * (low + high)
    out = centre.copy()
    out[6] = high[6] + 0.3  # the wrist 0.3 rad beyond X (the margin is 0.25)
    for rate, falls_back in ((0.2, True), (0.0, False), (-0.2, False), (0.2, True)):
        out[13] = rate
        worker._check_x(RobotStatus(1.0, out.copy()))
        assert worker._fallback[6] is np.bool_(falls_back), rate
        assert not worker._fallback[:6].any()  # the other joints keep their correction
    worker._check_x(RobotStatus(1.0, centre))
    assert not worker._fallback.any()
    assert sum("joint 7 is " in m and "moving away" in m for m in said) == 2
    told = f"0.300 rad beyond X's [{low[6]:g}, {high[6]:g}] (more than robot.fallback_margin 0.25"
    assert sum(told in m for m in said) == 2, said  # how far out, against what
    worker.close()


def test_a_joint_just_past_x_goes_on_to_its_next_target_further_out_turns_the_arm_back():
    """A joint beyond X's joint range by less than robot.recentre_margin (an overshoot of
    a segment that ends at X's edge) is counted outside X and the motion goes on; one
    further out sends the whole arm's motion back to X's centre. At a margin of 0 every
    state outside X does."""
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.learning.recursive_least_squares import ridge_grid
    from fbl_drake.robot.robot_adapter import RobotStatus
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    low, high = (np.asarray(b) for b in (problem.state_box.low, problem.state_box.high))
    centre = 0.5 * (low + high)
    for margin, near_turns_back in ((0.05, False), (0.0, True)):
        config = RobotConfig(lcm_url=unique_lcm_url(), recentre_margin=margin, motion="min-jerk")
        worker = RobotRolloutWorker(problem, config, log=lambda _: None,
                                    ridge_grid=ridge_grid(1e-6, 1, 3))  # fmt: skip
        motion = worker.motion
        motion.desired(0.0, centre[:7])  # a segment under way toward a target in X
        assert not np.array_equal(motion._segment[3], motion.centre)
        near = centre.copy()
        near[3] = high[3] + 0.03
        worker._check_x(RobotStatus(0.5, near))
        assert worker.outside_x == 1
        assert np.array_equal(motion._segment[3], motion.centre) is near_turns_back, margin
        far = centre.copy()
        far[3] = high[3] + 0.08
        worker._check_x(RobotStatus(1.0, far))
        assert worker.outside_x == 2 and np.array_equal(motion._segment[3], motion.centre)
        worker.close()


def test_with_the_trust_the_fallback_takes_away_only_a_correction_that_pushes_further_out():
    """A joint falling back (beyond X + robot.fallback_margin, moving away) loses its
    correction only where that correction pushes it the way it runs (a learned gravity
    torque that pulls it back stays, the other joints keep theirs); without the trust the
    whole correction of that joint goes, whatever its sign."""
    from fbl_drake.analysis import RunningGram
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.learning.recursive_least_squares import TrustedCorrection, ridge_grid
    from fbl_drake.robot.robot_adapter import RobotStatus
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    low, high = (np.asarray(b) for b in (problem.state_box.low, problem.state_box.high))
    out = 0.5 * (low + high)
    out[4], out[11] = high[4] + 0.4, 0.1  # the wrist's joint 5 beyond X, moving out
    for trusted in (True, False):
        config = RobotConfig(lcm_url=unique_lcm_url(), trust_coverage=trusted)
        worker = RobotRolloutWorker(problem, config, log=lambda _: None,
                                    ridge_grid=ridge_grid(1e-6, 1, 3))  # fmt: skip
        if trusted:
            gram = RunningGram(problem.parameterization)
            rng = np.random.default_rng(0)
            gram.add(rng.uniform(low, high, (20, 14)), rng.uniform(-1, 1, (20, 7)))
            worker._trust = TrustedCorrection(lambda x, v: np.zeros(7), gram, box=(low, high))
        worker._check_x(RobotStatus(1.0, out.copy()))
        assert worker._fallback.tolist() == [False] * 4 + [True] + [False] * 2
        pulls_back, pushes_out = np.full(7, 0.2), np.full(7, 0.2)
        pulls_back[4], pushes_out[4] = -0.4, 0.4
        taken = worker._taken_away(out, pulls_back)
        assert taken.tolist() == ([0.0] * 7 if trusted else [0.0] * 4 + [-0.4, 0.0, 0.0])
        assert worker._taken_away(out, pushes_out).tolist() == [0.0] * 4 + [0.4, 0.0, 0.0]
        worker.close()


def test_without_the_trust_a_joint_beyond_the_margin_falls_back_until_a_proposal():
    """Without the trust, a joint beyond X + robot.fallback_margin loses its correction
    until the next proposal taken, moving away or not; the log says how far out it is."""
    from fbl_drake.experiments.config import SYSTEMS
    from fbl_drake.experiments.train_job import build_problem
    from fbl_drake.learning.least_squares import LeastSquaresConfig
    from fbl_drake.learning.recursive_least_squares import ridge_grid
    from fbl_drake.robot.robot_adapter import RobotStatus
    from fbl_drake.robot.robot_rollout_worker import RobotRolloutWorker

    problem = build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))
    said = []
    config = RobotConfig(lcm_url=unique_lcm_url(), trust_coverage=False)
    worker = RobotRolloutWorker(problem, config, log=said.append, ridge_grid=ridge_grid(1e-6, 1, 3))
    low, high = (np.asarray(b) for b in (problem.state_box.low, problem.state_box.high))
    centre = 0.5 * (low + high)
    out = centre.copy()
    out[1], out[8] = low[1] - 0.4, 0.1  # the second joint 0.4 rad below X, coming back
    worker._check_x(RobotStatus(1.0, out))
    assert worker._fallback.tolist() == [False, True] + [False] * 5
    worker._check_x(RobotStatus(1.1, centre))  # back in X: still until a proposal
    assert worker._fallback[1] and worker.outside_x == 1
    told = [m for m in said if m.startswith("fallback: joint 2 ")]
    assert told == [
        f"fallback: joint 2 is at {out[1]:.3f} rad, 0.400 rad beyond X's [{low[1]:g}, "
        f"{high[1]:g}] (more than robot.fallback_margin 0.25 rad) at t=1.000 s; its "
        "correction is taken away until the next proposal taken (learning goes on)"
    ]
    worker.close()


def test_the_loop_thread_runs_real_time_and_the_threads_it_starts_do_not():
    """real_time_thread sets this thread first-in first-out where the process may (else
    nothing), and puts the policy back; a fit or design thread started inside it sets
    itself back to time-shared."""
    import threading

    from fbl_drake.robot.background_fit import _lower_priority
    from fbl_drake.robot.robot_rollout_worker import real_time_thread

    me = threading.get_native_id()
    before, seen = os.sched_getscheduler(me), {}

    def started():
        _lower_priority()
        seen["policy"] = os.sched_getscheduler(threading.get_native_id())

    with real_time_thread():
        assert os.sched_getscheduler(me) in (os.SCHED_FIFO, before)
        thread = threading.Thread(target=started)
        thread.start()
        thread.join()
    assert seen["policy"] == os.SCHED_OTHER and os.sched_getscheduler(me) == before
