"""The settings ``robot.*``: where the robot is on LCM and how the learner treats it."""

from dataclasses import dataclass

from fbl_drake import checks

#: Drake's default LCM URL with ``ttl=0``: multicast that never leaves this machine.
DEFAULT_LCM_URL = "udpm://239.255.76.67:7667?ttl=0"


@dataclass
class RobotConfig:
    """A robot reached over LCM (``workers.backend: robot``, ``fbl_drake robot``,
    ``fbl_drake control``).

    Read by Drake's typed YAML loader as ``ExperimentConfig.robot`` (so this module has no
    ``from __future__ import annotations``).

    Attributes:
        lcm_url: the LCM bus (``udpm://GROUP:PORT?ttl=0`` keeps it on this machine).
        status_channel: the driver's status messages (Drake's iiwa driver: ``IIWA_STATUS``,
            ``lcmt_iiwa_status`` every ``kIiwaLcmStatusPeriod`` = 5 ms).
        command_channel: the commands the learner sends (``IIWA_COMMAND``,
            ``lcmt_iiwa_command`` in torque-only mode).
        driver_channel: the stand-in driver's own report (``lcmt_drake_signal``: watchdog
            hold, joint-limit stop, refused and applied commands, its real-time rate).
        status_wait_s: wall time without a status after which the learner says it is
            waiting (s, > 0).
        status_timeout_s: wall time without a status after which the learner stops, with
            what it collected kept (s, > ``status_wait_s``).
        safety_margin: a joint this close to its limit stops the run (rad, >= 0).
        max_correction: the learned correction's bound per input, in units of the family's
            input scale (for the arm: rad/s² of joint acceleration, > 0; inf: no bound).
        fallback_margin: a joint this far outside X's range switches the rest of the batch
            to the nominal law (rad, >= 0): a learned law that lets the arm run away.
        target_period: the exploratory motion picks a new joint target in X this often
            (robot time, s, > 0).
        motion_gain: the exploratory motion's LQR weight ratio (state : input, > 0).
        motion_integral: its integral action on the joints' error, a multiple of the LQR's
            position gain per second (>= 0): the law's own model error (friction, which
            the nominal law lacks, stalls the light wrist) would otherwise hold the arm
            off its targets.
        log_lcm: write every message of both channels to ``lcm.log`` in the run folder,
            in LCM's own log format (``lcm-logplayer`` replays it).
    """

    lcm_url: str = DEFAULT_LCM_URL
    status_channel: str = "IIWA_STATUS"
    command_channel: str = "IIWA_COMMAND"
    driver_channel: str = "IIWA_DRIVER_STATE"
    status_wait_s: float = 1.0
    status_timeout_s: float = 10.0
    safety_margin: float = 0.05
    fallback_margin: float = 0.25
    max_correction: float = 30.0
    target_period: float = 2.0
    motion_gain: float = 30.0
    motion_integral: float = 3.0
    log_lcm: bool = True

    def validate(self) -> "RobotConfig":
        """Check the settings; raise ConfigError naming the first bad one."""
        if not (isinstance(self.lcm_url, str) and "://" in self.lcm_url):
            raise checks.ConfigError(
                f"robot.lcm_url must be an LCM URL such as {DEFAULT_LCM_URL!r}, got "
                f"{self.lcm_url!r}"
            )
        for name in ("status_channel", "command_channel", "driver_channel"):
            value = getattr(self, name)
            if not (isinstance(value, str) and value):
                raise checks.ConfigError(
                    f"robot.{name} must be a non-empty channel name, got {value!r}"
                )
        for name in ("status_wait_s", "status_timeout_s", "target_period", "motion_gain"):
            checks.positive(f"robot.{name}", getattr(self, name))
        if not self.status_timeout_s > self.status_wait_s:
            raise checks.ConfigError(
                f"robot.status_timeout_s ({self.status_timeout_s}) must exceed "
                f"robot.status_wait_s ({self.status_wait_s})"
            )
        checks.non_negative("robot.safety_margin", self.safety_margin, "rad")
        checks.non_negative("robot.motion_integral", self.motion_integral)
        checks.non_negative("robot.fallback_margin", self.fallback_margin, "rad")
        checks.greater_than(
            "robot.max_correction", self.max_correction, 0, "input scale, inf: none"
        )
        return self
