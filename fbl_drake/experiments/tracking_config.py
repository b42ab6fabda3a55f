"""The tracking task's settings: the reference (a tagged union, one class per kind) and
the LQR tracking law's weights.

No ``from __future__ import annotations`` here: Drake's typed YAML loader reads the field
types, which must not be strings.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Self

import numpy as np
from pydrake.systems.framework import LeafSystem

from fbl_drake import checks
from fbl_drake.systems.circle_reference import CircleReference
from fbl_drake.systems.corkscrew_reference import CorkscrewReference
from fbl_drake.systems.figure_eight_reference import FigureEightReference
from fbl_drake.systems.sinusoid_reference import SinusoidReference
from fbl_drake.systems.square_wave_reference import SquareWaveReference


@dataclass
class SinusoidConfig:
    """y_d = centre + offset + amplitude sin(frequency t) on every output.

    Attributes:
        amplitude: of the sinusoid.
        frequency: its angular frequency (rad/s).
        offset: added to the plant family's centre (``reference_centre``, else zero).
    """

    name: ClassVar[str] = "sinusoid"

    amplitude: float = 0.5
    frequency: float = 1.0
    offset: float = 0.0

    def validate(self, prefix: str = "tracking.reference") -> Self:
        """Raise ConfigError naming the first bad setting (``prefix``: its key)."""
        checks.finite(checks.key(prefix, "amplitude"), self.amplitude)
        checks.non_negative(checks.key(prefix, "frequency"), self.frequency, unit="rad/s")
        checks.finite(checks.key(prefix, "offset"), self.offset)
        return self

    def make_source(self, relative_degree: Sequence[int], centre: np.ndarray) -> LeafSystem:
        """The reference system around ``centre`` (one entry per output)."""
        return SinusoidReference(
            relative_degree,
            amplitude=self.amplitude,
            frequency=self.frequency,
            offset=centre + self.offset,
        )


@dataclass
class SquareWaveConfig:
    """Set points alternating between centre + offset - amplitude and centre + offset +
    amplitude on every output.

    Attributes:
        amplitude: half the step between the set points.
        offset: added to the plant family's centre (``reference_centre``, else zero).
        period: of the square wave (s); the tracking error figure is per period.
    """

    name: ClassVar[str] = "square-wave"

    amplitude: float = 0.5
    offset: float = 0.0
    period: float = 5.0

    def validate(self, prefix: str = "tracking.reference") -> Self:
        """Raise ConfigError naming the first bad setting (``prefix``: its key)."""
        checks.finite(checks.key(prefix, "amplitude"), self.amplitude)
        checks.finite(checks.key(prefix, "offset"), self.offset)
        checks.positive(checks.key(prefix, "period"), self.period)
        return self

    def make_source(self, relative_degree: Sequence[int], centre: np.ndarray) -> LeafSystem:
        """The reference system around ``centre`` (one entry per output)."""
        offset = centre + self.offset
        low, high = offset - self.amplitude, offset + self.amplitude
        return SquareWaveReference(relative_degree, low=low, high=high, period=self.period)


@dataclass
class _FixedPathConfig:
    """A reference whose path is fixed: it has no settings."""

    #: The reference system, made from the relative degree alone.
    source: ClassVar[type[LeafSystem]]

    def validate(self, prefix: str = "tracking.reference") -> Self:
        """Nothing to check."""
        return self

    def make_source(self, relative_degree: Sequence[int], centre: np.ndarray) -> LeafSystem:
        """The reference system (its path is absolute: ``centre`` is not used)."""
        return self.source(relative_degree)


@dataclass
class FigureEightConfig(_FixedPathConfig):
    """The quadrotor's figure-eight (the paper's Fig. 3a; :class:`FigureEightReference`):
    its path is fixed, it has no settings."""

    name: ClassVar[str] = "figure-eight"
    source: ClassVar[type[LeafSystem]] = FigureEightReference


@dataclass
class CorkscrewConfig(_FixedPathConfig):
    """The quadrotor's climbing helix (:class:`CorkscrewReference`): its path is fixed, it
    has no settings."""

    name: ClassVar[str] = "corkscrew"
    source: ClassVar[type[LeafSystem]] = CorkscrewReference


@dataclass
class CircleConfig:
    """A circle in space around the plant family's centre (:class:`CircleReference`), for
    a point's position (the arm's hand, ``arm-hand``).

    Attributes:
        radius: of the circle (m).
        period: of one turn (s).
        normal: the circle's plane is normal to this (default world x: the y-z plane).
        offset: added to the plant family's centre (``reference_centre``), per coordinate.
    """

    name: ClassVar[str] = "circle"

    radius: float = 0.15
    period: float = 5.0
    normal: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0])
    offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def validate(self, prefix: str = "tracking.reference") -> Self:
        """Raise ConfigError naming the first bad setting (``prefix``: its key)."""
        checks.non_negative(checks.key(prefix, "radius"), self.radius, unit="m")
        checks.positive(checks.key(prefix, "period"), self.period, unit="s")
        for name in ("normal", "offset"):
            value = np.asarray(getattr(self, name), float)
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise checks.ConfigError(
                    f"{checks.key(prefix, name)} must be 3 finite numbers, got {value!r}"
                )
        if not np.linalg.norm(self.normal) > 0:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'normal')} must not be zero, got {self.normal!r}"
            )
        return self

    def make_source(self, relative_degree: Sequence[int], centre: np.ndarray) -> LeafSystem:
        """The reference system around ``centre`` (three coordinates)."""
        return CircleReference(
            relative_degree,
            centre=np.asarray(centre, float) + np.asarray(self.offset, float),
            radius=self.radius,
            angular_rate=2.0 * np.pi / self.period,
            normal=self.normal,
        )


#: Any reference's settings; the first is the default's.
ReferenceConfig = (
    SinusoidConfig | SquareWaveConfig | FigureEightConfig | CorkscrewConfig | CircleConfig
)
#: Each reference's settings class by name (``-o tracking.reference=square-wave``).
REFERENCE_KINDS: dict[str, type] = {
    cls.name: cls
    for cls in (SinusoidConfig, SquareWaveConfig, FigureEightConfig, CorkscrewConfig, CircleConfig)
}
REFERENCES = tuple(REFERENCE_KINDS)


@dataclass
class TrackingConfig:
    """The tracking task used by ``evaluate`` and ``track``.

    Attributes:
        reference: what to track, with its own settings: ``!SinusoidConfig {amplitude,
            frequency, offset}``, ``!SquareWaveConfig {amplitude, offset, period}``,
            ``!FigureEightConfig {}``, ``!CorkscrewConfig {}`` or ``!CircleConfig {radius,
            period, normal, offset}`` (``-o
            tracking.reference=square-wave`` chooses one with its defaults).
        duration: simulated time (s).
        initial_error: the run starts on the reference plus this offset on every output
            (rad); 0 measures tracking alone, the paper's Fig. 2a starts off it.
        state_cost, input_cost: LQR weights on the reference model (paper: 10 : 1).
    """

    reference: ReferenceConfig = field(default_factory=SinusoidConfig)
    duration: float = 10.0
    initial_error: float = 0.0
    state_cost: float = 10.0
    input_cost: float = 1.0

    def validate(self, prefix: str = "tracking") -> Self:
        """Raise ConfigError naming the first bad setting."""
        self.reference.validate(checks.key(prefix, "reference"))
        checks.positive(checks.key(prefix, "duration"), self.duration)
        checks.finite(checks.key(prefix, "initial_error"), self.initial_error)
        checks.positive(checks.key(prefix, "state_cost"), self.state_cost)
        checks.positive(checks.key(prefix, "input_cost"), self.input_cost)
        return self
