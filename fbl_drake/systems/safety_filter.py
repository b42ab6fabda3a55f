"""The safety filter between any law and a robot: commands that would take a joint past its
limits are replaced by the nearest ones that do not."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from pydrake.solvers import ClarabelSolver, MathematicalProgram
from pydrake.systems.framework import BasicVector, Context, LeafSystem
from scipy.linalg.lapack import dgesv, dgetrs

from fbl_drake import checks
from fbl_drake.systems.linearizing_controller import LinearizingController

#: Joint accelerations within this much of a bound are within it (rad/s^2).
ACCELERATION_TOLERANCE = 1e-9


class _Bounds(NamedTuple):
    """Per joint (lists): the accelerations allowed (``low``, ``high``), whether none
    keeps the joint inside (``unsafe``), whether the command's is outside them
    (``outside``), the hold's phi_1, phi_2 and q + q' dt (``coast``)."""

    low: list
    high: list
    unsafe: list
    outside: list
    phi1: list
    phi2: list
    coast: list


@dataclass(frozen=True)
class FilterVerdict:
    """What the filter made of one command.

    Attributes:
        u_safe: the command to send (``u`` itself, unchanged, when it was safe).
        intervened: the command was replaced.
        unsafe: no command keeps every joint inside: ``u_safe`` brakes the worst joint as
            hard as the position bound asks (the caller stops).
        joint: the first joint the filter acted on (None when it passed the command);
            when ``coupled``, the joint whose torque is furthest past its effort limit.
        acceleration: the joint accelerations of ``u`` on the nominal model.
        bounds: the (lower, upper) joint accelerations the filter allowed.
        predicted: the state the nominal model predicts at the hold's end under
            ``u_safe`` clipped to the effort limits (what the robot is sent).
        coupled: unsafe although every joint's bounds alone can be kept: no torques
            within the effort limits give all the joints accelerations within their
            bounds at once (the inertia couples them).
    """

    u_safe: np.ndarray
    intervened: bool
    unsafe: bool
    joint: int | None
    acceleration: np.ndarray
    bounds: tuple[np.ndarray, np.ndarray]
    predicted: np.ndarray
    coupled: bool = False


class SafetyFilter(LeafSystem):
    """x, u -> u_safe: a command that would take a joint past its limits minus ``margin``,
    or past its velocity limit, within one hold, is replaced by the nearest one that would
    not.

    The prediction is the nominal model's over the hold ``dt`` with u held: the command's
    joint accelerations a = alpha(x)^-1 (u - beta(x)) (the nominal linearizing law u =
    beta + alpha v, with v = q'' for y = q), decaying over the hold with each joint's own
    damping (lambda_j = d_j / alpha_jj, d_j the nominal model's joint damping, read from
    beta at rest), so q'(dt) = q' + a phi_1 and q(dt) = q + q' dt + a phi_2 with phi_1 =
    (1 - e^(-lambda dt)) / lambda and phi_2 = (dt - phi_1) / lambda (dt and dt^2/2 without
    damping): the light wrist, whose damping dominates its inertia, moves at its steady
    rate within a millisecond and is predicted so. Each joint's accelerations are bounded:

    - the velocity limit at the hold's end, |q'(dt)| <= the velocity limit;
    - the position limits with braking: the stopping point at the hold's end, q(dt) +
      q'(dt)|q'(dt)| / (2 b_j), within [lower + margin, upper - margin], where b_j =
      ``brake_share`` x (effort limit -+ beta_j(x)) / alpha_jj is the deceleration the
      joint can surely have toward that limit (its effort limit less what holds it
      against the drift, which helps braking one way and hinders it the other).

    A command within every bound passes unchanged; otherwise it is replaced by the
    nearest command in joint accelerations (the units of the law's v) whose accelerations
    are within the bounds and whose torques are within the effort limits: a small QP,
    min |a - a_cmd|^2 over lower <= a <= upper and -effort <= beta + alpha a <= effort,
    solved by Drake's Clarabel (about 70 us; a clip of each joint's acceleration alone
    would move the other joints' torques through alpha's coupling, past their effort
    limits, and the robot would apply another command than the one predicted);
    u_safe = beta + alpha a_safe (``intervened`` 1). Where the velocity bound and the
    position bound conflict, the position bound wins. When a
    joint's position bounds cross (no command keeps it inside), or no torques within the
    effort limits give accelerations within the bounds, ``unsafe`` is 1: the caller sends
    u_safe (the bounds' accelerations as far as the effort limits allow), and stops; so does one whose bound asks for more acceleration than the joint surely has
    that way ((effort limit -+ beta_j) / alpha_jj). :meth:`Filter` takes a per-joint ``slack`` too: room the caller adds to the
    margin and takes from the velocity limits for what the model does not predict (the
    robot path's :class:`~fbl_drake.robot.safe_commands.SafeCommands` sets it from the
    prediction errors it measured on the last holds).

    Ports:
        x (input): the state (q, q'), size 2 q.
        u (input): the command, size q.
        u_safe (output): the command to send, size q.
        intervened (output): 1 if the command was replaced, else 0 (size 1).
        unsafe (output): 1 if no command keeps every joint inside, else 0 (size 1).

    Args:
        controller: the nominal linearizing law of y = q (x = (q, q'), one input per
            joint): the model the filter predicts with.
        dt: the hold (s, > 0).
        position_limits: (lower, upper) joint limits (rad).
        velocity_limits: joint velocity limits (rad/s, > 0).
        effort_limits: joint effort limits (> 0), or None (no braking term: the bound is
            the hold's end alone).
        margin: how far inside its limits each joint is kept (rad, >= 0).
        brake_share: the share of the free effort counted on for braking ((0, 1]).

    Raises:
        ValueError: for a law that is not of y = q, or bad limits.
    """

    def __init__(
        self,
        controller: LinearizingController,
        dt: float,
        position_limits: tuple[np.ndarray, np.ndarray],
        velocity_limits: np.ndarray,
        effort_limits: np.ndarray | None = None,
        margin: float = 0.05,
        brake_share: float = 0.5,
    ):
        super().__init__()
        n, m = controller.num_states, controller.num_inputs
        if not (n == 2 * m and controller.num_outputs == m):
            raise ValueError(
                "the safety filter needs a law of y = q with one input per joint (x = (q, "
                f"q')); got {n} states, {m} inputs and {controller.num_outputs} outputs"
            )
        self._law, self._m = controller, m
        self._dt = checks.positive("dt", dt, "s")
        self._margin = checks.non_negative("margin", margin, "rad")
        self._share = checks.positive("brake_share", brake_share)
        low, high = (np.asarray(limit, float).reshape(-1) for limit in position_limits)
        self._low, self._high = low + self._margin, high - self._margin
        self._velocity = np.asarray(velocity_limits, float).reshape(-1)
        for name, value in (("position limits", low), ("velocity_limits", self._velocity)):
            if value.shape != (m,):
                raise ValueError(f"{name} must have {m} entries, got {value.size}")
        if np.any(self._low >= self._high):
            raise ValueError(f"margin {margin} leaves a joint no room inside its limits")
        if not np.all(self._velocity > 0):
            raise ValueError(f"velocity_limits must be > 0, got {self._velocity}")
        self._effort = None if effort_limits is None else np.asarray(effort_limits, float)
        self._damping = self._joint_damping()
        # What every verdict uses, computed once: a joint's slack leaves it at least a tenth
        # of its room and of its velocity limit; the per-joint figures as Python floats.
        self._most_room = 0.45 * (self._high - self._low)
        self._least_velocity = 0.1 * self._velocity
        self._effort_list = None if self._effort is None else self._effort.tolist()
        self._least_effort = None if self._effort is None else -self._effort
        # The replacement's QP, built once; each call updates its coefficients.
        self._program = MathematicalProgram()
        a = self._program.NewContinuousVariables(m, "a")
        self._cost = self._program.AddQuadraticErrorCost(np.eye(m), np.zeros(m), a)
        self._box = self._program.AddBoundingBoxConstraint(-np.ones(m), np.ones(m), a)
        self._torques = None
        if self._effort is not None:
            self._torques = self._program.AddLinearConstraint(
                np.eye(m), -self._effort, self._effort, a
            )
        self._solver, self._a = ClarabelSolver(), a
        self._x = self.DeclareVectorInputPort("x", n)
        self._u = self.DeclareVectorInputPort("u", m)
        self.DeclareVectorOutputPort("u_safe", m, self._calc_u_safe)
        self.DeclareVectorOutputPort("intervened", 1, self._calc_flag("intervened"))
        self.DeclareVectorOutputPort("unsafe", 1, self._calc_flag("unsafe"))

    def _joint_damping(self) -> np.ndarray:
        """d_j = the derivative of beta_j in q'_j at rest, at the limits' centre (joint
        damping is constant; Coriolis terms vanish to first order at rest)."""
        q = 0.5 * (self._low + self._high)
        x = np.concatenate([q, np.zeros(self._m)])
        beta0 = np.asarray(self._law.CalcDecoupling(x)[0], float)
        damping = np.empty(self._m)
        step = 1e-6
        for j in range(self._m):
            moved = x.copy()
            moved[self._m + j] = step
            damping[j] = (
                np.asarray(self._law.CalcDecoupling(moved)[0], float)[j] - beta0[j]
            ) / step
        return np.maximum(damping, 0.0)

    def CalcDecoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(beta(x), alpha(x)) of the filter's model (its law's, u = beta + alpha v): what
        :meth:`Filter` predicts with; a caller that also needs the nominal law at ``x``
        evaluates the model once and passes it to :meth:`Filter`."""
        beta, alpha = self._law.CalcDecoupling(np.asarray(x, float))
        return np.asarray(beta, float), np.asarray(alpha, float)

    def Filter(
        self,
        x: np.ndarray,
        u: np.ndarray,
        slack: tuple[np.ndarray, np.ndarray] | None = None,
        decoupling: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> FilterVerdict:
        """The verdict on command ``u`` at state ``x`` (numpy, outside any diagram).

        Args:
            slack: (position, rate) per joint: the joints are kept that much further
                inside their limits (rad) and their rates that much below the velocity
                limits (rad/s, at most 90 % of them); None: none.
            decoupling: :meth:`CalcDecoupling` at ``x``, if the caller has it (None:
                evaluated here).
        """
        x, u = np.asarray(x, float), np.asarray(u, float)
        m = self._m
        low_q, high_q, velocity = self._low, self._high, self._velocity
        if slack is not None:
            room = np.minimum(slack[0], self._most_room)
            low_q, high_q = low_q + room, high_q - room
            velocity = np.maximum(velocity - slack[1], self._least_velocity)
        beta, alpha = self.CalcDecoupling(x) if decoupling is None else decoupling
        factor, pivots, a, info = dgesv(alpha, u - beta)  # numpy's solve costs 3 x as much
        if info > 0:
            raise np.linalg.LinAlgError(f"the decoupling matrix at {x} is singular")
        bounds = self._bounds(x, beta, alpha, low_q, high_q, velocity, a)
        low, high = np.array(bounds.low), np.array(bounds.high)
        unsafe_joints, outside = bounds.unsafe, bounds.outside
        u_safe, intervened = u, any(outside) or any(unsafe_joints)
        coupled = False
        if intervened:
            a_safe = self._nearest(a, low, high, beta, alpha)
            if a_safe is None:  # no torques within the effort limits keep the bounds
                coupled = not any(unsafe_joints) and self._effort is not None
                unsafe_joints = [s or o for s, o in zip(unsafe_joints, outside, strict=True)]
                a_safe = np.minimum(np.maximum(a, low), high)
            u_safe = beta + alpha @ a_safe
        sent = u_safe
        if self._effort is not None:
            sent = np.minimum(np.maximum(u_safe, self._least_effort), self._effort)
        a_sent = a if sent is u or (sent == u).all() else dgetrs(factor, pivots, sent - beta)[0]
        phi1, phi2, coast = (np.array(values) for values in bounds[4:])
        predicted = np.concatenate([coast + a_sent * phi2, x[m:] + a_sent * phi1])
        joint = None
        if coupled:
            joint = int(np.argmax(np.abs(u_safe) / self._effort))
        elif intervened:
            joint = (unsafe_joints if any(unsafe_joints) else outside).index(True)
        return FilterVerdict(
            u_safe, intervened, any(unsafe_joints), joint, a, (low, high), predicted, coupled
        )

    def _bounds(self, x, beta, alpha, low_q, high_q, velocity, a) -> _Bounds:
        """The bounds of the joint accelerations at state ``x`` (the class's), joint by
        joint in Python floats: for the arm's 7 joints a verdict costs about 30 us so,
        55 us with each step an operation on numpy arrays of 7 entries."""
        m, dt, share = self._m, self._dt, self._share
        effort = self._effort_list
        q, qd, beta, a = x[:m].tolist(), x[m:].tolist(), beta.tolist(), a.tolist()
        low_q, high_q, velocity = low_q.tolist(), high_q.tolist(), velocity.tolist()
        bounds = _Bounds([], [], [], [], [], [], [])
        # q'(dt) = q' + a phi_1 and q(dt) = q + q' dt + a phi_2, the acceleration decaying
        # over the hold with each joint's damping (numpy's expm1, for every joint at once).
        inertias = np.maximum(alpha.diagonal(), 1e-12)
        rates = self._damping / inertias
        decays = np.expm1(-rates * dt).tolist()
        for j, (inertia, rate) in enumerate(zip(inertias.tolist(), rates.tolist(), strict=True)):
            if rate * dt < 1e-6:
                phi1, phi2 = dt, 0.5 * dt * dt
            else:
                phi1 = -decays[j] / rate
                phi2 = (dt - phi1) / rate
            # The largest acceleration the joint surely has up and down: u = beta +
            # alpha_jj a within the effort limits (infinite without them).
            reach_up = reach_down = math.inf
            if effort is not None:
                floor = 1e-3 * effort[j]
                reach_up = max(effort[j] - beta[j], floor) / inertia
                reach_down = max(effort[j] + beta[j], floor) / inertia
            coast = q[j] + qd[j] * dt
            # Braking toward the upper limit decelerates (reach_down), toward the lower one
            # accelerates (reach_up): gravity helps one way and hinders the other.
            upper = _highest_acceleration(coast, qd[j], high_q[j], phi1, phi2, share * reach_down)
            lower = -_highest_acceleration(-coast, -qd[j], -low_q[j], phi1, phi2, share * reach_up)
            low = max(lower, (-velocity[j] - qd[j]) / phi1)
            high = min(upper, (velocity[j] - qd[j]) / phi1)
            if low > high:  # the position bound wins over the velocity limit
                low, high = lower, max(upper, lower)
            # No command keeps the joint inside: its bounds cross, or the braking they ask
            # for is more than the joint can do.
            unsafe = lower > upper or upper < -reach_down or lower > reach_up
            outside = a[j] < low - ACCELERATION_TOLERANCE or a[j] > high + ACCELERATION_TOLERANCE
            for values, value in zip(
                bounds, (low, high, unsafe, outside, phi1, phi2, coast), strict=True
            ):
                values.append(value)
        return bounds

    def _nearest(self, a, low, high, beta, alpha) -> np.ndarray | None:
        """The accelerations nearest ``a`` within [low, high] whose torques beta + alpha a
        are within the effort limits; None if there are none."""
        m = self._m
        self._cost.evaluator().UpdateCoefficients(2 * np.eye(m), -2 * a, a @ a)
        self._box.evaluator().set_bounds(low, high)
        if self._torques is not None:
            self._torques.evaluator().UpdateCoefficients(
                alpha, -self._effort - beta, self._effort - beta
            )
        result = self._solver.Solve(self._program)
        if not result.is_success():
            return None
        return np.clip(result.GetSolution(self._a), low, high)

    def _calc_u_safe(self, context: Context, output: BasicVector) -> None:
        verdict = self.Filter(self._x.Eval(context), self._u.Eval(context))
        output.SetFromVector(verdict.u_safe)

    def _calc_flag(self, name: str):
        def calc(context: Context, output: BasicVector) -> None:
            verdict = self.Filter(self._x.Eval(context), self._u.Eval(context))
            output.SetAtIndex(0, float(getattr(verdict, name)))

        return calc


def _highest_acceleration(
    coast: float, qd: float, bound: float, phi1: float, phi2: float, brake: float
) -> float:
    """The largest a with q(dt) + max(q'(dt), 0)^2 / (2 b) <= ``bound``, where q(dt) =
    ``coast`` + a phi_2 and q'(dt) = ``qd`` + a phi_1 (the left side grows with a)."""
    room = bound - coast
    coasting = room / phi2  # q'(dt) <= 0 at the bound: no braking distance
    if not (math.isfinite(brake) and coasting > -qd / phi1):
        return coasting
    # q'(dt) = w > 0 at the bound: w^2 / (2 b) + r w - r qd - room = 0 (the root is real:
    # r qd + room > 0 here).
    r = phi2 / phi1
    w = brake * (-r + math.sqrt(r * r + 2 * (r * qd + room) / brake))
    return (w - qd) / phi1
