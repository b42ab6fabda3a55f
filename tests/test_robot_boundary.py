"""The robot boundary on its own: the clock, the status guard and the safety filter, at
fixed inputs against what they must do (no bus: the bytes are handed over directly)."""

import numpy as np
import pytest
from drake import lcmt_iiwa_status

from fbl_drake.experiments.config import SYSTEMS
from fbl_drake.experiments.train_job import build_problem
from fbl_drake.learning.least_squares import LeastSquaresConfig
from fbl_drake.robot.iiwa_adapter import IiwaTorqueAdapter
from fbl_drake.robot.robot_clock import RobotClock
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.safe_commands import MakeSafetyFilter, SafeCommands
from fbl_drake.robot.status_guard import RobotLimits, StatusGuard


@pytest.fixture(scope="module")
def arm_problem():
    return build_problem(SYSTEMS["arm"].defaults(LeastSquaresConfig))


def _status(utime, q=None, v=None, torque=None, joints=7) -> bytes:
    message = lcmt_iiwa_status()
    message.utime = int(utime)
    message.num_joints = joints
    zeros = [0.0] * joints
    message.joint_position_measured = list(q if q is not None else [0.5] * joints)
    message.joint_velocity_estimated = list(v if v is not None else zeros)
    message.joint_torque_measured = list(torque if torque is not None else zeros)
    for name in ("joint_position_commanded", "joint_position_ipo", "joint_torque_commanded",
                 "joint_torque_external"):  # fmt: skip
        setattr(message, name, zeros)
    return message.encode()


def test_one_far_future_status_does_not_move_the_clock_and_a_restart_resynchronises():
    clock = RobotClock(window=0.1, max_rate=20.0, resync=3)
    verdicts = [clock.admit(0.005 * k, 0.005 * k) for k in range(4)]
    assert verdicts == ["unsynchronised", "unsynchronised", "accept", "accept"]
    assert clock.admit(1000.0, 0.021) == "time-jump"
    assert clock.time == pytest.approx(0.015)  # not moved
    assert clock.admit(0.020, 0.022) == "accept"  # the real statuses go on
    assert clock.admit(0.020, 0.023) == "stale"
    for k in range(5, 3000):  # 15 s of statuses
        assert clock.admit(0.005 * k, 0.005 * k) == "accept"
    # A replay of the recent past, in order, is stale however long it goes on.
    assert {clock.admit(10.0 + 0.005 * k, 15.0 + 0.001 * k) for k in range(10)} == {"stale"}
    # A driver that restarts at zero: three consistent statuses re-synchronise.
    now = 15.0
    assert [clock.admit(t, now + t) for t in (0.0, 0.005, 0.010)] == ["stale", "stale", "resync"]
    assert clock.resyncs == 1 and clock.time == pytest.approx(0.010)
    # A learner that handled nothing for 60 s of wall time sees the clock 60 s on.
    assert clock.admit(60.0, now + 60.5, earliest=now + 0.02) == "accept"


def test_the_guard_refuses_every_bad_field_by_kind_and_never_raises(arm_problem):
    log = []
    config = RobotConfig(clock_resync=2)
    guard = StatusGuard(
        IiwaTorqueAdapter(), RobotLimits.of(arm_problem.factory), config, log.append
    )
    good = _status(0)
    cases = {
        "undecodable": [good[:100], b"", b"\x00" * 8, b"\xff" * 400],
        "size": [_status(5000, joints=6)],
        "non-finite": [_status(5000, q=[np.nan] + [0.5] * 6)],
        "position": [_status(5000, q=[5.0] + [0.5] * 6)],
        "rate": [_status(5000, v=[1e9] + [0.0] * 6)],
        "torque": [_status(5000, torque=[0.0] * 6 + [21.0])],
    }
    assert guard.admit(good, 0.0) == (None, False)  # not yet believed: one status
    status, resynced = guard.admit(_status(5000), 0.005)
    assert status is not None and not resynced and status.time == pytest.approx(0.005)
    for kind, messages in cases.items():
        for data in messages:
            assert guard.admit(data, 0.006) == (None, False)
        assert guard.refusals[kind] == len(messages), kind
    assert "struct.error" in log[0] or "undecodable status" in log[0]
    assert any("joint 0 rate 1e+09 rad/s is beyond robot.rate_factor" in line for line in log)
    assert any("beyond its effort limit +-20" in line for line in log)
    assert guard.admit(_status(10000), 0.010)[0] is not None  # the clock was not moved
    assert guard.accepted == 2


