"""The stand-in robot: the true simulated arm behind Drake's iiwa driver protocol
(torque-only mode), as a separate process (``python -m fbl_drake robot arm``)."""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import TextIO

import numpy as np
from drake import lcmt_drake_signal, lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import IiwaStatusSender, kIiwaLcmStatusPeriod
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmPublisherSystem
from pydrake.systems.primitives import Demultiplexer

from fbl_drake import checks
from fbl_drake.diagrams.simulation import ConfigureSimulator
from fbl_drake.plants.arm import ArmFactory
from fbl_drake.plants.arm_effects import ArmEffects
from fbl_drake.plants.arm_plant import (
    JOINTS,
    NUM_JOINTS,
    ArmParams,
    ArmPlant,
    MakeArmController,
    MakeArmModel,
)
from fbl_drake.robot.robot_adapter import MessageRefused, checked_vector
from fbl_drake.robot.robot_config import RobotConfig

#: What the driver channel's ``lcmt_drake_signal`` carries, in this order (its ``coord``).
DRIVER_COORDS = (
    "robot_time",
    "watchdog_hold",
    "limit_stop",
    "applied_commands",
    "refused_commands",
    "ignored_commands",
    "watchdog_holds",
    "limit_stops",
    "realtime_rate",
    "command_delay_ms_last",
    "late_commands",
)
#: The driver channel is published with every this many status messages (and at each
#: change between commands, the watchdog hold and a limit stop).
DRIVER_EVERY = 10
#: Lines of one kind on stderr: the first this many, then every ``LOG_EVERY``-th.
LOG_FIRST, LOG_EVERY = 10, 100
#: The plant step of the continuous arm (``arm.time_step`` 0), s.
CONTINUOUS_STEP = 0.001
#: The longest sleep of the loop's pacing within the last millisecond before a status (s).
PACE_POLL = 2e-4
#: The hold's joint-space spring and damper: each joint's full effort this far from where
#: the hold holds it (rad) and at this speed (rad/s). Inverse dynamics of the description
#: alone holds the heavy joints, but barely the light wrist (M_ii 6e-4 kg·m² for w2), whose
#: friction and inertial errors the description lacks.
HOLD_SPRING_RAD, HOLD_DAMPER_SPEED = 1.0, 20.0


def stand_in_effects() -> ArmEffects:
    """The stand-in's default effects: every one of :class:`ArmEffects`' defaults and
    ``timing``."""
    effects = ArmEffects()
    effects.effects = [*effects.effects, "timing"]
    return effects


