"""The stand-in robot (``python -m fbl_drake robot arm``) as a real process on its own LCM
URL: Drake's iiwa status at 5 ms, torque commands applied, the watchdog, malformed commands
refused and counted, a joint-limit stop, clean exits; and the timing effect refused
in-process."""

import re
import signal

import numpy as np
import pytest
from lcm_helpers import ArmClient, StandIn, as_array, running_stand_in, unique_lcm_url

from fbl_drake.cli import main
from fbl_drake.plants.arm import ArmFactory
from fbl_drake.plants.arm_effects import ArmEffects
from fbl_drake.plants.arm_plant import JOINTS, MakeArmModel

#: Fast enough to keep the file short, slow enough for the simulation on a loaded machine.
RATE = "5"


def _stop_with_summary(stand_in: StandIn) -> str:
    assert stand_in.stop(signal.SIGTERM) == 0, "\n".join(stand_in.lines)
    assert stand_in.lines[-1].startswith("stand-in arm stopped at robot time"), stand_in.lines
    return stand_in.lines[-1]


def test_status_every_5_ms_torque_applied_and_the_watchdog():
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        client = ArmClient(stand_in.url)
        client.wait(lambda: len(client.statuses) >= 60, "60 status messages")
        utimes = np.array([s.utime for s in client.statuses])
        steps = np.diff(utimes)
        assert np.all(utimes % 5000 == 0) and np.all(steps % 5000 == 0) and np.all(steps > 0)
        assert np.mean(steps == 5000) >= 0.9, steps  # UDP may drop one now and then
        first = client.statuses[-1]
        # Held where it started, give or take what the description gets wrong (docs/robot.md).
        np.testing.assert_allclose(
            first.joint_position_measured, ArmFactory.reference_centre, atol=0.5
        )
        assert first.joint_position_commanded == first.joint_position_measured
        assert list(first.joint_torque_external) == [0.0] * 7
        client.wait(lambda: client.last_driver("watchdog_hold") == 1.0, "the hold reported")
        # Torque-only: the hold's torque with +4 N·m at s0; the actuators follow it.
        command = as_array(first.joint_torque_commanded) + 4.0 * np.eye(7)[0]
        count = len(client.statuses)

        def followed():
            later = client.statuses[count + 40 :]  # 0.2 s of robot time: 25 lag constants
            if not later:
                return False
            return any(np.allclose(s.joint_torque_commanded, command) for s in later) and (
                np.allclose(later[-1].joint_torque_measured, command, atol=0.05)
            )

        client.answer(command, followed, "the measured torque at the command")
        assert stand_in.wait_for_line("watchdog: commands applied from t=")
        client.wait(lambda: client.last_driver("watchdog_hold") == 0.0, "the hold released")
        assert client.last_driver("applied_commands") > 0
        # From its arrival: the timing effect's 2 ms + 1 ms at most, then the next plant step.
        assert 0 <= client.last_driver("command_delay_ms_last") <= 5.0 + 1e-6
        # No command for 0.1 s of robot time: the damped hold, on stderr and the driver channel.
        line = stand_in.wait_for_line("watchdog: no command for 0.1 s")
        client.wait(lambda: client.last_driver("watchdog_hold") == 1.0, "the hold reported")
        assert client.last_driver("watchdog_holds") == 1.0, line
        applied = int(client.last_driver("applied_commands"))
        summary = _stop_with_summary(stand_in)
    assert re.search(rf"{applied} commands applied \(\d+ late\), 0 refused", summary), summary
    assert "1 watchdog holds, 0 limit stops" in summary


def test_each_status_leaves_when_the_robots_clock_reaches_its_utime():
    """A status inside a plant step (5 ms against the 2 ms step) leaves at its time as one
    at a step's end does: paced by the simulator, at the step's start, they left 1 and
    2 ms of robot time early, so their spacing alternated 4 and 6 ms."""
    with running_stand_in("--realtime-rate", "1") as stand_in:
        client = ArmClient(stand_in.url)
        client.wait(lambda: len(client.statuses) >= 500, "500 status messages")
        utime = np.array([s.utime for s in client.statuses[100:]]) * 1e-6
        early = utime - (np.array(client.arrivals[100:]) - client.arrivals[100])  # s
        early -= np.median(early)
        inside = (np.round(utime / 0.005).astype(int) % 2).astype(bool)  # 2 ms steps
        gap = np.median(early[inside]) - np.median(early[~inside])
        assert abs(gap) < 0.4e-3, (
            f"against their utimes, statuses inside a plant step leave {-gap * 1e3:+.2f} ms "
            "later than those at a step's end"
        )
        assert np.median(np.diff(client.arrivals[100:])) == pytest.approx(0.005, abs=0.5e-3)
        assert _stop_with_summary(stand_in)


MALFORMED = [
    # (the command's fields, the reason on stderr)
    ({"num_torques": 6, "torque": [0.0] * 6}, "num_torques is 6, expected 7"),
    ({"num_joints": 3}, "num_joints is 3, expected 0 or 7"),
    ({"torque": [0, 0, float("nan"), 0, 0, 0, 0]}, "joint_torque[2] is nan, expected finite"),
    ({"torque": [0, 0, 0, 0, 0, 0, 25.0]}, "joint_torque[6] = 25 is beyond the effort limit"),
    ({"utime": -1}, "less the watchdog 0.1 s"),
    ({"utime": "older"}, "older than the last accepted command's"),
    ({"utime": "future"}, "is ahead of the robot's clock"),
]


