"""The settings of each kind of learned correction, one dataclass per kind.

Each is one option of the experiment config's ``basis`` (a tagged union: ``basis:
!PolynomialConfig {degree: 4}``), so a setting exists only on the kind that reads it, and
:func:`~fbl_drake.bases.make_parameterization.make_parameterization` builds the
correction from it: the defaults below are the only ones.

No ``from __future__ import annotations`` here: Drake's typed YAML loader reads the field
types, which must not be strings.
"""

from dataclasses import dataclass, field
from typing import ClassVar, Self

from fbl_drake import checks
from fbl_drake.bases.mlp_correction import MLP_STRUCTURES

#: Samples of X that standardise the features (and place the RBF centres).
NUM_STATE_SAMPLES = 4096


@dataclass
class PolynomialConfig:
    """Polynomials on (sin q, cos q, other states), linear in theta.

    The default, degree 4 with every cos q to at most the first power (``cos_degree: 1``:
    the same span and l-bar as all 630 monomials with 465, and a full-rank Gram matrix),
    is the basis study's pick for the double pendulum (``bench/basis_study.py``,
    docs/analysis.md): the least-squares learner reaches a held-out l-bar 2e-7 of the
    nominal's with it, against 3.9e-4 with the paper's 150 RBFs.

    Attributes:
        degree: the largest total degree of a monomial.
        cos_degree: the largest power of each cos q feature (null: up to ``degree``, every
            monomial; 1 keeps the span and drops the monomials that sin² + cos² = 1 makes
            dependent, so that the Gram matrix has full rank; 0 drops cos q altogether).
        num_state_samples: samples of X used to standardise the features.
    """

    kind: ClassVar[str] = "polynomial"

    degree: int = 4
    cos_degree: int | None = 1
    num_state_samples: int = NUM_STATE_SAMPLES

    def validate(self, prefix: str = "basis") -> Self:
        """Raise ConfigError naming the first bad setting (``prefix``: its key, ``basis``)."""
        checks.integer(checks.key(prefix, "degree"), self.degree, minimum=0)
        if self.cos_degree is not None:
            try:
                checks.integer(checks.key(prefix, "cos_degree"), self.cos_degree, minimum=0)
            except ValueError:
                raise checks.ConfigError(
                    f"{checks.key(prefix, 'cos_degree')} must be an integer >= 0 or None, got {self.cos_degree!r}"
                ) from None
        checks.integer(checks.key(prefix, "num_state_samples"), self.num_state_samples)
        return self


@dataclass
class RbfConfig:
    """Gaussian radial basis functions with random centres, linear in theta (the paper's
    basis for the double pendulum: 150 at width 1).

    Attributes:
        num_functions: number of RBFs (>= 2).
        width_scale: their width as a multiple of the median distance between centres.
        num_state_samples: samples of X used to standardise features and place centres.
    """

    kind: ClassVar[str] = "rbf"

    num_functions: int = 150
    width_scale: float = 1.0
    num_state_samples: int = NUM_STATE_SAMPLES

    def validate(self, prefix: str = "basis") -> Self:
        """Raise ConfigError naming the first bad setting (``prefix``: its key, ``basis``)."""
        checks.integer(checks.key(prefix, "num_functions"), self.num_functions, minimum=2)
        checks.positive(checks.key(prefix, "width_scale"), self.width_scale)
        if self.num_state_samples < self.num_functions:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'num_state_samples')} ({self.num_state_samples}) must be >= "
                f"{checks.key(prefix, 'num_functions')} ({self.num_functions})"
            )
        return self


@dataclass
class MlpConfig:
    """A tanh network (:class:`~fbl_drake.bases.mlp_correction.MlpCorrection`), for PPO.

    Attributes:
        hidden_sizes: the hidden layers' widths (paper: [64, 64] quadrotor, [128, 128] arm).
        mlp_structure: ``affine`` (beta(x) + alpha(x) v, the paper's) or ``joint`` (one
            network of (x, v), as an RL library's policy network).
        num_state_samples: samples of X used to standardise the features.
    """

    kind: ClassVar[str] = "mlp"

    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    mlp_structure: str = "affine"
    num_state_samples: int = NUM_STATE_SAMPLES

    def validate(self, prefix: str = "basis") -> Self:
        """Raise ConfigError naming the first bad setting (``prefix``: its key, ``basis``)."""
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise checks.ConfigError(
                f"{checks.key(prefix, 'hidden_sizes')} must list one or more widths >= 1 (e.g. [64, 64]), got "
                f"{self.hidden_sizes!r}"
            )
        checks.one_of(checks.key(prefix, "mlp_structure"), self.mlp_structure, MLP_STRUCTURES)
        checks.integer(checks.key(prefix, "num_state_samples"), self.num_state_samples)
        return self


#: The settings of any kind of correction; the first is the default's (the experiment
#: config's ``basis``).
BasisConfig = PolynomialConfig | RbfConfig | MlpConfig
#: Each kind's settings class by name (``-o basis=rbf``).
BASES: dict[str, type] = {cls.kind: cls for cls in (PolynomialConfig, RbfConfig, MlpConfig)}
