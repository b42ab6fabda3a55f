"""The one way a command leaves the library for a robot: the learned correction bounded,
the safety filter, the effort limits; every intervention counted."""

from __future__ import annotations

import numpy as np

from fbl_drake import checks
from fbl_drake.learning.problem import LinearizationProblem
from fbl_drake.robot.robot_config import RobotConfig
from fbl_drake.systems.safety_filter import FilterVerdict, SafetyFilter

#: The half-life of the filter's slack (s of robot time): how long a prediction error
#: keeps widening the room the filter leaves.
SLACK_HALF_LIFE = 2.0


class RobotSafetyStop(RuntimeError):
    """No safe command was found (a joint past its braking curve), or the arm could not be
    brought back into X: collection or control stopped, the robot's watchdog holds the
    arm."""


def joint_names(problem: LinearizationProblem) -> tuple[str, ...]:
    """The joints' names (``joint 0``, ... where the family names no states)."""
    names = tuple(problem.factory.state_names() or ())
    m = problem.num_inputs
    return tuple(names[j] if j < len(names) else f"joint {j}" for j in range(m))


def MakeSafetyFilter(problem: LinearizationProblem, config: RobotConfig) -> SafetyFilter:
    """The safety filter of a joint-space family on a robot: its nominal model, the hold,
    the description's limits, ``robot.safety_margin`` and ``robot.brake_share``.

    Raises:
        ConfigError: if the family states no position or velocity limits, or
            ``robot.safety_margin`` leaves a joint no room inside its limits.
    """
    factory = problem.factory
    if factory.position_limits is None or factory.velocity_limits is None:
        raise checks.ConfigError(
            f"{factory.name} states no joint position or velocity limits "
            "(PlantFactory.position_limits, velocity_limits): a robot's safety filter "
            "needs both"
        )
    low, high = (np.asarray(limit, float) for limit in factory.position_limits)
    room = float(np.min(high - low))
    if not 2 * config.safety_margin < room:
        raise checks.ConfigError(
            f"robot.safety_margin {config.safety_margin:g} rad leaves no room inside the "
            f"narrowest joint range of {factory.name} ({room:.4g} rad): it must be < {room / 2:.4g}"
        )
    return SafetyFilter(
        problem.make_controller("nominal"),
        problem.reference.dt,
        factory.position_limits,
        factory.velocity_limits,
        factory.effort_limits,
        margin=config.safety_margin,
        brake_share=config.brake_share,
    )


