"""Names of a linear correction's features, basis functions and design entries, for reports.

A :class:`~fbl_drake.bases.linear_correction.LinearCorrection` maps the state to features
z(x) (sin and cos of the angles, then the other states, each standardised), evaluates K
basis functions phi_k(z), and builds the design psi = (phi, phi v_1, ..., phi v_q): the
first block feeds beta_theta, block j feeds column j of alpha_theta. Input i of the
correction is Delta u_i = psi . theta_i. These functions name each piece in words a user
can act on ("rbf 17 at x[0]=0.31, x[1]=-2.1, ...", "(sin x[0])^2 * x[2]", "... * v2").
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fbl_drake.bases.gaussian_rbf_basis import GaussianRbfBasis
from fbl_drake.bases.linear_correction import LinearCorrection
from fbl_drake.bases.polynomial_basis import PolynomialBasis


def state_names_or_default(num_states: int, state_names: Sequence[str] | None) -> list[str]:
    """``state_names`` as a list, or ``x[0], x[1], ...``.

    Raises
    ------
    ValueError
        If ``state_names`` does not have ``num_states`` entries.
    """
    if state_names is None:
        return [f"x[{i}]" for i in range(num_states)]
    names = [str(s) for s in state_names]
    if len(names) != num_states:
        raise ValueError(f"need {num_states} state names, got {len(names)}: {names}")
    return names


def feature_names(
    parameterization: LinearCorrection, state_names: Sequence[str] | None = None
) -> list[str]:
    """Names of the features z: ``sin x[a]``, ``cos x[a]`` for each angle a, then states.

    Parameters
    ----------
    parameterization : LinearCorrection
    state_names : sequence of str, optional
        One name per state (default ``x[i]``).

    Returns
    -------
    list of str
        One name per feature (each stands for the standardised feature).

    Examples
    --------
    >>> feature_names(correction)  # doctest: +SKIP
    ['sin x[0]', 'sin x[1]', 'cos x[0]', 'cos x[1]', 'x[2]', 'x[3]']
    """
    features = parameterization.features
    names = state_names_or_default(features.num_states, state_names)
    angles = [names[i] for i in features.angle_indices]
    return (
        [f"sin {a}" for a in angles]
        + [f"cos {a}" for a in angles]
        + [names[i] for i in features.other_indices]
    )


def basis_function_names(
    parameterization: LinearCorrection,
    state_names: Sequence[str] | None = None,
    detail: bool = False,
) -> list[str]:
    """Names of the K basis functions phi_k.

    Polynomials (and any basis with an ``exponents`` array of monomials) are named by their
    monomial of the features (``1``, ``(sin x[0])^2*x[2]``);
    RBFs by their index (``rbf 17``) and, with ``detail``, their centre in state
    coordinates (an angle's centre read back from its sin and cos); other bases ``phi[k]``.

    Parameters
    ----------
    parameterization : LinearCorrection
    state_names : sequence of str, optional
    detail : bool
        Add an RBF's centre to its name.

    Returns
    -------
    list of str
    """
    basis = parameterization.basis
    z_names = feature_names(parameterization, state_names)
    if isinstance(basis, PolynomialBasis) or hasattr(basis, "exponents"):
        return [_monomial_name(alpha, z_names) for alpha in basis.exponents]
    if isinstance(basis, GaussianRbfBasis):
        if not detail:
            return [f"rbf {k}" for k in range(basis.num_functions)]
        return _rbf_names(parameterization, basis, state_names)
    return [f"phi[{k}]" for k in range(basis.num_functions)]


def design_names(
    parameterization: LinearCorrection,
    state_names: Sequence[str] | None = None,
    detail: bool = False,
) -> list[str]:
    """Names of the K (1 + q) design entries psi = (phi, phi v_1, ..., phi v_q).

    The first K feed beta_theta (named as the basis function), the next K column 1 of
    alpha_theta (``... * v1``), and so on.

    Parameters
    ----------
    parameterization : LinearCorrection
    state_names : sequence of str, optional
    detail : bool
        As :func:`basis_function_names`.

    Returns
    -------
    list of str
    """
    phi = basis_function_names(parameterization, state_names, detail)
    names = list(phi)
    for j in range(1, parameterization.num_outputs + 1):
        names += [f"v{j}" if name == "1" else f"{name} * v{j}" for name in phi]
    return names


def parameter_names(
    parameterization: LinearCorrection,
    state_names: Sequence[str] | None = None,
    detail: bool = False,
) -> list[str]:
    """Names of the m K (1 + q) entries of theta (stored input by input of Delta u): the design
    entry's name prefixed by the correction's input channel, ``du1: ...``.

    Parameters
    ----------
    parameterization, state_names, detail
        As :func:`design_names`.

    Returns
    -------
    list of str
    """
    psi = design_names(parameterization, state_names, detail)
    return [f"du{i + 1}: {name}" for i in range(parameterization.num_inputs) for name in psi]


def _monomial_name(alpha: np.ndarray, z_names: Sequence[str]) -> str:
    factors = []
    for power, name in zip(alpha, z_names, strict=True):
        if power == 0:
            continue
        base = f"({name})" if " " in name else name
        factors.append(base if power == 1 else f"{base}^{int(power)}")
    return "*".join(factors) if factors else "1"


def _rbf_names(
    parameterization: LinearCorrection,
    basis: GaussianRbfBasis,
    state_names: Sequence[str] | None,
) -> list[str]:
    features = parameterization.features
    names = state_names_or_default(features.num_states, state_names)
    raw = basis.centres * features.scale + features.mean  # centres in unscaled features
    num_angles = len(features.angle_indices)
    result = []
    for k, centre in enumerate(raw):
        state = np.empty(features.num_states)
        for a, index in enumerate(features.angle_indices):
            state[index] = np.arctan2(centre[a], centre[num_angles + a])
        state[features.other_indices] = centre[2 * num_angles :]
        where = ", ".join(f"{names[i]}={state[i]:.2g}" for i in range(features.num_states))
        result.append(f"rbf {k} at ({where})")
    return result
