"""Joint friction, viscous plus Coulomb smoothed near zero velocity, built of Drake primitives."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Adder, MatrixGain, Saturation

from fbl_drake import checks


def _nonnegative(name: str, values: Sequence[float], n: int) -> np.ndarray:
    array = np.broadcast_to(np.asarray(values, float), (n,)).copy()
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ValueError(f"{name} must be {n} finite values >= 0, got {values!r}")
    return array


class JointFriction(Diagram):
    """tau_f(x) = -b q' - c clip(q' / epsilon, -1, 1), per joint.

    Viscous friction b q' plus Coulomb friction of magnitude c, made continuous by a linear
    ramp for |q'| < epsilon so that an error-controlled integrator does not chatter at
    velocity reversals (with b = 0, the Coulomb part alone: a discrete arm has its viscous
    friction in the joints' damping). Built of Drake primitives (MatrixGain, Saturation,
    Adder), so it costs no Python call per derivative evaluation. :meth:`CalcFriction`
    computes the same torques in numpy, for a model-based controller that compensates them.

    Ports:
        x (input): the state (q, q'), size 2n.
        tau (output): the friction torques, size n (for a MultibodyPlant's
            ``applied_generalized_force`` input).

    Args:
        viscous: b, N·m·s/rad, per joint (scalar or length n, >= 0).
        coulomb: c, N·m, per joint (scalar or length n, >= 0).
        smoothing: epsilon, rad/s (> 0): below it the Coulomb torque ramps linearly.
        num_joints: n.

    Raises:
        ValueError: if a coefficient is negative or not finite, or ``smoothing`` is not
            finite and > 0.
    """

    def __init__(
        self,
        viscous: float | Sequence[float],
        coulomb: float | Sequence[float],
        smoothing: float,
        num_joints: int,
    ):
        super().__init__()
        n = int(num_joints)
        if n < 1:
            raise ValueError(f"num_joints must be >= 1, got {num_joints!r}")
        smoothing = checks.positive("friction smoothing", smoothing, "rad/s")
        self.viscous = _nonnegative("viscous friction", viscous, n)
        self.coulomb = _nonnegative("Coulomb friction", coulomb, n)
        self.smoothing = float(smoothing)
        zeros = np.zeros((n, n))
        builder = DiagramBuilder()
        # slope: -(c / epsilon) q', clipped to [-c, c]; viscous: -b q' (left out when b = 0).
        slope = builder.AddNamedSystem(
            "coulomb_slope", MatrixGain(np.hstack([zeros, -np.diag(self.coulomb / smoothing)]))
        )
        clip = builder.AddNamedSystem("coulomb_clip", Saturation(-self.coulomb, self.coulomb))
        x = builder.ExportInput(slope.get_input_port(), "x")
        builder.Connect(slope.get_output_port(), clip.get_input_port())
        if not np.any(self.viscous):
            builder.ExportOutput(clip.get_output_port(), "tau")
        else:
            viscous_gain = builder.AddNamedSystem(
                "viscous", MatrixGain(np.hstack([zeros, -np.diag(self.viscous)]))
            )
            total = builder.AddNamedSystem("total", Adder(2, n))
            builder.ConnectInput(x, viscous_gain.get_input_port())
            builder.Connect(clip.get_output_port(), total.get_input_port(0))
            builder.Connect(viscous_gain.get_output_port(), total.get_input_port(1))
            builder.ExportOutput(total.get_output_port(), "tau")
        builder.BuildInto(self)
        self.set_name("joint_friction")
        self._n = n

    def CalcFriction(self, x: np.ndarray) -> np.ndarray:
        """tau_f for states (2n,) or (..., 2n), in numpy (floats, or an object array of
        AutoDiffXd for a scalar-converted controller)."""
        x = np.asarray(x)
        qdot = (x if x.dtype == object else x.astype(float))[..., self._n :]
        ramp = np.clip(qdot / self.smoothing, -1.0, 1.0)
        return -self.viscous * qdot - self.coulomb * ramp