def test_the_filter_passes_safe_commands_bit_for_bit_and_brakes_unsafe_ones(arm_problem):
    safety = SafeCommands(arm_problem, RobotConfig())
    controller = arm_problem.make_controller("nominal")
    limits = arm_problem.factory.position_limits
    x = np.r_[arm_problem.factory.reference_centre, np.zeros(7)]
    u = controller.CalcControl(x, np.full(7, 0.5))
    logged, sent, stop = safety.command(0.0, x, u)
    assert logged is u and stop is None and safety.filtered_commands == 0
    # The shoulder 0.2 rad from its upper limit at 2 rad/s, pushed on at 10 rad/s^2: its
    # stopping point would pass the limit minus the margin.
    x_fast = x.copy()
    x_fast[0], x_fast[7] = limits[1][0] - 0.2, 2.0
    push = controller.CalcControl(x_fast, np.full(7, 10.0))
    verdict = safety.filter.Filter(x_fast, push)
    assert verdict.intervened and not verdict.unsafe and verdict.joint == 0
    low, high = verdict.bounds
    beta, alpha = controller.CalcDecoupling(x_fast)
    a_safe = np.linalg.solve(alpha, verdict.u_safe - beta)
    # Within the bounds, and the nearest such accelerations: here the torques of the
    # joint-by-joint clip are within the effort limits, so the QP's answer is that clip.
    clipped = np.clip(verdict.acceleration, low, high)
    assert np.all(np.abs(beta + alpha @ clipped) <= arm_problem.factory.effort_limits)
    np.testing.assert_allclose(a_safe, clipped, atol=1e-5)
    assert a_safe[0] < 0  # it brakes
    # The nominal model's own prediction of the hold: the joint's stopping point stays
    # inside (constant acceleration and no damping is the filter's worst case here).
    dt, q0, v0 = 0.05, x_fast[0], x_fast[7]
    v1 = v0 + a_safe[0] * dt
    brake = 0.5 * (60 + beta[0]) / alpha[0, 0]  # decelerating toward the upper limit
    stop_at = q0 + v0 * dt + 0.5 * a_safe[0] * dt**2 + max(v1, 0) ** 2 / (2 * brake)
    assert stop_at <= limits[1][0] - 0.05 + 1e-3
    # Past its limit, still moving out: no command keeps it inside; the stop says where.
    x_out = x.copy()
    x_out[0], x_out[7] = limits[1][0] + 0.01, 2.5
    _, sent, stop = safety.command(1.5, x_out, controller.CalcControl(x_out, np.zeros(7)))
    assert stop is not None and "0.01 rad past its limit 1.7017" in stop
    assert np.all(np.abs(sent) <= arm_problem.factory.effort_limits)
    assert safety.filtered_commands == 1  # through command()


def test_a_stop_far_inside_the_limits_says_the_effort_limit_cannot_brake_the_joint(arm_problem):
    """A state a stand-in run stopped at: the shoulder's joint 2 1.38 rad inside its upper
    limit, moving up at 1.03 rad/s, where the nominal model needs more torque to hold it
    than its effort limit allows. No command keeps it inside on the model; the stop says
    why (its braking within the effort limit), not only where it is."""
    safety = SafeCommands(arm_problem, RobotConfig())
    x = np.array([0.096, -0.332, -0.436, 0.996, -0.465, 0.567, -0.218,
                  0.928, 1.027, -3.655, 0.175, 1.024, -0.774, -1.066])  # fmt: skip
    beta, _ = safety.filter.CalcDecoupling(x)
    assert beta[1] < -arm_problem.factory.effort_limits[1]  # beyond 60 N m
    _, sent, stop = safety.command(0.0, x, beta)
    assert stop is not None and "right_s1" in stop and "1.38 rad inside its limit 1.0470" in stop
    assert (
        f"within its effort limit of 60 N m the nominal model, whose torque for no "
        f"acceleration there is {beta[1]:.4g} N m, cannot brake it"
    ) in stop
    assert np.all(np.abs(sent) <= arm_problem.factory.effort_limits)
    # Where the braking exists but is not enough, the stop says how much there is.
    safety = SafeCommands(arm_problem, RobotConfig())
    x_out = np.r_[arm_problem.factory.reference_centre, np.zeros(7)]
    x_out[0], x_out[7] = arm_problem.factory.position_limits[1][0] + 0.01, 2.5
    _, _, stop = safety.command(0.0, x_out, safety.filter.CalcDecoupling(x_out)[0])
    assert stop is not None and "brakes it at " in stop and "rad/s^2 at most" in stop


def test_a_stop_where_the_joints_bounds_cannot_all_be_kept_at_once_names_the_torque(
    arm_problem,
):
    """Every joint's acceleration bounds can be kept alone, but not all of them within the
    effort limits at once (the inertia couples the joints; a state found by a seeded
    search of X's box at full rates). The stop names the joint whose torque they would
    ask beyond its effort limit and the joint nearest its position limit, not the first
    joint the filter acted on (which named the shoulder, 1.5 rad inside its limits, in a
    stand-in run)."""
    safety = SafeCommands(arm_problem, RobotConfig())
    x = np.array([1.351, -0.98, 2.987, -0.043, 0.358, 1.78, 1.36,
                  0.805, 2.409, -1.826, -1.813, -2.098, 3.201, -2.026])  # fmt: skip
    beta, _ = safety.filter.CalcDecoupling(x)
    verdict = safety.filter.Filter(x, beta)
    low, high = verdict.bounds
    assert verdict.unsafe and verdict.coupled and np.all(low <= high)
    assert verdict.joint == 1 and abs(verdict.u_safe[1]) > arm_problem.factory.effort_limits[1]
    _, sent, stop = safety.command(0.0, x, beta)
    assert stop is not None
    assert (
        f"right_s1_q would need {verdict.u_safe[1]:.4g} N m against its effort limit of 60" in stop
    )
    assert "nearest its limit: right_e1_q at -0.0430 rad is 0.007 rad inside its limit" in stop
    assert np.all(np.abs(sent) <= arm_problem.factory.effort_limits)
    # A joint past its own braking curve is named as before, and is not "coupled".
    x_out = np.r_[arm_problem.factory.reference_centre, np.zeros(7)]
    x_out[0], x_out[7] = arm_problem.factory.position_limits[1][0] + 0.01, 2.5
    verdict = safety.filter.Filter(x_out, safety.filter.CalcDecoupling(x_out)[0])
    assert verdict.unsafe and not verdict.coupled and verdict.joint == 0


