"""The learner's end of an LCM robot: statuses in, commands out, every message counted,
timed and (optionally) logged in LCM's own log format."""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path

import lcm
import numpy as np
from tqdm import tqdm

from fbl_drake.robot.robot_adapter import RobotAdapter, RobotStatus
from fbl_drake.robot.robot_clock import TIME_TOLERANCE
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.robot.status_guard import REFUSAL_KINDS, RobotLimits, StatusGuard

__all__ = ["DRIVER_COUNTS", "TIME_TOLERANCE", "RobotLink", "RobotLost", "next_log_path"]

#: Messages a subscription holds until handled (200 Hz statuses: 5 s of them).
QUEUE_CAPACITY = 1000
#: The driver's counters (on ``robot.driver_channel``) reported as this run's differences.
DRIVER_COUNTS = ("refused_commands", "late_commands", "watchdog_holds", "limit_stops")


class RobotLost(RuntimeError):
    """The robot sent no status for ``robot.status_timeout_s``."""


class BusUnavailable(OSError):
    """The LCM bus of a URL could not be opened (the lcm package reports that only on
    stderr and by subscriptions of None)."""


def subscribe(bus: lcm.LCM, url: str, channel: str, handler, capacity: int) -> None:
    """``handler`` subscribed to ``channel`` on ``bus`` (opened on ``url``), queueing up
    to ``capacity`` messages.

    Raises:
        BusUnavailable: if the bus did not open (its socket could not bind the URL's port,
            held by another socket that does not share it, say).
    """
    subscription = bus.subscribe(channel, handler)
    if subscription is None:
        raise BusUnavailable(
            f"the LCM bus {url} could not be opened (see the lcm package's message above, "
            "'bind: Address already in use' for a port another socket holds without "
            "sharing it): choose another port in robot.lcm_url or --lcm"
        )
    subscription.set_queue_capacity(capacity)


def _stderr(message: str) -> None:
    """A line on stderr, above any progress bar (tqdm's ``write``)."""
    tqdm.write(message, file=sys.stderr)
    sys.stderr.flush()


