"""Feedback linearization derived from a plant's own dynamics: gamma, xi(x), A(x), b(x).

For a control-affine plant x' = f(x) + g(x) u with outputs y = h(x), the vector relative
degree gamma_j is the smallest k with L_g L_f^(k-1) h_j != 0; then

    y_j^(gamma_j) = b_j(x) + A_j(x) u,   b_j = L_f^gamma_j h_j,   A_j = L_g L_f^(gamma_j - 1) h_j,

and xi stacks (h_j, L_f h_j, ..., L_f^(gamma_j - 1) h_j) per output. The derivation reads
the dynamics symbolically from the system itself (its ``ToSymbolic()``), takes every
derivative with Drake's ``Jacobian``, and compiles the results once into numeric functions
(``pydrake.symbolic.to_sympy`` then ``sympy.lambdify`` with common-subexpression
elimination): a scalar path for one state per control step and a vectorised numpy path
for batches.

Drake's symbolic ``Jacobian`` does not simplify: the derivative of ``a / m`` by an input it
does not contain comes out as ``0 / pow(m, 2)``, and such terms would pile up through
four Lie derivatives. An entry that vanishes at a few seeded random points of (x, p) is
therefore replaced by an exact zero (an analytic expression that is not identically zero
vanishes only on a set of measure zero). The relative degree is then checked over a
sample of the state set: an output the input never reaches, or whose relative degree
changes across the set, or a decoupling matrix singular somewhere on it, is an error.

Plant parameters held in the Context (numeric parameters of a Python ``TemplateSystem``)
stay symbols through the derivation, so one derivation serves the true plant and every
nominal model (:meth:`DerivedLinearization.with_parameters`). A ``MultibodyPlant`` keeps
the constants of its model: its symbolic ``EvalTimeDerivatives`` fails on a symbolic
state (measured on drake 1.51), so its dynamics are assembled from the manipulator terms
M(q), C(q, v) v, tau_g(q) and the force elements, with M^-1 taken symbolically. Those
constants are the parameters of its default Context, or of a Context given as
``model_context`` (masses and inertias set there by Drake's ``RigidBody`` API), copied
into the symbolic Context by ``SetTimeStateAndParametersFrom``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import sympy
from pydrake.math import inv as symbolic_inverse
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import MultibodyForces_
from pydrake.symbolic import Expression, Jacobian, MakeVectorVariable, Variable, to_sympy
from pydrake.systems.framework import Context, System

from fbl_drake.linearization.xi_map import XiMap
from fbl_drake.plant_interface import ContextParameterNames, PlantInputPort

#: An output map: state Variables (a numpy object array of size n) -> q Expressions.
OutputMap = Callable[[np.ndarray], Sequence]

#: Random points at which an entry must vanish to be taken as an exact zero.
_ZERO_POINTS = 3
#: Largest multibody plant whose mass matrix is inverted symbolically.
_MAX_SYMBOLIC_DOF = 3


@dataclass(frozen=True)
class _Compiled:
    """Numeric functions of (x, p): a scalar path (``math``) and a vectorised one."""

    scalar: Callable
    vector: Callable
    size: int

    @classmethod
    def of(cls, expressions: Sequence[Expression], symbols: Sequence) -> _Compiled:
        exprs = [to_sympy(_expr(e)) for e in expressions]
        return cls(
            scalar=sympy.lambdify(symbols, exprs, modules="math", cse=True),
            vector=sympy.lambdify(symbols, exprs, modules="numpy", cse=True),
            size=len(exprs),
        )

    def batch(self, arguments: np.ndarray) -> np.ndarray:
        """Values at every row of ``arguments`` (N, n + p): shape (N, size)."""
        out = self.vector(*arguments.T)
        return np.stack([np.broadcast_to(np.asarray(v, float), (len(arguments),)) for v in out], -1)


class _Derivation:
    """What one symbolic derivation produced; shared by every parameter binding."""

    def __init__(
        self,
        relative_degree: tuple[int, ...],
        num_states: int,
        num_inputs: int,
        parameter_names: tuple[str, ...],
        xi: list[Expression],
        drift: list[Expression],
        decoupling: np.ndarray,
        xi_symbolic_matrix: np.ndarray | None,
        symbols: list,
    ):
        self.relative_degree = relative_degree
        self.num_states = num_states
        self.num_inputs = num_inputs
        self.parameter_names = parameter_names
        self.xi_expressions = xi
        self.drift_expressions = drift
        self.decoupling_expressions = decoupling
        self.xi_symbolic_matrix = xi_symbolic_matrix
        self.xi_fn = _Compiled.of(xi, symbols)
        self.ab_fn = _Compiled.of(list(drift) + list(decoupling.ravel()), symbols)
        if xi_symbolic_matrix is not None:
            self.xi_matrix_fn = _Compiled.of(list(xi_symbolic_matrix.ravel()), symbols)


class DerivedLinearization(XiMap):
    """gamma, xi(x), b(x) and A(x) of one plant for one parameter vector.

    Built by :func:`derive_linearization`; cheap to rebind to other parameters with
    :meth:`with_parameters` (the true plant and its nominal models share one derivation).

    Attributes:
        relative_degree: (gamma_1, ..., gamma_q).
        parameters: the bound parameter vector (empty when the model's are constants).
        parameter_names: one name per parameter entry.
        xi_matrix: S with xi = S x when xi is linear in x, else None.
    """

    def __init__(self, derivation: _Derivation, parameters: np.ndarray):
        parameters = np.asarray(parameters, float).ravel()
        if parameters.shape != (len(derivation.parameter_names),):
            raise ValueError(
                f"expected {len(derivation.parameter_names)} parameters "
                f"{derivation.parameter_names}, got shape {parameters.shape}"
            )
        if not np.all(np.isfinite(parameters)):
            raise ValueError(f"parameters must be finite, got {parameters}")
        self._d = derivation
        self.parameters = parameters
        self.parameters.setflags(write=False)
        self._p = tuple(float(p) for p in parameters)
        self.num_states = derivation.num_states
        self.num_xi = sum(derivation.relative_degree)
        self.xi_matrix = None
        if derivation.xi_symbolic_matrix is not None:
            values = derivation.xi_matrix_fn.scalar(*([0.0] * self.num_states), *self._p)
            self.xi_matrix = np.array(values, float).reshape(self.num_xi, self.num_states)
            self.xi_matrix.setflags(write=False)

    def with_parameters(self, parameters: np.ndarray) -> DerivedLinearization:
        """The same derivation bound to other parameter values."""
        return DerivedLinearization(self._d, parameters)

    @property
    def relative_degree(self) -> tuple[int, ...]:
        return self._d.relative_degree

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self._d.parameter_names

    @property
    def num_inputs(self) -> int:
        """m, the size of the input u (A(x) is q x m)."""
        return self._d.num_inputs

    @property
    def num_outputs(self) -> int:
        """q, the number of outputs (the size of b(x))."""
        return len(self._d.relative_degree)

    @property
    def expressions(self) -> dict[str, np.ndarray]:
        """The symbolic xi, b and A (Drake Expressions, parameters as symbols)."""
        return {
            "xi": np.array(self._d.xi_expressions, dtype=object),
            "drift": np.array(self._d.drift_expressions, dtype=object),
            "decoupling": self._d.decoupling_expressions,
        }

    def _check_state(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        if x.shape[-1:] != (self.num_states,):
            raise ValueError(f"expected states of size {self.num_states}, got shape {x.shape}")
        return x

    def xi(self, x: np.ndarray) -> np.ndarray:
        """xi(x) for states of shape (n,) or (..., n)."""
        x = self._check_state(x)
        if self.xi_matrix is not None:
            return x @ self.xi_matrix.T
        if x.ndim == 1:
            return np.array(self._d.xi_fn.scalar(*x.tolist(), *self._p), float)  # floats: faster
        flat = x.reshape(-1, self.num_states)
        values = self._d.xi_fn.batch(self._with_parameters(flat))
        return values.reshape(x.shape[:-1] + (self.num_xi,))

    def drift_and_decoupling(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(b(x), A(x)) with y^(gamma) = b(x) + A(x) u, for states (n,) or (..., n): b of
        size q, A of shape (q, m)."""
        x = self._check_state(x)
        q, m = self.num_outputs, self.num_inputs
        if x.ndim == 1:
            values = np.array(self._d.ab_fn.scalar(*x.tolist(), *self._p), float)
            return values[:q], values[q:].reshape(q, m)
        flat = x.reshape(-1, self.num_states)
        values = self._d.ab_fn.batch(self._with_parameters(flat))
        lead = x.shape[:-1]
        return values[:, :q].reshape(lead + (q,)), values[:, q:].reshape(lead + (q, m))

    def _with_parameters(self, flat: np.ndarray) -> np.ndarray:
        return np.hstack([flat, np.broadcast_to(self.parameters, (len(flat), len(self._p)))])


# --- the derivation --------------------------------------------------------------------------


class _ZeroTest:
    """Replaces entries that vanish at seeded random points of (x, p) by exact zeros."""

    def __init__(self, variables: Sequence[Variable], rng: np.random.Generator):
        values = rng.uniform(0.3, 1.3, size=(_ZERO_POINTS, len(variables)))
        values *= rng.choice([-1.0, 1.0], size=values.shape)
        self._points = [dict(zip(variables, row, strict=True)) for row in values]

    def is_zero(self, e: Expression) -> bool:
        if e.EqualTo(0):
            return True
        for env in self._points:
            try:
                value = e.Evaluate(env)
            except RuntimeError:  # e.g. a division by zero at this point: not decided here
                return False
            if not math.isfinite(value) or abs(value) > 1e-12:
                return False
        return True

    def prune(self, entries: np.ndarray) -> np.ndarray:
        out = np.empty(entries.shape, dtype=object)
        for index, e in np.ndenumerate(entries):
            out[index] = Expression(0) if self.is_zero(e) else e
        return out


def _expr(e) -> Expression:
    return e if isinstance(e, Expression) else Expression(e)


def _dot(a: Sequence[Expression], b: Sequence[Expression]) -> Expression:
    terms = [ai * bi for ai, bi in zip(a, b, strict=True) if not (ai.EqualTo(0) or bi.EqualTo(0))]
    total = Expression(0)
    for term in terms:
        total = term if total.EqualTo(0) else total + term
    return total


def _symbolic_dynamics(
    system: System,
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    model_context: Context | None = None,
):
    """x' as Expressions of state x, input u and (for Python systems) parameters p; a
    MultibodyPlant's model parameters from ``model_context`` (None: its defaults)."""
    if isinstance(system, MultibodyPlant):
        return _multibody_dynamics(system, x, u, model_context)
    try:
        symbolic = system.ToSymbolic()
    except RuntimeError as error:
        raise ValueError(
            f"plant {system.get_name()!r} ({type(system).__name__}) does not convert to "
            f"symbolic: write it as a TemplateSystem (DESIGN §5) or use a MultibodyPlant ({error})"
        ) from error
    context = symbolic.CreateDefaultContext()
    if context.num_continuous_states() != len(x) or context.num_discrete_state_groups():
        raise ValueError(
            f"plant {system.get_name()!r} must be continuous-time with {len(x)} states "
            "and no discrete state"
        )
    context.SetContinuousState(x)
    PlantInputPort(symbolic).FixValue(context, u)
    start = 0
    for i in range(context.num_numeric_parameter_groups()):
        group = context.get_mutable_numeric_parameter(i)
        size = group.size()
        if len(p):
            group.SetFromVector(p[start : start + size])
        start += size
    return symbolic.EvalTimeDerivatives(context).CopyToVector()


def _multibody_dynamics(
    plant: MultibodyPlant, x: np.ndarray, u: np.ndarray, model_context: Context | None
) -> np.ndarray:
    nq, nv = plant.num_positions(), plant.num_velocities()
    if nv > _MAX_SYMBOLIC_DOF:
        raise ValueError(
            f"a MultibodyPlant with {nv} velocities is too large to invert M(q) symbolically "
            f"(at most {_MAX_SYMBOLIC_DOF}); for y = q of a fully actuated model use its "
            "inverse dynamics, MultibodyLinearizingController (MultibodyFamily does when "
            "every joint is an output, in the order of q)"
        )
    symbolic = plant.ToSymbolic()
    context = symbolic.CreateDefaultContext()
    if model_context is not None:
        plant.ValidateContext(model_context)
        context.SetTimeStateAndParametersFrom(model_context)  # the model's masses, inertias
    symbolic.SetPositionsAndVelocities(context, x)
    forces = MultibodyForces_[Expression](symbolic)
    symbolic.CalcForceElementsContribution(context, forces)
    actuation = plant.MakeActuationMatrix()
    # numpy reports the floating-point flags that Drake's symbolic arithmetic leaves set
    # as "invalid value" warnings on these object arrays; the expressions are exact.
    with np.errstate(invalid="ignore"):
        tau = (
            symbolic.CalcGravityGeneralizedForces(context)
            + forces.generalized_forces()
            - symbolic.CalcBiasTerm(context)
            + np.array([_dot([_expr(a) for a in row], [_expr(e) for e in u]) for row in actuation])
        )
        M_inv = symbolic_inverse(symbolic.CalcMassMatrix(context))
        vdot = np.array([_dot(row, tau) for row in M_inv], dtype=object)
    qdot = symbolic.MapVelocityToQDot(context, x[nq:])
    return np.concatenate([qdot, vdot])


def _parameters_of(system: System, symbolic_parameters: bool) -> tuple[np.ndarray, list[str]]:
    if not symbolic_parameters:
        return np.zeros(0), []
    return ContextParameterNames(system)


def derive_linearization(
    system: System,
    output: OutputMap,
    state_samples: np.ndarray,
    *,
    symbolic_parameters: bool = True,
    parameters: np.ndarray | None = None,
    parameter_names: Sequence[str] | None = None,
    max_condition: float = 1e12,
    seed: int = 0,
    model_context: Context | None = None,
) -> DerivedLinearization:
    """Derive gamma, xi(x), b(x) and A(x) of ``system`` with outputs ``output(x)``.

    Args:
        system: a continuous-time plant: a scalar-convertible Python system (its input
            port named ``u`` or its only input port) or a MultibodyPlant (at most
            3 degrees of freedom).
        output: maps the state Variables (numpy object array, size n) to the q outputs as
            Drake Expressions, e.g. ``lambda x: x[[0, 1, 2, 5]]``; q may be below the
            number m of inputs (A(x) is then q x m, wide, and must have full row rank).
        state_samples: (N, n) states of the set where the relative degree must hold.
        symbolic_parameters: keep the system's numeric Context parameters as symbols
            (the default), so that :meth:`DerivedLinearization.with_parameters` rebinds
            them; their default values are bound.
        parameters: the parameter values to bind and to check the relative degree with
            (default: those of the system's default Context).
        parameter_names: names of the parameter entries (default ``p<group>[<index>]``).
        max_condition: the decoupling matrix must have a condition number below this at
            every sample.
        seed: seeds the random points of the zero test.
        model_context: for a MultibodyPlant, a Context of ``system`` whose parameters
            (masses, inertias, set by ``RigidBody.SetSpatialInertiaInBodyFrame`` or
            ``SetMass``) are the model's; they enter the derivation as constants
            (default: the plant's default Context).

    Returns:
        The derivation bound to the system's default parameters.

    Raises:
        ValueError: if the system does not convert to symbolic or is not control-affine;
            if an output is never reached by the input; if the relative degree changes
            across the samples; if the decoupling matrix (q x m) has rank below q at a
            sample.
    """
    samples, n, m = _checked_samples(system, state_samples)
    default_p, names = _bound_parameters(system, symbolic_parameters, parameters, parameter_names)
    x = MakeVectorVariable(n, "x")
    u = MakeVectorVariable(m, "u")
    p = MakeVectorVariable(len(default_p), "p") if len(default_p) else np.zeros(0, dtype=object)
    zero = _ZeroTest(list(x) + list(u) + list(p), np.random.default_rng(seed))
    if model_context is not None and not isinstance(system, MultibodyPlant):
        raise ValueError(
            f"model_context is for a MultibodyPlant; plant {system.get_name()!r} "
            f"({type(system).__name__}) takes its model's values as parameters="
        )
    f, g = _control_affine_split(system, x, u, p, zero, model_context)
    h = _outputs(output, x, m)
    symbols = [to_sympy(v) for v in list(x) + list(p)]
    arguments = np.hstack([samples, np.broadcast_to(default_p, (len(samples), len(default_p)))])
    chains = [
        _lie_chain(j, hj, f, g, x, zero, symbols, arguments, samples) for j, hj in enumerate(h)
    ]
    gamma = [chain.relative_degree for chain in chains]
    xi = [e for chain in chains for e in chain.xi]
    derivation = _Derivation(
        tuple(gamma),
        n,
        m,
        tuple(names),
        xi,
        [chain.drift for chain in chains],
        np.array([chain.decoupling_row for chain in chains], dtype=object),
        _linear_matrix(xi, x, zero),
        symbols,
    )
    linearization = DerivedLinearization(derivation, default_p)
    _check_decoupling(linearization, samples, max_condition)
    return linearization


def _checked_samples(system: System, state_samples: np.ndarray) -> tuple[np.ndarray, int, int]:
    """The state samples as an (N, n) float array, with n and the number of inputs m."""
    samples = np.atleast_2d(np.asarray(state_samples, float))
    m = PlantInputPort(system).size()
    n = (
        system.num_multibody_states()
        if isinstance(system, MultibodyPlant)
        else system.CreateDefaultContext().num_continuous_states()
    )
    if samples.shape[1] != n or len(samples) < 1:
        raise ValueError(f"state_samples must have shape (N >= 1, {n}), got {samples.shape}")
    if not np.all(np.isfinite(samples)):
        raise ValueError("state_samples must be finite")
    return samples, n, m


def _bound_parameters(
    system: System,
    symbolic_parameters: bool,
    parameters: np.ndarray | None,
    parameter_names: Sequence[str] | None,
) -> tuple[np.ndarray, list[str]]:
    """The parameter values the derivation is bound to, and their names."""
    values, names = _parameters_of(system, symbolic_parameters)
    if parameters is not None:
        parameters = np.asarray(parameters, float).ravel()
        if parameters.shape != values.shape:
            raise ValueError(
                f"parameters must have {len(values)} entries, got shape {parameters.shape}"
            )
        values = parameters
    if not np.all(np.isfinite(values)):
        raise ValueError(
            f"the plant's parameters must be finite to derive its linearization, got "
            f"{values} (set them in its default context or pass parameters=)"
        )
    if parameter_names is not None:
        if len(parameter_names) != len(values):
            raise ValueError(
                f"parameter_names has {len(parameter_names)} names for {len(values)} parameters"
            )
        names = list(parameter_names)
    return values, names


def _control_affine_split(
    system: System,
    x: np.ndarray,
    u: np.ndarray,
    p: np.ndarray,
    zero: _ZeroTest,
    model_context: Context | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """f(x) and g(x) of x' = f(x) + g(x) u, checked control-affine."""
    dynamics = _symbolic_dynamics(system, x, u, p, model_context)
    xdot = np.array([_expr(e) for e in dynamics], dtype=object)
    f = zero.prune(np.array([e.Substitute(dict.fromkeys(u, 0.0)) for e in xdot], dtype=object))
    g = zero.prune(Jacobian(xdot, u))
    if not all(zero.is_zero(e) for e in Jacobian(g.ravel(), u).ravel()):
        raise ValueError(f"plant {system.get_name()!r} is not control-affine in its input u")
    return f, g


def _outputs(output: OutputMap, x: np.ndarray, m: int) -> list[Expression]:
    """h(x) as Expressions, at least one and at most as many as inputs."""
    h = [_expr(e) for e in output(x)]
    if not 1 <= len(h) <= m:
        raise ValueError(
            f"the output map gives {len(h)} outputs; feedback linearization needs between "
            f"1 and the number of inputs ({m})"
        )
    return h


@dataclass(frozen=True)
class _LieChain:
    """One output's chain h_j, L_f h_j, ... up to where the input enters."""

    relative_degree: int
    xi: list[Expression]
    drift: Expression
    decoupling_row: list[Expression]


def _lie_chain(
    j: int,
    hj: Expression,
    f: np.ndarray,
    g: np.ndarray,
    x: np.ndarray,
    zero: _ZeroTest,
    symbols: list,
    arguments: np.ndarray,
    samples: np.ndarray,
) -> _LieChain:
    """Lie derivatives of output ``j`` until L_g L_f^(k-1) h_j is non-zero at every sample.

    Raises:
        ValueError: if that happens at some samples only, or never within n derivatives.
    """
    n, q = len(x), g.shape[1]
    lie, xi = hj, []
    for order in range(1, n + 1):
        xi.append(lie)
        grad = zero.prune(Jacobian([lie], x)[0])
        lg = [_dot(grad, g[:, i]) for i in range(q)]
        lg = list(zero.prune(np.array(lg, dtype=object)))
        reached = _reached(lg, symbols, arguments)
        if reached.all():
            return _LieChain(order, xi, _dot(grad, f), lg)
        if reached.any():
            k = int(np.argmax(reached)), int(np.argmin(reached))
            raise ValueError(
                f"the relative degree of output {j} is not defined on the state set: the "
                f"input enters its derivative {order} at {int(reached.sum())} of "
                f"{len(reached)} samples (e.g. x = {samples[k[0]].round(3).tolist()}) but "
                f"not at the others (e.g. x = {samples[k[1]].round(3).tolist()})"
            )
        lie = zero.prune(np.array([_dot(grad, f)], dtype=object))[0]
    raise ValueError(f"output {j} is never reached by the input: L_g L_f^k h_{j} = 0 for k < {n}")


def _check_decoupling(
    linearization: DerivedLinearization, samples: np.ndarray, max_condition: float
) -> None:
    """Raises ValueError where A(x) has a condition number >= ``max_condition``."""
    _, A = linearization.drift_and_decoupling(samples)
    cond = np.linalg.cond(A)
    bad = ~(np.isfinite(cond) & (cond < max_condition))
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(
            f"the decoupling matrix is singular (condition number {cond[k]:.3g} >= "
            f"{max_condition:.3g}) at {int(bad.sum())} of {len(samples)} samples, e.g. "
            f"x = {samples[k].round(3).tolist()}: the vector relative degree is not defined there"
        )


def _reached(lg: list[Expression], symbols: list, arguments: np.ndarray) -> np.ndarray:
    """Where the row L_g L_f^k h is not zero, at every sample."""
    if all(e.EqualTo(0) for e in lg):
        return np.zeros(len(arguments), bool)
    values = _Compiled.of(lg, symbols).batch(arguments)
    norm = np.linalg.norm(values, axis=1)
    scale = max(1.0, float(np.nanmax(norm)) if np.isfinite(norm).any() else 1.0)
    return ~(norm <= 1e-9 * scale)


def _linear_matrix(xi: list[Expression], x: np.ndarray, zero: _ZeroTest) -> np.ndarray | None:
    """d xi / dx when xi is linear in x (a constant Jacobian and xi(0) = 0), else None."""
    state = {v.get_id() for v in x}
    jac = zero.prune(Jacobian(xi, x))
    for e in jac.ravel():
        if any(v.get_id() in state for v in e.GetVariables()):
            return None
    at_zero = [e.Substitute(dict.fromkeys(x, 0.0)) for e in xi]
    if not all(zero.is_zero(_expr(e)) for e in at_zero):
        return None
    return jac