def test_the_filter_predicts_the_hold_with_the_learned_correction_taken_out(arm_problem):
    """A correction declared to command() is the torque the nominal model misses: the
    filter judges u minus it, and a replaced command keeps it. The same u undeclared is
    predicted to fling the joint and is replaced."""
    controller = arm_problem.make_controller("nominal")
    x = np.r_[arm_problem.factory.reference_centre, np.zeros(7)]
    gentle = controller.CalcControl(x, np.full(7, 0.5))
    # What the law learned the model misses, as friction on the light wrist would be:
    # on the nominal model alone it would spin the wrist past its velocity limit.
    correction = np.r_[np.zeros(6), 0.5 * arm_problem.factory.effort_limits[6]]
    declared, undeclared = (SafeCommands(arm_problem, RobotConfig()) for _ in range(2))
    logged, _, stop = declared.command(0.0, x, gentle + correction, correction)
    assert stop is None and declared.filtered_commands == 0
    np.testing.assert_allclose(logged, gentle + correction)
    np.testing.assert_allclose(declared._prediction[1], declared.filter.Filter(x, gentle).predicted)
    logged, _, _ = undeclared.command(0.0, x, gentle + correction)
    assert undeclared.filtered_commands == 1 and logged[6] < gentle[6] + correction[6]
    # Pushed past what the corrected model allows (the shoulder near its limit, fast),
    # the command is the filter's answer for u - correction with the correction put back.
    x_fast = x.copy()
    x_fast[0], x_fast[7] = arm_problem.factory.position_limits[1][0] - 0.2, 2.0
    push = controller.CalcControl(x_fast, np.full(7, 10.0))
    logged, _, _ = declared.command(0.05, x_fast, push + correction, correction)
    expected = declared.filter.Filter(x_fast, push, declared.slack)
    assert declared.filtered_commands == 1 and expected.intervened
    np.testing.assert_allclose(logged, expected.u_safe + correction)


def test_the_filter_block_gives_what_its_numpy_method_gives(arm_problem):
    block = MakeSafetyFilter(arm_problem, RobotConfig())
    context = block.CreateDefaultContext()
    x = np.r_[arm_problem.factory.reference_centre, np.zeros(7)]
    x[0], x[7] = arm_problem.factory.position_limits[1][0] - 0.1, 2.0
    u = arm_problem.make_controller("nominal").CalcControl(x, np.full(7, 5.0))
    block.GetInputPort("x").FixValue(context, x)
    block.GetInputPort("u").FixValue(context, u)
    verdict = block.Filter(x, u)
    np.testing.assert_array_equal(block.GetOutputPort("u_safe").Eval(context), verdict.u_safe)
    assert block.GetOutputPort("intervened").Eval(context)[0] == 1.0
    assert block.GetOutputPort("unsafe").Eval(context)[0] == float(verdict.unsafe)
    with pytest.raises(ValueError, match="quadrotor states no joint position or velocity limits"):
        MakeSafetyFilter(build_problem(SYSTEMS["quadrotor"].defaults()), RobotConfig())


def test_one_evaluation_of_the_model_serves_the_nominal_law_and_the_filter(arm_problem):
    """The loop evaluates the nominal model once per status: u_m = beta + alpha v is the
    nominal law to round-off, and the filter given that decoupling says what it says
    evaluating the model itself, bit for bit."""
    block = MakeSafetyFilter(arm_problem, RobotConfig())
    controller = arm_problem.make_controller("nominal")
    x = np.r_[arm_problem.factory.reference_centre, np.zeros(7)]
    x[0], x[7] = arm_problem.factory.position_limits[1][0] - 0.2, 2.0
    v = np.full(7, 10.0)
    beta, alpha = decoupling = block.CalcDecoupling(x)
    np.testing.assert_allclose(
        beta + alpha @ v, controller.CalcControl(x, v), rtol=1e-12, atol=1e-9
    )
    slack = (np.full(7, 0.01), np.full(7, 0.1))
    for u in (controller.CalcControl(x, np.full(7, 0.5)), controller.CalcControl(x, v)):
        given, evaluated = block.Filter(x, u, slack, decoupling), block.Filter(x, u, slack)
        assert given.intervened == evaluated.intervened
        np.testing.assert_array_equal(given.u_safe, evaluated.u_safe)
        np.testing.assert_array_equal(given.predicted, evaluated.predicted)
