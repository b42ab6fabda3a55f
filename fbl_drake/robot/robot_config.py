"""The settings ``robot.*``: where the robot is on LCM and how the learner treats it."""

import dataclasses
from dataclasses import dataclass, field

from fbl_drake import checks

#: The robot's own motions during collection (``robot.motion``).
MOTIONS = ("min-jerk", "bounce", "designed")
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
        lcm_urls: several robots feeding one learner, each on a bus of its own (two or
            more distinct URLs; ``--lcm`` repeated): each robot collects a shard of every
            batch, and all of them feed one transition log and one fit. Empty (the
            default): the one robot on ``lcm_url``.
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
        safety_margin: the safety filter keeps every joint this far inside its limits,
            braking included (rad, >= 0); a joint it cannot keep there stops the run.
        brake_share: the share of each joint's effort limit (beyond what holds it against
            the nominal model's drift) the safety filter counts on for braking ((0, 1]).
        position_tolerance: a status whose joint is beyond its limits by more than this is
            refused (rad, >= 0).
        rate_factor: a status whose joint rate exceeds this multiple of the description's
            velocity limit is refused (> 0).
        clock_window: how far ahead of the last accepted status a status may be (robot
            time, s, > 0; 20 status periods), besides ``max_clock_rate`` times the wall
            time since the last one could have arrived.
        max_clock_rate: robot seconds per wall second the robot's clock may advance
            between statuses (> 0; a real robot runs at 1, the stand-in up to about 10).
        clock_resync: statuses in a row that agree with each other and not with the clock
            re-synchronise it (a driver that restarted; >= 2); also how many the learner
            waits for before it believes the robot's clock at all.
        return_timeout_s: robot time the nominal law has to bring the arm back into X
            before a batch (s, > 0); a run that cannot stops safely.
        trust_coverage: collection and ``control`` blend the learned correction toward
            zero where the (x, v) lie far from the transitions the law learned from (their
            leverage under those transitions' Gram matrix, ``TrustedCorrection``'s
            weights; ``control`` takes it at the fit's own ridge, collection at G's small
            eps): a law learned from little data is then the nominal law away from its
            data.
        settle_tolerance: ``control`` scores a run only if settling ended this close to the
            start state (the largest joint error, rad, > 0). Measured on the stand-in after
            3 s, against an LQR law without integral action: the ideal law leaves the
            light wrist 0.18 rad off (its Coulomb friction), the nominal law the
            gravity-loaded shoulder 0.47 rad off (its model's errors); an arm left far
            from the start (a wrist at 2.96 rad against 0.25) is refused.
        max_correction: the learned correction's bound per input, in units of the family's
            input scale (for the arm: rad/s² of joint acceleration, > 0; inf: no bound).
        authority_floor: with the trust, the share of the nominal law's gain alpha(x) (the
            nominal mass matrix, for y = q) the learned law keeps along every v: where the
            correction's gain in v would take v^T (alpha + that gain) v below this share
            of v^T alpha v, it is raised along those directions to this share
            (``authority_repair``; counted, ``authority_floored``). A fit can make the
            law's gain indefinite where its data are few; there the law pushes a joint
            against the v it is asked for (< 1; -.inf: off).
        fallback_margin: a joint this far outside X's range has its input's correction
            taken away, the nominal law on that input (rad, >= 0): a learned law that lets
            the arm run away. With the trust (``trust_coverage``; the correction beyond X
            is then the nearest state's in X), only at the steps where such a joint still
            moves away from X. Without, while the law changes as the arm moves, until the
            next proposal taken (fitted on the run-away too); otherwise for the rest of the
            batch. Only that joint's input loses its correction: the others keep theirs
            (measured on the stand-in: the shoulder's learned gravity correction of 34 N m
            dropped for a wrist beyond X flung the shoulder to 1.9 rad/s).
        motion: the robot's own motion during collection: ``designed`` (the default,
            below), ``min-jerk`` (minimum-jerk segments between targets drawn in X,
            ``ExploratoryMotion``) or ``bounce``
            (rates drawn over X's rate range, each joint bouncing through X's box,
            ``BouncingMotion``) or ``designed`` (minimum-jerk segments, each chosen among
            ``design_candidates`` random ones for the most it adds to the log-determinant
            of the Gram matrix of the transitions learned from, among those the safety
            filter accepts, ``DesignedMotion``; needs ``update_every`` > 0; with another
            learner than least squares, ``min-jerk``, said on the log).
        design_candidates: candidate segments drawn for each one ``designed`` takes (>= 1).
        target_period: the exploratory motion picks a new joint target in X this often
            (robot time, s, > 0; ``bounce``: the longest hold of a drawn rate).
        motion_gain: the exploratory motion's LQR weight ratio (state : input, > 0).
        motion_inset: the share of X's joint range kept clear at each side of the box the
            motion's targets are drawn in ([0, 0.5)). The visited Gram matrix's smallest
            eigenvalue is set by how far the positions spread (the near-dependence of 1,
            cos q and sin q over a joint's range grows as the range's fourth power):
            measured on the nominal motion's paths, a box shrunk by 10 % at each side left
            the condition number 5.6 x X x V's, the whole box 1.1 x; on the stand-in the
            whole box raised the smallest eigenvalue 1.4-1.8 x.
        recentre_margin: how far beyond X's joint range a joint goes before the motion
            turns the whole arm back to X's centre (rad, >= 0; 0: at once). Nearer, the
            motion goes on to its next target, which lies in X. With targets in the
            whole box, a segment that ends at X's edge overshoots it a little (half of
            the 290-340 excursions of a 41,667-transition run went less than 0.035 rad
            beyond); turning back at each sent all seven joints to the centre for at
            least 2 s, over a quarter of the run, which narrowed the positions' spread
            (standard deviation 0.22-0.25 rad on X's 1 rad ranges, against 0.289 for
            X's uniform) and with it the visited Gram matrix's smallest eigenvalue (the
            near-dependence of 1, cos q and sin q over a joint's range goes as the
            spread's fourth power).
            Measured on the stand-in: at 0.05, positions with a standard deviation of
            0.23-0.27 rad and lambda_min per transition 8.2-8.9e-6 in three runs,
            against 4.5-5.5e-6 at 0.
        motion_integral: its integral action on the joints' error, a multiple of the LQR's
            position gain per second (>= 0): the law's own model error (friction, which
            the nominal law lacks, stalls the light wrist) would otherwise hold the arm
            off its targets. Its closed loop on the sampled double integrator, with the
            default ``motion_gain``, has a damping ratio of 0.41 at 1 (0.14 at 3, which
            rings at 0.26 Hz, the rate at which the segments change the model's error,
            and doubles the feedback's answer to it there). Measured on the stand-in,
            the visited Gram matrix's largest eigenvalue per transition was 48-53 in
            three of four runs at 1 (81 in the fourth, set by one overshoot beyond X's
            edge), against 80 and 127 in two at 3.
        update_every: learning while the arm moves: a least-squares fit of every
            transition so far is proposed every this many transitions and used from then
            on if it beats the law in use on the most recent ``update_holdout``
            transitions (0: the law changes only between rounds; only for least squares,
            whose rounds still refit everything for the run's result, while the robot
            keeps the last proposal taken).
        update_holdout: the most recent transitions a proposal is judged on (>= 1, less
            than ``update_every``).
        coverage_target: collection stops, and training after that round, once the Gram
            matrix of the transitions learned from has full rank and a condition number
            at most this (a coverage certificate instead of a count; 0: off; checked at
            each proposal).
        log_lcm: write every message of both channels to ``lcm.log`` in the run folder,
            in LCM's own log format (``lcm-logplayer`` replays it).
    """

    lcm_url: str = DEFAULT_LCM_URL
    lcm_urls: list[str] = field(default_factory=list)
    status_channel: str = "IIWA_STATUS"
    command_channel: str = "IIWA_COMMAND"
    driver_channel: str = "IIWA_DRIVER_STATE"
    status_wait_s: float = 1.0
    status_timeout_s: float = 10.0
    safety_margin: float = 0.05
    brake_share: float = 0.5
    position_tolerance: float = 0.1
    rate_factor: float = 5.0
    clock_window: float = 0.1
    max_clock_rate: float = 20.0
    clock_resync: int = 5
    return_timeout_s: float = 30.0
    settle_tolerance: float = 0.6
    trust_coverage: bool = True
    fallback_margin: float = 0.25
    max_correction: float = 30.0
    authority_floor: float = 0.25
    motion: str = "designed"
    design_candidates: int = 16
    target_period: float = 2.0
    motion_gain: float = 30.0
    motion_inset: float = 0.0
    recentre_margin: float = 0.05
    motion_integral: float = 1.0
    update_every: int = 1000
    update_holdout: int = 200
    coverage_target: float = 0.0
    log_lcm: bool = True

    @property
    def urls(self) -> list[str]:
        """Every robot's bus: ``lcm_urls``, or ``[lcm_url]``."""
        return list(self.lcm_urls) or [self.lcm_url]

    def for_robot(self, index: int) -> "RobotConfig":
        """These settings for robot ``index`` of :attr:`urls` alone."""
        return dataclasses.replace(self, lcm_url=self.urls[index], lcm_urls=[])

    def validate(self, prefix: str = "robot") -> "RobotConfig":
        """Check the settings; raise ConfigError naming the first bad one (its full key
        under ``prefix``); returns self."""
        if not (isinstance(self.lcm_url, str) and "://" in self.lcm_url):
            raise checks.ConfigError(
                f"{checks.key(prefix, 'lcm_url')} must be an LCM URL such as {DEFAULT_LCM_URL!r}, got "
                f"{self.lcm_url!r}"
            )
        self._validate_urls(prefix)
        for name in ("status_channel", "command_channel", "driver_channel"):
            value = getattr(self, name)
            if not (isinstance(value, str) and value):
                raise checks.ConfigError(
                    f"{checks.key(prefix, name)} must be a non-empty channel name, got {value!r}"
                )
        for name in (
            "status_wait_s", "status_timeout_s", "target_period", "motion_gain",
            "rate_factor", "clock_window", "max_clock_rate", "return_timeout_s",
            "settle_tolerance",
        ):  # fmt: skip
            checks.positive(checks.key(prefix, name), getattr(self, name))
        if not self.status_timeout_s > self.status_wait_s:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'status_timeout_s')} ({self.status_timeout_s}) must exceed "
                f"{checks.key(prefix, 'status_wait_s')} ({self.status_wait_s})"
            )
        checks.non_negative(checks.key(prefix, "safety_margin"), self.safety_margin, "rad")
        checks.non_negative(checks.key(prefix, "motion_integral"), self.motion_integral)
        checks.non_negative(checks.key(prefix, "recentre_margin"), self.recentre_margin, "rad")
        inset = checks.at_least(checks.key(prefix, "motion_inset"), self.motion_inset, 0)
        if not inset < 0.5:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'motion_inset')} must be a share of X's joint range in "
                f"[0, 0.5), got {inset!r}"
            )
        checks.one_of(checks.key(prefix, "motion"), self.motion, MOTIONS)
        checks.non_negative(
            checks.key(prefix, "position_tolerance"), self.position_tolerance, "rad"
        )
        checks.integer(checks.key(prefix, "clock_resync"), self.clock_resync, minimum=2)
        brake = checks.positive(checks.key(prefix, "brake_share"), self.brake_share)
        if brake > 1:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'brake_share')} must be in (0, 1], got {self.brake_share!r}"
            )
        checks.non_negative(checks.key(prefix, "fallback_margin"), self.fallback_margin, "rad")
        checks.greater_than(
            checks.key(prefix, "max_correction"), self.max_correction, 0, "input scale, inf: none"
        )
        floor = self.authority_floor
        if not (isinstance(floor, int | float) and not isinstance(floor, bool) and floor < 1):
            raise checks.ConfigError(
                f"{checks.key(prefix, 'authority_floor')} must be a number < 1 (-.inf: off), "
                f"got {floor!r}"
            )
        self._validate_learning(prefix)
        return self

    def _validate_learning(self, prefix: str) -> None:
        """The settings of learning while the arm moves and of the designed motion."""
        checks.integer(checks.key(prefix, "design_candidates"), self.design_candidates)
        checks.non_negative(checks.key(prefix, "coverage_target"), self.coverage_target)
        if self.coverage_target and not self.update_every:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'coverage_target')} is checked at each proposal of learning while the "
                f"arm moves: it needs {checks.key(prefix, 'update_every')} > 0"
            )
        checks.integer(checks.key(prefix, "update_every"), self.update_every, minimum=0)
        if self.motion == "designed" and not self.update_every:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'motion')}=designed chooses segments by the Gram matrix of what the "
                f"law learns from while the arm moves: it needs {checks.key(prefix, 'update_every')} > 0"
            )
        if self.update_every:
            checks.integer(checks.key(prefix, "update_holdout"), self.update_holdout, minimum=1)
            if not self.update_holdout < self.update_every:
                raise checks.ConfigError(
                    f"{checks.key(prefix, 'update_holdout')} ({self.update_holdout}) must be less than "
                    f"{checks.key(prefix, 'update_every')} ({self.update_every})"
                )

    def _validate_urls(self, prefix: str) -> None:
        urls, key = self.lcm_urls, checks.key(prefix, "lcm_urls")
        if urls == []:  # one robot, on lcm_url
            return
        if not isinstance(urls, list):
            raise checks.ConfigError(f"{key} must be a list of LCM URLs, got {urls!r}")
        for url in urls:
            if not (isinstance(url, str) and "://" in url):
                raise checks.ConfigError(
                    f"{key} must hold LCM URLs such as {DEFAULT_LCM_URL!r}, got {url!r}"
                )
        repeated = sorted({url for url in urls if urls.count(url) > 1})
        if repeated:
            raise checks.ConfigError(
                f"{key} names {repeated[0]!r} twice: each robot needs a bus of its own (two "
                "robots on one bus would answer each other's statuses)"
            )
        if len(urls) < 2:
            raise checks.ConfigError(
                f"{key} is for two robots or more, got {urls!r}; one robot's bus is "
                f"{checks.key(prefix, 'lcm_url')}"
            )
