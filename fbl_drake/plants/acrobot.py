"""Drake's acrobot with y = q2, the elbow: collocated partial feedback linearization."""

from __future__ import annotations

import math

from pydrake.examples import AcrobotPlant

from fbl_drake import checks
from fbl_drake.plants.context_parameter_factory import ContextParameterFactory
from fbl_drake.plants.plant_factory import StateBox

#: AcrobotPlant's numeric parameters, in its Context's order (``AcrobotParams``).
ACROBOT_PARAMETERS = ("m1", "m2", "l1", "l2", "lc1", "lc2", "Ic1", "Ic2", "b1", "b2", "gravity")
#: Its state, x = (theta1, theta2, theta1dot, theta2dot) (``AcrobotState``); theta = 0 hangs
#: down, theta2 is the elbow relative to the first link.
ACROBOT_STATES = ("theta1", "theta2", "theta1dot", "theta2dot")


class AcrobotFactory(ContextParameterFactory):
    """Drake's ``AcrobotPlant`` (torque at the elbow only) with y = q2 = theta2.

    The collocated partial feedback linearization: q2'' = b(x) + A(x) u with
    A = (M^-1)_22 > 0 (M is positive definite), so gamma = 2 and A is never singular; the
    shoulder (q1, q1') is the zero dynamics, which the law leaves free
    (``internal_states``) and a tracking run must keep within ``internal_bounds``. The true
    plant has Drake's parameters; the nominal model the masses m1, m2 times the nominal
    scale. X is around the hanging position, where tracking a modest sinusoid on q2 keeps
    the shoulder swinging.

    Args:
        angle_range: half-width of X in theta1 and theta2 (rad).
        rate_limit: half-width of X in the joint rates (rad/s).
        shoulder_bound: the bound on |theta1| during tracking (rad).
        shoulder_rate_bound: the bound on |theta1dot| during tracking (rad/s).
    """

    name = "acrobot"

    def __init__(
        self,
        angle_range: float = 1.5,
        rate_limit: float = 3.0,
        shoulder_bound: float = 0.5 * math.pi,
        shoulder_rate_bound: float = 2.0 * math.pi,
    ):
        a = checks.positive("angle_range", angle_range)
        r = checks.non_negative("rate_limit", rate_limit)
        q1_bound = checks.positive("shoulder_bound", shoulder_bound)
        rate_bound = checks.positive("shoulder_rate_bound", shoulder_rate_bound)
        super().__init__(
            AcrobotPlant,
            output_map=(1,),  # y = theta2
            state_box=StateBox(low=(-a, -a, -r, -r), high=(a, a, r, r)),
            relative_degree=(2,),
            scaled=("m1", "m2"),
            parameter_names=ACROBOT_PARAMETERS,
            state_names=ACROBOT_STATES,
            name=self.name,
            angle_indices=(0, 1),
            output_labels=("theta2 [rad]",),
            internal_states=(0, 2),
            internal_bounds=((-q1_bound, q1_bound), (-rate_bound, rate_bound)),
        )
