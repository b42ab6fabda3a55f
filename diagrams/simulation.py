"""The one Simulator set-up of this library's rollouts: training, tracking, the Gym adapter."""

from __future__ import annotations

from pydrake.systems.analysis import RungeKutta3Integrator, Simulator, SimulatorConfig

#: A plant state with an entry beyond this magnitude counts as diverged.
STATE_BOUND = 1e6
#: Default smallest integrator step (s); error control wanting a smaller one means divergence.
MIN_STEP_SIZE = 1e-6
#: The integrator's settings besides these: Drake's defaults (error-controlled Runge-Kutta 3,
#: steps of at most 0.1 s, target accuracy 1e-4; ``accuracy`` is set per problem).
DEFAULT_CONFIG = SimulatorConfig()


def ConfigureSimulator(
    simulator: Simulator,
    accuracy: float = DEFAULT_CONFIG.accuracy,
    min_step_size: float = MIN_STEP_SIZE,
) -> None:
    """Reset ``simulator``'s integrator and give it this library's rollout settings.

    The integrator is the one a new ``Simulator`` owns (Runge-Kutta 3 with error control,
    the scheme of Drake's ``SimulatorConfig``); it gets the config's maximum step, the
    target ``accuracy``, and a floor ``min_step_size`` under error control: wanting a
    smaller step raises instead, and the caller counts the run as diverged (a plant spun
    up by a badly wrong model otherwise creeps along at nanosecond steps for minutes
    before its state reaches the bound).

    Call it before every rollout of a reused Simulator: a reused integrator otherwise
    starts from the step size the previous rollout ended with, and the same request would
    give numbers that depend on what ran before it. (Drake's ``ApplySimulatorConfig``
    would install a new integrator instead: 75 µs a call against 9 µs for this reset, and
    its first step is not the 1e-4 s a Simulator's own integrator starts with, which moves
    a rollout's losses in the sixth digit.)

    Args:
        simulator: a Simulator with its default integrator; its context is not touched.
        accuracy: the integrator's target accuracy (> 0).
        min_step_size: the smallest step (s) of a run that has not diverged (> 0).
    """
    integrator = simulator.get_mutable_integrator()
    if not isinstance(integrator, RungeKutta3Integrator):
        raise ValueError(f"expected the Simulator's own integrator, got {type(integrator)}")
    integrator.Reset()
    integrator.set_target_accuracy(accuracy)
    integrator.set_maximum_step_size(DEFAULT_CONFIG.max_step_size)
    integrator.set_requested_minimum_step_size(min_step_size)
    integrator.set_throw_on_minimum_step_size_violation(True)


def AdvanceDiverges(simulator: Simulator, time: float, initialize: bool = False) -> bool:
    """Advance ``simulator`` to ``time`` (after ``Initialize()`` if ``initialize``); whether
    it failed the way a diverging simulation fails.

    A diverging rollout makes Drake raise a plain ``RuntimeError`` (its C++ exceptions as
    pybind11 translates them): the integrator's "Error control wants to select step
    smaller than minimum allowed" (:func:`ConfigureSimulator`'s floor; every continuous
    family) or the discrete arm's "Detected NaN in applied generalized force input port",
    measured on every family with initial rates up to 1e9 and exploration noise up to
    1e12. That alone is caught. Any other exception (a ``ValueError`` of a system's own
    code, a ``NotImplementedError``, which is a ``RuntimeError`` too) is a bug and
    propagates; states that turn non-finite without an error are the caller's to check.

    Args:
        simulator: a configured Simulator (:func:`ConfigureSimulator`).
        time: the time to advance to (s).
        initialize: call ``Initialize()`` first (the first step of a run).
    """
    try:
        if initialize:
            simulator.Initialize()
        simulator.AdvanceTo(time)
    except RuntimeError as error:
        if type(error) is not RuntimeError:  # NotImplementedError, RecursionError: bugs
            raise
        return True
    return False