class SafeCommands:
    """Every command sent to a robot, from any law, goes through :meth:`command`.

    In order: the learned correction clipped to ``robot.max_correction`` times the
    family's input scale (:meth:`bounded`, for a law with a correction; counted,
    ``correction_clipped``); the :class:`SafetyFilter` (a command that would take a joint
    past its limit minus ``robot.safety_margin``, braking included, or past its velocity
    limit, on the nominal model's prediction of the hold, is replaced by the nearest one
    that would not; counted, ``filtered_commands``); the effort limits. The nominal model
    is wrong (that is why a correction is learned), so every hold's prediction is checked
    against the status that ends it, and each joint's largest recent errors (position and
    rate, halving every :data:`SLACK_HALF_LIFE` s) are the filter's slack: a law that
    drives the arm where the model predicts badly gets a wider margin at once. When the filter
    finds no safe command, the caller sends the hardest braking one and raises
    :class:`RobotSafetyStop` with the reason :meth:`command` gives: the joint, where it is
    against its limit, its rate; or, when each joint alone could be kept inside but not all
    of them at once within the effort limits, the joint whose torque that would take
    beyond its limit and the joint nearest its position limit.

    Args:
        problem: the learning problem (nominal model, limits, input scale).
        config: ``robot.*``.
    """

    def __init__(
        self,
        problem: LinearizationProblem,
        config: RobotConfig,
    ):
        self.problem, self.config = problem, config
        self.filter = MakeSafetyFilter(problem, config)
        self._limits = problem.factory.effort_limits
        self._bound = config.max_correction * problem.input_scale
        self._names = joint_names(problem)
        self.correction_clipped = self.filtered_commands = 0
        m, dt = problem.num_inputs, problem.reference.dt
        self._slack = (np.zeros(m), np.zeros(m))
        self._decay = 0.5 ** (dt / SLACK_HALF_LIFE)
        self._dt = dt
        self._prediction: tuple[float, np.ndarray] | None = None

    @property
    def slack(self) -> tuple[np.ndarray, np.ndarray]:
        """The filter's current (position, rate) slack per joint (rad, rad/s)."""
        return self._slack

    def _update_slack(self, time: float, x: np.ndarray) -> None:
        """Widen the slack by the error of the last hold's prediction, if this status ends
        that hold."""
        q_slack, v_slack = self._slack[0] * self._decay, self._slack[1] * self._decay
        if self._prediction is not None and abs(time - self._prediction[0] - self._dt) < 1e-4:
            error = np.abs(np.asarray(x, float) - self._prediction[1])
            m = len(q_slack)
            q_slack, v_slack = np.maximum(q_slack, error[:m]), np.maximum(v_slack, error[m:])
        self._slack = (q_slack, v_slack)

    def bounded(self, u_hat: np.ndarray, correction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``u_hat`` with its learned part ``correction`` (the correction the law added,
        after any blending) clipped to ``robot.max_correction`` x the input scale, and
        that clipped correction: (u, the correction in u)."""
        clipped = np.clip(correction, -self._bound, self._bound)
        if np.any(clipped != correction):
            self.correction_clipped += 1
            return u_hat - correction + clipped, clipped
        return u_hat, correction

    def command(
        self,
        time: float,
        x: np.ndarray,
        u: np.ndarray,
        correction: np.ndarray | None = None,
        decoupling: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, str | None]:
        """For input ``u`` at state ``x`` and robot time ``time``: (the command to log, the
        command to send, which is the logged one clipped to the effort limits, and None or
        the reason of the :class:`RobotSafetyStop` the caller raises once it has sent
        the command: no command keeps the joints inside their limits, and the one to
        send brakes as hard as it can).

        ``correction``, the learned part of ``u`` (:meth:`bounded`'s) as far as the data
        cover it (the trusted correction: an untrusted one is not passed), is the torque
        the law has learned the nominal model misses: the hold is predicted on the nominal
        model driven by ``u - correction``, and a replaced command keeps it. Predicted on
        ``u`` itself, a correction that overcomes friction the model lacks is predicted
        to fling the joint (on the stand-in's light wrist, 0.1 N m of Coulomb friction
        is 100 rad/s^2 on its 1e-3 kg m^2): the prediction's errors widen the slack
        until the filter replaces the commands of a law that works (measured: 4,598
        replaced in a run of 41,667 transitions, against 1,139 with a less trusted law).
        A correction that is wrong shows in the errors of this prediction all the same,
        and the slack widens; an untrusted one, judged as part of the model, flung the
        shoulder at 2.7 rad/s within 150 transitions of a degree-1 fit.

        ``decoupling`` is the filter's model at ``x`` (``filter.CalcDecoupling``) when the
        caller evaluated it for its own law (None: evaluated here)."""
        self._update_slack(time, x)
        if correction is None:
            verdict = self.filter.Filter(x, u, self._slack, decoupling)
            u_safe = verdict.u_safe
        else:
            verdict = self.filter.Filter(x, u - correction, self._slack, decoupling)
            u_safe = verdict.u_safe + correction if verdict.intervened else u
        self._prediction = (time, verdict.predicted)
        if verdict.intervened:
            self.filtered_commands += 1
        sent = u_safe if self._limits is None else np.clip(u_safe, -self._limits, self._limits)
        return u_safe, sent, self._stop_reason(time, x, verdict) if verdict.unsafe else None

    def _stop_reason(self, time: float, x: np.ndarray, verdict: FilterVerdict) -> str:
        if verdict.coupled:
            return self._coupled_reason(time, x, verdict)
        j = verdict.joint
        where, upward = self._where(x, j)
        return (
            f"safety stop at t={time:.3f} s: {where}; no command keeps it {self._room(j)} "
            f"inside (its hardest braking was sent){self._braking(x, j, upward)}; the "
            "robot's watchdog holds the arm"
        )

    def _coupled_reason(self, time: float, x: np.ndarray, verdict: FilterVerdict) -> str:
        """Each joint's bounds could be kept alone, not all at once within the effort
        limits: the joint whose torque they ask most beyond its limit, and the joint
        nearest its position limit (where the bounds come from)."""
        j, m = verdict.joint, self.problem.num_inputs
        low, high = (np.asarray(limit, float) for limit in self.problem.factory.position_limits)
        q = np.asarray(x, float)[:m]
        nearest = int(np.argmin(np.minimum(high - q, q - low)))
        torque = float(verdict.u_safe[j])  # on the nominal model, before the clip
        return (
            f"safety stop at t={time:.3f} s: no torques within the effort limits give every "
            "joint an acceleration that keeps it inside its limits, all at once (the inertia "
            "couples the joints): at the accelerations nearest the command's within those "
            f"bounds, {self._names[j]} would need {torque:.4g} N m against its effort limit "
            f"of {float(self._limits[j]):g} N m; the joint nearest its limit: "
            f"{self._where(x, nearest)[0]} (the filter keeps it {self._room(nearest)} "
            "inside); the hardest braking within the effort limits was sent; the robot's "
            "watchdog holds the arm"
        )

    def _where(self, x: np.ndarray, j: int) -> tuple[str, bool]:
        """Where joint j is against its nearer limit (its name, position, distance and
        rate), and whether that limit is the upper one."""
        m = self.problem.num_inputs
        low, high = (np.asarray(limit, float)[j] for limit in self.problem.factory.position_limits)
        q, rate = float(x[j]), float(x[m + j])
        limit = high if abs(high - q) <= abs(q - low) else low
        past = q - limit if limit == high else limit - q
        where = (
            f"{past:.3g} rad past its limit {limit:.4f}"
            if past > 0
            else f"{-past:.3g} rad inside its limit {limit:.4f}"
        )
        return (
            f"{self._names[j]} at {q:.4f} rad is {where} rad, moving at {rate:.3g} rad/s",
            limit == high,
        )

    def _room(self, j: int) -> str:
        """The room the filter keeps joint j inside its limits: the margin and the slack."""
        room = f"robot.safety_margin {self.config.safety_margin:g} rad"
        slack = float(self._slack[0][j])
        if slack > 0:
            room += f" + {slack:.3g} rad of slack (the model's recent prediction errors)"
        return room

    def _braking(self, x: np.ndarray, j: int, upward: bool) -> str:
        """What the effort limit leaves joint j to brake with toward its upper (``upward``)
        or lower limit on the nominal model, when the joint moves that way: a stop far
        inside the limits comes from there (a gravity torque on the model beyond the
        effort limit, say)."""
        rate = float(x[self.problem.num_inputs + j])
        if self._limits is None or (rate > 0) != upward or rate == 0:
            return ""
        beta, alpha = self.filter.CalcDecoupling(x)
        effort, hold, inertia = float(self._limits[j]), float(beta[j]), float(alpha[j, j])
        # The hardest braking toward the upper limit is the most negative acceleration.
        brake = ((-effort - hold) if upward else (effort - hold)) / inertia
        braking = -brake if upward else brake
        what = (
            f"brakes it at {braking:.3g} rad/s^2 at most"
            if braking > 0
            else f"cannot brake it: the hardest braking still accelerates it toward that "
            f"limit at {-braking:.3g} rad/s^2"
        )
        return (
            f"; within its effort limit of {effort:g} N m the nominal model, whose torque "
            f"for no acceleration there is {hold:.4g} N m, {what}"
        )

    def statistics(self) -> dict[str, float]:
        return {
            "correction_clipped": self.correction_clipped,
            "filtered_commands": self.filtered_commands,
            "filter_slack_max_rad": float(np.max(self._slack[0])),
        }