class StandInRobot:
    """The true simulated arm behind Drake's iiwa driver protocol in torque-only mode.

    A Drake diagram holds :class:`~fbl_drake.plants.arm_plant.ArmPlant` (with its effort
    ``Saturation``) and Drake's ``IiwaStatusSender`` feeding an ``LcmPublisherSystem`` at
    ``kIiwaLcmStatusPeriod`` (5 ms): ``utime`` the robot (simulation) time in µs, position
    measured and commanded q, velocity estimated q', torque commanded what goes to the
    actuators (the learner's, or the hold's), torque measured the actuators' output,
    torque external 0. The loop advances one plant step at a time and paces itself: each
    status leaves when the wall clock reaches its ``utime`` (at the real-time rate), and
    commands are handled as they arrive while it waits, each stamped with the robot's
    clock of its arrival; :meth:`run` documents the driver's behaviour (docs/robot.md).

    Args:
        effects: the arm and its effects (default :func:`stand_in_effects`); ``timing``
            delays each command, seeded from ``effects.seed``.
        robot: the LCM URL and channels (``lcm_url``, ``status_channel``,
            ``command_channel``, ``driver_channel``).
        realtime_rate: robot seconds per wall second (> 0), or 0 for as fast as it goes.
        watchdog: robot seconds without an accepted command before the hold (> 0).
        hold_gain: the hold's velocity gain k (1/s, > 0).
        hold_stiffness: the hold's pull back to where it began (1/s², > 0).
        limit_margin: a joint this close to a joint limit, moving outward, stops (rad).
        stop_duration: how long a limit stop lasts (robot s, > 0).
        log: where the driver's lines go (stderr).
    """

    def __init__(
        self,
        effects: ArmEffects | None = None,
        robot: RobotConfig | None = None,
        realtime_rate: float = 1.0,
        watchdog: float = 0.1,
        hold_gain: float = 10.0,
        hold_stiffness: float = 25.0,
        limit_margin: float = 0.02,
        stop_duration: float = 0.5,
        log: TextIO | None = None,
    ):
        self.effects = (effects or stand_in_effects()).validate(stand_in=True)
        self.robot = (robot or RobotConfig()).validate()
        self.realtime_rate = checks.non_negative("realtime_rate", realtime_rate)
        self.watchdog = checks.positive("watchdog", watchdog, "s")
        self._gain = checks.positive("hold_gain", hold_gain, "1/s")
        self._stiffness = checks.positive("hold_stiffness", hold_stiffness, "1/s^2")
        self._margin = checks.non_negative("limit_margin", limit_margin, "rad")
        self._stop_duration = checks.positive("stop_duration", stop_duration, "s")
        self._timing = "timing" in self.effects.effects
        if self._timing and self.effects.command_latency + self.effects.period_jitter >= watchdog:
            raise checks.ConfigError(
                f"arm.command_latency + arm.period_jitter ({self.effects.command_latency:g} + "
                f"{self.effects.period_jitter:g} s) must be shorter than the watchdog "
                f"({watchdog:g} s)"
            )
        self._log = log or sys.stderr
        self._step = self.effects.time_step or CONTINUOUS_STEP
        params = self.effects.to_params()
        self._arm = ArmPlant(params, self.effects.time_step)
        bandwidth = params.actuator_bandwidth
        lag = 0.0 if bandwidth is None else 1.0 / (2 * math.pi * bandwidth)
        self._lookahead = lag + self._step  # how late a stop's torque reaches the joint
        self.effort_limits = self._arm.effort_limits
        self._hold_law = MakeArmController(ArmParams())
        model = MakeArmModel()
        self.lower_limits = model.GetPositionLowerLimits()
        self.upper_limits = model.GetPositionUpperLimits()
        self._lcm = DrakeLcm(self.robot.lcm_url)
        self._simulator = self._make_simulator()
        self._rng = np.random.default_rng([self.effects.seed, 19])
        self._reset_state()
        self._lcm.Subscribe(self.robot.command_channel, self._on_command)

    def _build(self) -> Diagram:
        builder = DiagramBuilder()
        arm = builder.AddNamedSystem("arm", self._arm)
        split = builder.AddNamedSystem("q_and_v", Demultiplexer([NUM_JOINTS, NUM_JOINTS]))
        sender = builder.AddNamedSystem("status_sender", IiwaStatusSender(NUM_JOINTS))
        publisher = builder.AddNamedSystem(
            "status_publisher",
            LcmPublisherSystem.Make(
                self.robot.status_channel,
                lcmt_iiwa_status,
                self._lcm,
                kIiwaLcmStatusPeriod,
                use_cpp_serializer=True,
            ),
        )
        builder.ExportInput(arm.GetInputPort("u"), "u")
        builder.ConnectInput("u", sender.get_torque_commanded_input_port())
        builder.Connect(arm.GetOutputPort("x"), split.get_input_port())
        q, v = split.get_output_port(0), split.get_output_port(1)
        builder.Connect(q, sender.get_position_measured_input_port())
        builder.Connect(q, sender.get_position_commanded_input_port())
        builder.Connect(v, sender.get_velocity_estimated_input_port())
        builder.Connect(arm.GetOutputPort("torque"), sender.get_torque_measured_input_port())
        builder.Connect(sender.get_output_port(), publisher.get_input_port())
        return builder.Build()

    def _make_simulator(self) -> Simulator:
        diagram = self._build()
        simulator = Simulator(diagram)
        if self.effects.time_step == 0:
            ConfigureSimulator(simulator)
        # Paced by run() itself, not by the simulator: the simulator pauses at the start of
        # a step, so a status inside a plant step (every other one: 5 ms against 2 ms) left
        # 1 ms of robot time early and one at a step's end 2 ms early, and commands were
        # handled only between steps, stamped up to two steps after they arrived.
        context = simulator.get_mutable_context()
        self._arm_context = self._arm.GetMyMutableContextFromRoot(context)
        self._x_port = self._arm.GetOutputPort("x")
        self._arm.SetPlantState(
            self._arm_context, np.r_[ArmFactory.reference_centre, np.zeros(NUM_JOINTS)]
        )
        self._u = diagram.get_input_port(0).FixValue(context, np.zeros(NUM_JOINTS))
        return simulator

    def _reset_state(self) -> None:
        self._steps = 0
        self._mode = "hold"  # "command", "hold" (the watchdog's) or "stop" (a limit stop)
        self._command = np.zeros(NUM_JOINTS)
        self._torque = np.zeros(NUM_JOINTS)
        self._hold_target = np.asarray(ArmFactory.reference_centre, float)
        self._pending: deque[tuple[float, float, np.ndarray]] = deque()
        self._last_ready = -math.inf
        self._last_accepted_time = -math.inf
        self._last_utime: int | None = None
        self._stop_until = -math.inf
        self._delay_ms_last = math.nan
        self.counts = dict.fromkeys(
            ("applied", "refused", "ignored", "watchdog_holds", "limit_stops", "late"), 0
        )
        self._lines: dict[str, int] = {}
        self._stop_requested = False
        self._wall_start = self._window_wall = time.monotonic()
        self._window_time = 0.0
        self._rate = math.nan
        self._pace_to = 0.0  # the robot time run() waits for (commands are stamped <= it)

    @property
    def time(self) -> float:
        """The simulation time (s)."""
        return self._simulator.get_context().get_time()

    def _clock(self) -> float:
        """The robot's clock (s): the wall time since :meth:`run` began times the rate,
        kept between the simulation time and the time the loop waits for (the simulation
        time as fast as it goes)."""
        t = self.time
        if self.realtime_rate <= 0:
            return t
        wall = (time.monotonic() - self._wall_start) * self.realtime_rate
        return min(max(wall, t), self._pace_to)

    def _pace(self, target: float) -> None:
        """Handle LCM until the wall clock reaches robot time ``target`` at the real-time
        rate (once, at once, when it is behind or goes as fast as it can)."""
        self._pace_to = target
        self._lcm.HandleSubscriptions(0)
        if self.realtime_rate <= 0:
            return
        due = self._wall_start + target / self.realtime_rate
        while (left := due - time.monotonic()) > 0:
            if left > 1e-3:  # returns when a message arrives
                self._lcm.HandleSubscriptions(int(left * 1e3))
            else:
                time.sleep(min(left, PACE_POLL))
                self._lcm.HandleSubscriptions(0)

    @property
    def mode(self) -> str:
        """``"command"`` (applying the learner's torque), ``"hold"`` (the watchdog's damped
        hold, also before the first command) or ``"stop"`` (a joint-limit stop)."""
        return self._mode

    def ready_line(self) -> str:
        """The line the stand-in prints when it listens."""
        robot, effects = self.robot, self.effects
        rate = f"{self.realtime_rate:g}" if self.realtime_rate > 0 else "as fast as it goes"
        timing = (
            f", command delay {effects.command_latency * 1e3:g} +- "
            f"{effects.period_jitter * 1e3:g} ms"
            if self._timing
            else ""
        )
        return (
            f"stand-in arm on {robot.lcm_url}: status on {robot.status_channel} every "
            f"{kIiwaLcmStatusPeriod * 1e3:g} ms, torque commands on {robot.command_channel}, "
            f"driver state on {robot.driver_channel}; real-time rate {rate}, plant step "
            f"{self._step * 1e3:g} ms, watchdog {self.watchdog:g} s{timing}; effects "
            f"{', '.join(effects.effects) or 'none'}; holding until the first command"
        )

    def request_stop(self) -> None:
        """Make :meth:`run` return after the step it is in (safe from a signal handler)."""
        self._stop_requested = True

    def run(self, duration: float | None = None) -> str:
        """Run the driver until :meth:`request_stop` or ``duration`` s of robot time;
        return the summary line.

        Each status leaves when the wall clock reaches its ``utime`` at the real-time rate
        (the state then: the plant's at its last step); LCM is handled while the loop
        waits, each command stamped with the robot's clock as it arrives (the wall time
        since the start times the rate). Each plant step at robot time t: each command
        checked on arrival and refused, with a line on the log, if its ``num_torques`` is not 7, its
        ``num_joints`` neither 0 nor 7, a torque is not finite or beyond the effort
        limits, or its ``utime`` is older than the last accepted command's or than t -
        ``watchdog``, or ahead of t); commands that have waited out their delay applied,
        in order, the latest held; the watchdog (no accepted command for ``watchdog`` s:
        the hold, inverse dynamics of the description with v = -k q' - s (q - q_hold)
        plus the spring-damper of :data:`HOLD_SPRING_RAD` and :data:`HOLD_DAMPER_SPEED`);
        the joint limits (a joint that will be within ``limit_margin`` of a limit of the
        model file within the lag's time constant and a step, moving outward: a limit stop, the hold with q_hold inside the limits for
        ``stop_duration`` s, commands ignored and counted, then held until the next
        command); then one plant step at the target real-time rate.
        """
        print(self.ready_line(), file=self._log, flush=True)
        self._simulator.Initialize()
        self._wall_start = self._window_wall = time.monotonic()
        end = math.inf if duration is None else duration - 1e-9
        while not self._stop_requested and self.time < end:
            self._pace(self.time)
            self._advance()
        self._publish_driver_state()
        return self.summary()

    def _advance(self) -> None:
        t = self.time
        x = self._x_port.Eval(self._arm_context)
        before = self._mode
        self._apply_ready(t)
        self._check_watchdog(t, x)
        self._check_limits(t, x)
        self._torque = self._command if self._mode == "command" else self._hold_torque(x)
        self._u.GetMutableData().get_mutable_value().SetFromVector(self._torque)
        self._steps += 1
        end = self._steps * self._step
        if self.realtime_rate > 0:  # each status at its own wall time
            for status_time in self._statuses_within(t, end):
                self._pace(status_time)
                self._simulator.AdvanceTo(status_time)
            self._pace(end)
        self._simulator.AdvanceTo(end)
        period = round(kIiwaLcmStatusPeriod * DRIVER_EVERY / self._step)
        if self._mode != before or self._steps % period == 0:
            self._publish_driver_state()
        self._check_rate()

    @staticmethod
    def _statuses_within(start: float, end: float) -> list[float]:
        """The status times strictly between two plant steps, as the publisher's periodic
        event computes them (k times the period)."""
        period = kIiwaLcmStatusPeriod
        first = math.floor(start / period + 1e-9) + 1
        times = []
        while (k := first + len(times)) * period < end - 1e-9:
            times.append(k * period)
        return times

    def _hold_torque(self, x: np.ndarray) -> np.ndarray:
        q, qd = x[:NUM_JOINTS], x[NUM_JOINTS:]
        error = q - self._hold_target
        u = self._hold_law.CalcControl(x, -self._gain * qd - self._stiffness * error)
        limits = self.effort_limits
        u -= limits * (error / HOLD_SPRING_RAD + qd / HOLD_DAMPER_SPEED)
        return np.clip(u, -limits, limits)

    def _begin_hold(self, x: np.ndarray) -> None:
        """Hold at q, brought inside the limits by twice the margin."""
        q = x[:NUM_JOINTS]
        inside = 2 * self._margin
        self._hold_target = np.clip(q, self.lower_limits + inside, self.upper_limits - inside)

    def _apply_ready(self, t: float) -> None:
        if self._mode == "stop":
            if t < self._stop_until - 1e-9:
                return
            self._mode = "hold"
            self._say("limit", f"limit stop over at t={t:.3f} s: commands apply again")
        ready = None
        while self._pending and self._pending[0][0] <= t + 1e-9:
            ready = self._pending.popleft()
            self.counts["applied"] += 1
        if ready is None:
            return
        self._command = ready[2]
        self._delay_ms_last = (t - ready[1]) * 1e3
        if self._mode == "hold":
            self._say("watchdog", f"watchdog: commands applied from t={t:.3f} s, hold released")
        self._mode = "command"

    def _check_watchdog(self, t: float, x: np.ndarray) -> None:
        if self._mode != "command" or self._pending:
            return
        if t - self._last_accepted_time <= self.watchdog + 1e-9:
            return
        self._mode = "hold"
        self._begin_hold(x)
        self.counts["watchdog_holds"] += 1
        self._say(
            "watchdog",
            f"watchdog: no command for {self.watchdog:g} s at t={t:.3f} s: damped hold "
            f"(hold {self.counts['watchdog_holds']})",
        )

    def _check_limits(self, t: float, x: np.ndarray) -> None:
        if self._mode == "stop":
            return
        q, qd = x[:NUM_JOINTS], x[NUM_JOINTS:]
        ahead = q + qd * self._lookahead
        high = (ahead > self.upper_limits - self._margin) & (qd > 0)
        low = (ahead < self.lower_limits + self._margin) & (qd < 0)
        if not (high | low).any():
            return
        j = int(np.argmax(high | low))
        limit = self.upper_limits[j] if high[j] else self.lower_limits[j]
        self.counts["ignored"] += len(self._pending)
        self._pending.clear()
        self._mode, self._stop_until = "stop", t + self._stop_duration
        self._begin_hold(x)
        self.counts["limit_stops"] += 1
        self._say(
            "limit",
            f"limit stop at t={t:.3f} s: {JOINTS[j]} at {q[j]:.4f} rad moving outward at "
            f"{qd[j]:.3g} rad/s, within {self._margin:g} rad of its limit {limit:.4f} rad "
            f"in {self._lookahead * 1e3:.3g} ms; braking and pulling it back inside for "
            f"{self._stop_duration:g} s, commands ignored (stop {self.counts['limit_stops']})",
        )

    def _on_command(self, data: bytes) -> None:
        t = self._clock()
        try:
            torque, utime = self._checked_command(data, t)
        except MessageRefused as error:
            self.counts["refused"] += 1
            count = self.counts["refused"]
            self._say("refused", f"refused command at t={t:.3f} s: {error} (refused: {count})")
            return
        if self._mode == "stop":
            self.counts["ignored"] += 1
            return
        self._last_utime, self._last_accepted_time = utime, t
        due = t
        if self._timing:  # the delay counts from the status the command answers
            jitter = self.effects.period_jitter
            delay = max(0.0, self.effects.command_latency + self._rng.uniform(-jitter, jitter))
            due = utime * 1e-6 + delay
            if t > due + 1e-9:  # it came after it was due: applied at once, counted
                self.counts["late"] += 1
                due = t
        self._last_ready = max(due, self._last_ready)
        self._pending.append((self._last_ready, t, torque))

    def _checked_command(self, data: bytes, t: float) -> tuple[np.ndarray, int]:
        """The torque and utime of a command, checked (MessageRefused names the reason)."""
        try:
            message = lcmt_iiwa_command.decode(data)
        except Exception as error:  # LCM's decoder raises ValueError or struct.error
            raise MessageRefused(f"not an lcmt_iiwa_command ({len(data)} bytes): {error}") from None
        n = NUM_JOINTS
        if message.num_torques != n:
            raise MessageRefused(
                f"num_torques is {message.num_torques}, expected {n} (torque-only mode)"
            )
        if message.num_joints not in (0, n):
            raise MessageRefused(f"num_joints is {message.num_joints}, expected 0 or {n}")
        torque = checked_vector("joint_torque", message.joint_torque, n, self.effort_limits)
        utime, now = int(message.utime), int(round(t * 1e6))
        if self._last_utime is not None and utime < self._last_utime:
            raise MessageRefused(
                f"stale utime {utime} µs: older than the last accepted command's "
                f"{self._last_utime} µs"
            )
        if utime < now - round(self.watchdog * 1e6):
            raise MessageRefused(
                f"stale utime {utime} µs: older than the robot's clock {now} µs less the "
                f"watchdog {self.watchdog:g} s"
            )
        if utime > now:
            raise MessageRefused(f"utime {utime} µs is ahead of the robot's clock {now} µs")
        return torque, utime

    def _say(self, kind: str, line: str) -> None:
        """Write ``line`` unless too many of ``kind`` came already (the first
        :data:`LOG_FIRST`, then every :data:`LOG_EVERY`-th)."""
        count = self._lines[kind] = self._lines.get(kind, 0) + 1
        if count <= LOG_FIRST or count % LOG_EVERY == 0:
            more = f" [further {kind} lines: every {LOG_EVERY}th]" if count == LOG_FIRST else ""
            print(line + more, file=self._log, flush=True)

    def _check_rate(self) -> None:
        """Every second of wall time: the achieved rate, and a line if it is behind."""
        wall = time.monotonic()
        if wall - self._window_wall < 1.0:
            return
        self._rate = (self.time - self._window_time) / (wall - self._window_wall)
        self._window_wall, self._window_time = wall, self.time
        target = self.realtime_rate
        if target > 0 and self._rate < 0.9 * target:
            self._say(
                "rate",
                f"cannot keep up with --realtime-rate {target:g}: achieved {self._rate:.3g}",
            )

    def achieved_rate(self) -> float:
        """Robot seconds per wall second since :meth:`run` began."""
        return self.time / max(time.monotonic() - self._wall_start, 1e-9)

    def driver_state(self) -> dict[str, float]:
        """The values the driver channel carries (:data:`DRIVER_COORDS`)."""
        counts = self.counts
        rate = self._rate if math.isfinite(self._rate) else self.achieved_rate()
        return {
            "robot_time": self.time,
            "watchdog_hold": float(self._mode == "hold"),
            "limit_stop": float(self._mode == "stop"),
            "applied_commands": counts["applied"],
            "refused_commands": counts["refused"],
            "ignored_commands": counts["ignored"],
            "watchdog_holds": counts["watchdog_holds"],
            "limit_stops": counts["limit_stops"],
            "realtime_rate": rate,
            "command_delay_ms_last": self._delay_ms_last,
            "late_commands": counts["late"],
        }

    def _publish_driver_state(self) -> None:
        state = self.driver_state()
        message = lcmt_drake_signal()
        message.dim = len(DRIVER_COORDS)
        message.coord = list(DRIVER_COORDS)
        message.val = [float(state[name]) for name in DRIVER_COORDS]
        message.timestamp = int(round(self.time * 1e6))
        self._lcm.Publish(self.robot.driver_channel, message.encode())

    def summary(self) -> str:
        """One line: robot and wall time, the rate, what the driver did."""
        counts, wall = self.counts, time.monotonic() - self._wall_start
        return (
            f"stand-in arm stopped at robot time {self.time:.3f} s after {wall:.2f} s of wall "
            f"time (achieved real-time rate {self.achieved_rate():.3g}): "
            f"{counts['applied']} commands applied ({counts['late']} late), "
            f"{counts['refused']} refused, "
            f"{counts['ignored']} ignored during limit stops; {counts['watchdog_holds']} "
            f"watchdog holds, {counts['limit_stops']} limit stops"
        )
