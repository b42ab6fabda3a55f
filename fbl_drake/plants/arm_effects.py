"""The unmodelled effects of the simulated arm, as experiment settings."""

import functools
import math
from dataclasses import dataclass, field
from typing import Self

import numpy as np

from fbl_drake import checks
from fbl_drake.plants.arm_plant import LINKS, NUM_JOINTS, ArmParams


@dataclass
class ArmEffects:
    """What the simulated arm has that the description lacks: each effect documented,
    configurable, seeded and switchable off (``-o arm.effects=[]`` gives the description);
    and, the one setting of the ``arm`` section that is not an effect, where X puts the
    joints (``joint_range``).

    Read by Drake's typed YAML loader as ``ExperimentConfig.arm`` (so this module has no
    ``from __future__ import annotations``).

    Attributes:
        effects: the effects that are on, any of ``actuator_lag``, ``springs``,
            ``friction``, ``inertial_errors`` (:data:`SIMULATED_EFFECTS`: the in-process
            arm's), and ``timing``, the stand-in robot's alone (``python -m fbl_drake robot
            arm``, which turns it on by default): each command reaches the actuators
            ``command_latency`` + U(-``period_jitter``, ``period_jitter``) s (at least 0)
            after the status it answers (its ``utime``; at once, counted late, if it
            arrives after that), at the next plant step, in the order it arrived (the
            paper's "minor timing inconsistency" of its middleware). Counting from the
            status rather than from the arrival makes the loop's delay the effect's alone
            while the learner keeps up, whatever the real-time rate and the machine's load.
        actuator_bandwidth: the torque loop's bandwidth (Hz, > 0): first-order lag with
            time constant 1 / (2 pi f) between the held command and the joint torque.
        stiffness: joint springs (N·m/rad, >= 0) per joint; the default is a
            gravity-assist spring at s1 and a weak one at e1 (an assumption, not from the
            facts sheet).
        rest_angles: the springs' rest angles (rad).
        viscous: viscous friction (N·m·s/rad, >= 0) per joint, beyond the description's
            0.7 damping.
        coulomb: Coulomb friction (N·m, >= 0) per joint.
        friction_smoothing: Coulomb ramp half-width (rad/s, > 0).
        mass_error: each link's mass (and inertia) times 1 + U(-e, e) (0 <= e < 1).
        com_error: each link's centre of mass moved by U(-e, e) m per axis (>= 0).
        command_latency: the ``timing`` effect's mean delay of a command (s, >= 0).
        period_jitter: the ``timing`` effect's spread of that delay (s, >= 0; uniform).
        seed: the seed of the inertial errors (and of the stand-in's command delays).
        joint_range: X's joint angles are uniform within ``joint_range`` (rad, > 0) of
            ``ArmFactory.reference_centre``, inside the joint limits less their margin
            (``.inf``, the default: the whole range inside the limits).
        time_step: how the arm is simulated, not what it models: the step of its discrete
            MultibodyPlant (s, > 0; it must divide the hold period ``dt``), or 0 for the
            continuous plant under the error-controlled integrator (:class:`ArmPlant`;
            docs/arm.md compares the two).
    """

    effects: list[str] = field(
        default_factory=lambda: ["actuator_lag", "springs", "friction", "inertial_errors"]
    )
    actuator_bandwidth: float = 20.0
    stiffness: list[float] = field(default_factory=lambda: [0.0, 30.0, 0.0, 5.0, 0.0, 0.0, 0.0])
    rest_angles: list[float] = field(default_factory=lambda: [0.0, -1.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    viscous: list[float] = field(default_factory=lambda: [0.5, 0.5, 0.5, 0.3, 0.1, 0.1, 0.05])
    coulomb: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0, 0.5, 0.2, 0.2, 0.1])
    friction_smoothing: float = 0.2
    mass_error: float = 0.15
    com_error: float = 0.01
    command_latency: float = 0.002
    period_jitter: float = 0.001
    seed: int = 0
    joint_range: float = math.inf
    time_step: float = 0.002

    SIMULATED_EFFECTS = ("actuator_lag", "springs", "friction", "inertial_errors")
    EFFECTS = (*SIMULATED_EFFECTS, "timing")

    def validate(self, prefix: str = "arm", stand_in: bool = False) -> Self:
        """Check the settings; raise ConfigError naming the first bad one.

        Args:
            prefix: the settings' key in the experiment config (``arm``).
            stand_in: the settings are the stand-in robot's, which simulates ``timing``
                (elsewhere, ``timing`` in ``effects`` is an error).
        """
        key = functools.partial(checks.key, prefix)
        unknown = [e for e in self.effects if e not in self.EFFECTS]
        if unknown or len(set(self.effects)) != len(self.effects):
            raise checks.ConfigError(
                f"{key('effects')} {self.effects!r} must be distinct names from {self.EFFECTS}"
            )
        if "timing" in self.effects and not stand_in:
            raise checks.ConfigError(
                f"{key('effects')}: the timing effect is the stand-in robot's (python -m fbl_drake "
                "robot arm); the arm simulated in this process applies each command at its "
                f"hold's instant exactly: remove timing from {key('effects')}"
            )
        for name in ("command_latency", "period_jitter"):
            checks.non_negative(key(name), getattr(self, name), "s")
        if not (math.isfinite(self.actuator_bandwidth) and self.actuator_bandwidth > 0):
            raise checks.ConfigError(
                f"{key('actuator_bandwidth')} must be finite and > 0 (Hz), got "
                f"{self.actuator_bandwidth}; remove actuator_lag from {key('effects')} to switch "
                "the lag off"
            )
        if not (0 <= self.mass_error < 1):
            raise checks.ConfigError(
                f"{key('mass_error')} must be in [0, 1) (a relative error; 1 or more can make a "
                f"mass non-positive), got {self.mass_error}"
            )
        checks.non_negative(key("com_error"), self.com_error, "m")
        if not self.joint_range > 0:  # also NaN
            raise checks.ConfigError(
                f"{key('joint_range')} must be > 0 (rad; .inf for the whole joint range), got "
                f"{self.joint_range}"
            )
        checks.non_negative(key("time_step"), self.time_step, "s; 0 for the continuous plant")
        try:
            self.to_params()
        except ValueError as error:
            raise checks.ConfigError(str(error).replace("ArmParams.", f"{prefix}.")) from None
        return self

    def check_hold(self, dt: float) -> None:
        """Check that ``time_step`` divides the hold period ``dt`` (s): the discrete plant
        steps at every change of the held command (0, the continuous plant, always does).

        Raises:
            ConfigError: naming ``arm.time_step`` and ``dt``.
        """
        if self.time_step == 0:
            return
        steps = dt / self.time_step
        if abs(steps - round(steps)) > 1e-9 * max(steps, 1.0) or round(steps) < 1:
            raise checks.ConfigError(
                f"arm.time_step {self.time_step:g} s must divide the hold period dt "
                f"{dt:g} s (dt / time_step = {steps:.6g} is not a whole number)"
            )

    def to_params(self) -> ArmParams:
        """The true arm's parameters (the inertial errors drawn from ``seed``)."""
        on = set(self.effects)
        rng = np.random.default_rng([self.seed, 8])
        factors = 1.0 + rng.uniform(-self.mass_error, self.mass_error, len(LINKS))
        offsets = rng.uniform(-self.com_error, self.com_error, (len(LINKS), 3))
        zeros, default = (0.0,) * NUM_JOINTS, ArmParams()
        return ArmParams(
            mass_factors=tuple(factors.tolist())
            if "inertial_errors" in on
            else default.mass_factors,
            com_offsets=tuple(map(tuple, offsets.tolist()))
            if "inertial_errors" in on
            else default.com_offsets,
            stiffness=tuple(map(float, self.stiffness)) if "springs" in on else zeros,
            rest_angles=tuple(map(float, self.rest_angles)) if "springs" in on else zeros,
            viscous=tuple(map(float, self.viscous)) if "friction" in on else zeros,
            coulomb=tuple(map(float, self.coulomb)) if "friction" in on else zeros,
            friction_smoothing=float(self.friction_smoothing),
            actuator_bandwidth=float(self.actuator_bandwidth) if "actuator_lag" in on else None,
        )