def test_malformed_commands_are_refused_named_and_counted():
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        client = ArmClient(stand_in.url)
        client.wait(lambda: client.statuses and client.statuses[-1].utime > 300_000, "0.3 s")
        hold = client.statuses[-1].joint_torque_commanded
        for refused, (fields, reason) in enumerate(MALFORMED, start=1):
            utime = client.statuses[-1].utime
            if fields.get("utime") == "older":  # a good command first, then an older one
                client.send(hold, utime)
                client.wait(lambda: client.last_driver("applied_commands") >= 1, "applied")
            stamp = {"older": utime - 5000, "future": utime + 10**6, -1: 0}
            client.send(
                fields.get("torque", hold),
                stamp.get(fields.get("utime"), utime),
                num_joints=fields.get("num_joints", 0),
                num_torques=fields.get("num_torques"),
            )
            line = stand_in.wait_for_line(reason)
            assert f"(refused: {refused})" in line, line
            client.wait(lambda n=refused: client.last_driver("refused_commands") == n, "counted")
        summary = _stop_with_summary(stand_in)
    assert re.search(rf"1 commands applied \(\d late\), {len(MALFORMED)} refused", summary)


def test_a_joint_driven_at_its_limit_stops_brakes_and_comes_back():
    upper = MakeArmModel().GetPositionUpperLimits()
    with running_stand_in("--realtime-rate", RATE) as stand_in:
        client = ArmClient(stand_in.url)
        client.wait(lambda: len(client.statuses) >= 2, "a status")
        # The hold's torque with +15 N·m at the wrist's w2: it spins to its upper limit.
        push = as_array(client.statuses[-1].joint_torque_commanded) + 15.0 * np.eye(7)[6]
        client.answer(push, lambda: client.last_driver("limit_stop") == 1.0, "a limit stop")
        line = stand_in.wait_for_line("limit stop at t=")
        assert f"{JOINTS[6]} at " in line and f"its limit {upper[6]:.4f} rad" in line, line
        client.answer(push, lambda: stand_in.has_line("limit stop over"), "the stop's end")
        assert client.last_driver("ignored_commands") > 0
        inside = [s.joint_position_measured[6] for s in client.statuses[-20:]]
        assert max(inside) < upper[6], inside
        summary = _stop_with_summary(stand_in)
    assert "0 refused" in summary
    assert int(re.search(r"(\d+) limit stops", summary).group(1)) >= 1, summary


def test_sigkill_leaves_no_process_and_no_traffic():
    stand_in = StandIn(unique_lcm_url(), "--realtime-rate", RATE)
    try:
        stand_in.wait_for_line("stand-in arm on ")
        client = ArmClient(stand_in.url)
        client.wait(lambda: len(client.statuses) >= 5, "status messages")
    finally:
        code = stand_in.stop(signal.SIGKILL)
    assert code == -signal.SIGKILL
    for _ in range(5):  # what reached the socket before the kill
        client.handle(10)
    client.statuses.clear()
    for _ in range(20):
        client.handle(10)
    assert client.statuses == []


def test_duration_ends_it_with_the_summary_and_exit_0_and_overrides_apply(capsys):
    argv = ["robot", "arm", "--lcm", unique_lcm_url(), "--realtime-rate", "0"]
    overrides = ["-o", "arm.command_latency=0.004", "-o", "arm.effects=[friction,timing]"]
    assert main([*argv, "--duration", "0.5", *overrides]) == 0
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("stand-in arm on ") and "command delay 4 +- 1 ms" in lines[0]
    assert "effects friction, timing;" in lines[0]
    assert lines[-1].startswith("stand-in arm stopped at robot time 0.500 s")


@pytest.mark.parametrize(
    "override, message",
    [
        ("arm.nope=1", "malformed override 'arm.nope=1'"),
        ("seed=1", "this command reads only arm.KEY, robot.KEY"),
        ("arm.command_latency=0.2", "must be shorter than the watchdog"),
        ("arm.effects=[timing,gears]", "must be distinct names from"),
        ("robot.status_channel=''", "robot.status_channel must be a non-empty channel name"),
    ],
)
def test_bad_settings_of_the_command_are_named(override, message, capsys):
    assert main(["robot", "arm", "--lcm", unique_lcm_url(), "-o", override]) == 2
    assert message in capsys.readouterr().err


def test_timing_is_the_stand_ins_effect_alone():
    with pytest.raises(ValueError, match="the timing effect is the stand-in robot's"):
        ArmFactory(ArmEffects(effects=["actuator_lag", "timing"]))
    assert "timing" in ArmEffects.EFFECTS and "timing" not in ArmEffects().effects
    ArmEffects(effects=["timing"]).validate(stand_in=True)


@pytest.mark.parametrize(
    "settings, message",
    [
        ({"command_latency": -0.001}, "arm.command_latency must be finite and >= 0"),
        ({"period_jitter": float("nan")}, "arm.period_jitter must be finite and >= 0"),
    ],
)
def test_bad_timing_settings(settings, message):
    with pytest.raises(ValueError, match=message):
        ArmEffects(**settings).validate(stand_in=True)