class RobotLink:
    """Statuses from the robot and commands to it, over one LCM bus.

    Statuses are read as they arrive by a :class:`StatusGuard`, which decodes them with
    the adapter and checks every field against the robot's description (``limits``) and
    its clock; what it refuses is counted by kind (:attr:`refusals`) and named on stderr
    (the first ten of each kind, then every hundredth), and no exception from a message
    reaches the caller. :meth:`wait_until` returns the first status at or after a robot
    time (or the first after the clock re-synchronised, :attr:`resyncs`); a
    command answers a status (:meth:`send`), and the wall time from that status's arrival
    to the command's publication is recorded (:attr:`latencies_s`). A command counts as
    missed when a newer status had already arrived by the time it went out (the robot
    applied the previous command for at least one more status period).

    Args:
        adapter: the robot's protocol.
        config: the bus, channels and timeouts (``robot.*``).
        lcm_log: a file to write every message of the status, command and driver channels
            to, in LCM's log format (``lcm-logplayer`` replays it); None: no log.
        log: where waiting and refusal messages go (stderr, above any progress bar).
        limits: the robot's description (what a plausible status holds; default: no
            limits, sizes, finiteness and time alone checked).
    """

    def __init__(
        self,
        adapter: RobotAdapter,
        config: RobotConfig,
        lcm_log: str | os.PathLike | None = None,
        log: Callable[[str], None] = _stderr,
        limits: RobotLimits | None = None,
    ):
        self.adapter, self.config, self._log = adapter, config.validate(), log
        self.guard = StatusGuard(adapter, limits or RobotLimits(), self.config, log)
        # The lcm package's bus, not pydrake's DrakeLcm: a DrakeLcm subscription keeps only
        # the latest message (Drake's default queue capacity of 1, not settable from
        # Python), so a burst would be dropped uncounted; this one queues them.
        self.lcm = lcm.LCM(config.lcm_url)
        self._event_log = None
        # Messages recorded and not yet handed to the writer's thread (see _hand_over).
        self._unwritten: list[tuple[int, str, bytes]] = []
        if lcm_log is not None:
            # Written by a thread of its own: a file write that stalls (the page cache
            # flushing) must not delay a command.
            self._event_log = lcm.EventLog(str(lcm_log), "w", overwrite=True)
            self._events: queue.SimpleQueue = queue.SimpleQueue()
            self._writer = threading.Thread(target=self._write_events, daemon=True)
            self._writer.start()
        self._pending: deque[tuple[RobotStatus, float, bool]] = deque()
        self._polled = time.perf_counter()
        self.latest: RobotStatus | None = None
        self.driver_state: dict[str, float] = {}
        self._driver_start: dict[str, float] | None = None
        self.statuses = self.commands = self.missed_commands = 0
        self.latencies_s: list[float] = []
        #: Called each time the link starts waiting for a status (None: nothing is).
        self.on_wait: Callable[[], None] | None = None
        for channel, handler in (
            (config.status_channel, self._on_status),
            (config.driver_channel, self._on_driver_state),
        ):
            subscribe(self.lcm, config.lcm_url, channel, handler, QUEUE_CAPACITY)

    @property
    def refusals(self) -> Counter[str]:
        """Status messages refused so far, by kind (:data:`REFUSAL_KINDS`)."""
        return self.guard.refusals

    @property
    def refused(self) -> int:
        """Status messages refused so far."""
        return self.guard.refused

    @property
    def resyncs(self) -> int:
        """Times the robot's clock was re-synchronised (a driver that restarted)."""
        return self.guard.clock.resyncs

    def _record(self, channel: str, data: bytes) -> None:
        if self._event_log is not None:
            self._unwritten.append((int(time.time() * 1e6), channel, data))

    def _hand_over(self) -> None:
        """The messages recorded so far, to the writer's thread: called before waiting for
        a status, so that thread wakes while this one waits, not while it answers one (a
        thread woken then takes Python's interpreter lock from the answer)."""
        if self._unwritten:
            self._events.put(self._unwritten)
            self._unwritten = []

    def _write_events(self) -> None:
        while (events := self._events.get()) is not None:
            for event in events:
                self._event_log.write_event(*event)

    def _on_status(self, channel: str, data: bytes) -> None:
        arrived = time.perf_counter()
        self._record(self.config.status_channel, data)
        status, resynced = self.guard.admit(data, arrived, self._polled)
        if status is None:
            return
        self.statuses += 1
        self.latest = status
        self._pending.append((status, arrived, resynced))

    def _on_driver_state(self, channel: str, data: bytes) -> None:
        from drake import lcmt_drake_signal

        self._record(self.config.driver_channel, data)
        try:
            message = lcmt_drake_signal.decode(data)
            state = {str(c): float(v) for c, v in zip(message.coord, message.val, strict=True)}
        except Exception:  # the driver's report is informative only: a bad one is skipped
            return
        if not all(np.isfinite(value) for value in state.values()):
            return
        if self._driver_start is None:
            self._driver_start = state
        self.driver_state = state

    def poll(self, timeout_s: float = 0.0) -> None:
        """Handle what has arrived, waiting up to ``timeout_s`` for the first message."""
        if self.lcm.handle_timeout(int(max(timeout_s, 0.0) * 1000)) > 0:
            while self.lcm.handle_timeout(0) > 0:
                pass
        self._polled = time.perf_counter()

    def drain(self) -> None:
        """Handle what has queued up (while the learner was busy) and drop it: the next
        :meth:`wait_until` returns a status that arrives from now on."""
        self.poll(0.0)
        self._pending.clear()

    def wait_until(self, robot_time: float) -> tuple[RobotStatus, float]:
        """The first status at or after ``robot_time`` (s) and its arrival (wall, s);
        earlier statuses are passed over, unless the clock re-synchronised on one (then
        that one is returned: compare :attr:`resyncs` before and after).

        Raises:
            RobotLost: no status for ``robot.status_timeout_s`` of wall time (the robot
                stopped, or nothing is on ``robot.lcm_url``).
        """
        silent_since, warned = time.perf_counter(), False
        while True:
            while self._pending:
                status, arrived, resynced = self._pending.popleft()
                if resynced or status.time >= robot_time - TIME_TOLERANCE:
                    return status, arrived
            self._hand_over()
            if self.on_wait is not None:
                self.on_wait()
            self.poll(0.05)
            if self._pending:
                silent_since, warned = time.perf_counter(), False
                continue
            silent = time.perf_counter() - silent_since
            if silent > self.config.status_timeout_s:
                raise RobotLost(
                    f"no status from the robot on {self.config.status_channel} at "
                    f"{self.config.lcm_url} for {silent:.1f} s (robot.status_timeout_s)"
                )
            if silent > self.config.status_wait_s and not warned:
                self._log(
                    f"waiting for the robot: no status on {self.config.status_channel} at "
                    f"{self.config.lcm_url} for {silent:.1f} s; giving up after "
                    f"{self.config.status_timeout_s:g} s"
                )
                warned = True

    def send(self, status: RobotStatus, arrived: float, u: np.ndarray) -> None:
        """Publish the command answering ``status`` (which arrived at wall time
        ``arrived``)."""
        data = self.adapter.encode_command(status.time, u)
        self.poll(0.0)
        if self._pending:  # a newer status arrived before this command could go out
            self.missed_commands += 1
        self.lcm.publish(self.config.command_channel, data)
        self.latencies_s.append(time.perf_counter() - arrived)
        self.commands += 1
        self._record(self.config.command_channel, data)

    def driver_counts(self) -> dict[str, float]:
        """What the robot's driver counted (on ``robot.driver_channel``) since this link
        first heard it: its lifetime counters minus their values then (``DRIVER_COUNTS``;
        empty if the driver reports nothing)."""
        start, now = self._driver_start or {}, self.driver_state
        return {name: now[name] - start.get(name, 0.0) for name in DRIVER_COUNTS if name in now}

    def statistics(self) -> dict[str, float]:
        """Counts (refusals by kind: ``refused_<kind>``), the status-to-command latency
        (median, 99th percentile, ms), clock re-synchronisations, and what the driver
        counted during this link's life (``robot_refused_commands``,
        ``robot_late_commands``, ``robot_watchdog_holds``, ``robot_limit_stops``)."""
        latency = np.asarray(self.latencies_s) * 1e3
        refusals = self.refusals
        return {
            "statuses": self.statuses,
            "commands": self.commands,
            "missed_commands": self.missed_commands,
            "refused_messages": self.refused,
            **{
                f"refused_{kind.replace('-', '_')}": refusals[kind]
                for kind in dict.fromkeys([*REFUSAL_KINDS, *refusals])
            },
            "clock_resyncs": self.resyncs,
            "latency_median_ms": float(np.median(latency)) if latency.size else float("nan"),
            "latency_p99_ms": float(np.percentile(latency, 99)) if latency.size else float("nan"),
            "latency_max_ms": float(latency.max()) if latency.size else float("nan"),
            **{f"robot_{name}": value for name, value in self.driver_counts().items()},
        }

    def close(self) -> None:
        """Close the LCM log (the bus closes with the object)."""
        if self._event_log is not None:
            self._hand_over()
            self._events.put(None)
            self._writer.join()
            self._event_log.close()
            self._event_log = None


def next_log_path(folder: str | os.PathLike, stem: str = "lcm") -> Path:
    """``folder/lcm.log``, or ``lcm.1.log``, ... when that exists (a resumed run keeps its
    earlier traffic)."""
    folder = Path(folder)
    path, index = folder / f"{stem}.log", 0
    while path.exists():
        index += 1
        path = folder / f"{stem}.{index}.log"
    return path
