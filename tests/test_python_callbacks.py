"""PythonCallbacks: the Python functions a Simulator enters, and when."""

from __future__ import annotations

from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from fbl_drake.learning.python_callbacks import PythonCallbacks


class _Decay(LeafSystem):
    """x' = -x in Python, and a Python publish every 0.1 s."""

    def __init__(self):
        super().__init__()
        self.DeclareContinuousState(1)
        self.DeclarePeriodicPublishEvent(0.1, 0.0, self._publish)

    def DoCalcTimeDerivatives(self, context, derivatives):
        derivatives.get_mutable_vector().SetAtIndex(0, -context.get_continuous_state()[0])

    def _publish(self, context):
        del context


def test_callbacks_are_counted_with_their_times_between_the_samples_or_at_them():
    simulator = Simulator(_Decay())
    simulator.get_mutable_context().SetContinuousState([1.0])
    with PythonCallbacks(simulator.get_context()) as calls:
        simulator.Initialize()
        simulator.AdvanceTo(1.0)
    counts = calls.counts()
    assert counts["_Decay._publish"] == 11  # t = 0, 0.1, ..., 1.0
    publishes = [t for name, t in calls.records if name == "_Decay._publish"]
    assert [round(t, 12) for t in publishes] == [round(0.1 * k, 12) for k in range(11)]
    # The integrator's derivatives, inside the steps: between the samples.
    assert counts["_Decay.DoCalcTimeDerivatives"] > 11
    assert 0 < calls.between_samples(0.1) < counts["_Decay.DoCalcTimeDerivatives"]


def test_nothing_is_counted_outside_a_simulator_call():
    system = _Decay()
    context = system.CreateDefaultContext()
    with PythonCallbacks(context) as calls:
        system.EvalTimeDerivatives(context)
    assert calls.records == []
