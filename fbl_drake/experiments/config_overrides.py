"""Settings merged into an experiment config: ``-o KEY=VALUE`` overrides, and the parsed
YAML of a config file (:func:`merge`), with errors that name the setting and say how to
write a setting the way older versions did.

``-o learner=ppo`` (``basis=rbf``, ``tracking.reference=square-wave``) chooses a kind with
the system's settings of it, and ``-o learner.epochs=7`` sets one setting of the kind in
use.
"""

import copy
import dataclasses
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from pydrake.common.yaml import yaml_dump, yaml_load_data, yaml_load_typed

from fbl_drake import checks
from fbl_drake.bases.basis_config import BASES
from fbl_drake.experiments.config_schema import VARIANTS, ExperimentConfig
from fbl_drake.experiments.learners import LEARNERS
from fbl_drake.experiments.systems import SYSTEMS
from fbl_drake.experiments.tracking_config import REFERENCE_KINDS

__all__ = [
    "PAPER_RBF_BASIS",
    "apply_overrides",
    "apply_section_overrides",
    "chosen_learner",
    "merge",
    "parse_override",
    "process_worker_overrides",
    "setting_at",
    "with_epochs",
    "yaml_problem",
]

#: The paper's double-pendulum basis as overrides: 150 Gaussian RBFs at width 1 (what the
#: REINFORCE reproduction and the SB3 comparison use; the library's default is polynomial).
PAPER_RBF_BASIS = ("basis=rbf", "basis.num_functions=150", "basis.width_scale=1.0")
#: The blocks each learner had before its settings became the tagged ``learner``.
_OLD_LEARNER_BLOCKS = {name.replace("-", "_"): name for name in LEARNERS}
#: The tracking settings that became the reference's.
_OLD_REFERENCE_SETTINGS = ("amplitude", "frequency", "offset", "period")


def apply_overrides(config: ExperimentConfig, overrides: Sequence[str]) -> ExperimentConfig:
    """``config`` with ``KEY=VALUE`` overrides applied in order, validated (a learner chosen
    here keeps the config's basis)."""
    for item in overrides:
        config = merge(config, parse_override(item), f"override {item!r}")
    return config.validate()


def apply_section_overrides(sections: dict[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """``sections`` (settings dataclasses by section name, e.g. ``{"arm": ArmEffects()}``)
    with ``SECTION.KEY=VALUE`` overrides merged in as :func:`load_config` merges them, not
    validated: for a command that reads a few sections only (``fbl_drake robot arm``).

    Raises:
        ConfigError: for an override of another section, an unknown key or a wrongly typed
            value.
    """
    sections = dict(sections)
    for item in overrides:
        data = parse_override(item)
        (name, value), *_ = data.items()
        if name not in sections or not isinstance(value, dict):
            keys = ", ".join(f"{section}.KEY" for section in sections)
            raise checks.ConfigError(f"override {item!r}: this command reads only {keys}")
        try:
            sections[name] = yaml_load_typed(
                schema=type(sections[name]), data=yaml_dump(value), defaults=sections[name]
            )
        except _LOAD_ERRORS as error:
            why = _load_problem(sections[name], value, error, f"{name}.")
            raise checks.ConfigError(f"malformed override {item!r}: {why}") from None
    return sections


def with_epochs(config: ExperimentConfig, epochs: int) -> ExperimentConfig:
    """``config`` with its learner's budget set to ``epochs`` (least squares: its rounds),
    as the CLI's ``--epochs``; validated."""
    setting = LEARNERS[config.learner_name].epochs_setting
    learner = dataclasses.replace(config.learner, **{setting: epochs})
    return dataclasses.replace(config, learner=learner).validate()


def process_worker_overrides(num_workers: int) -> list[str]:
    """The overrides that collect rollouts on ``num_workers`` local processes (none for
    one: the serial worker), as ``--workers N`` of the command line does."""
    if num_workers <= 1:
        return []
    return ["workers.backend=process", f"workers.num_workers={num_workers}"]


def parse_override(item: str) -> dict[str, Any]:
    """``KEY=VALUE`` as the nested mapping it sets (``learner.rounds=5``: ``{"learner":
    {"rounds": 5}}``), the value read as YAML."""
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
        raise checks.ConfigError(f"override {item!r} must look like KEY=VALUE (e.g. seed=3)")
    try:
        nested: Any = yaml_load_data(value, private=True) if value.strip() else None
    except yaml.YAMLError as error:
        raise checks.ConfigError(
            f"malformed config override {item!r}: {yaml_problem(error, None)}"
        ) from None
    for part in reversed(key.strip().split(".")):
        nested = {part: nested}
    return nested


def yaml_problem(error: yaml.YAMLError, path: Path | None) -> str:
    """PyYAML's error on one line: ``FILE, line L, column C: what`` (the value of an
    override has no file)."""
    mark = getattr(error, "problem_mark", None)
    what = getattr(error, "problem", None) or str(error).replace("\n", " ")
    context = getattr(error, "context", None)
    if context:
        what = f"{what} ({context})"
    where = [] if path is None else [str(path)]
    if mark is not None:
        where += [f"line {mark.line + 1}", f"column {mark.column + 1}"]
    return f"{', '.join(where)}: {what}" if where else what


def chosen_learner(value: Any) -> type | None:
    """The settings class a ``learner`` value chooses (a name or a tagged mapping)."""
    kinds = VARIANTS[0][1]
    if isinstance(value, str):
        return kinds.get(value)
    if isinstance(value, dict) and "_tag" in value:
        return next((c for c in kinds.values() if "!" + c.__name__ == value["_tag"]), None)
    return None


def merge(config: ExperimentConfig, data: Any, origin: str) -> ExperimentConfig:
    """``config`` with the settings of ``data`` (parsed YAML) merged in."""
    if not isinstance(data, dict):
        raise checks.ConfigError(
            f"malformed {origin}: expected a YAML mapping of settings, got {data!r:.60}"
        )
    data = copy.deepcopy(data)
    _reject_old_style(data, origin)
    for path, kinds, what in VARIANTS:
        config = _resolve_variant(config, data, path, kinds, what, origin)
    try:
        return yaml_load_typed(schema=ExperimentConfig, data=yaml_dump(data), defaults=config)
    except _LOAD_ERRORS as error:
        raise checks.ConfigError(
            f"malformed {origin}: {_load_problem(config, data, error)}"
        ) from None


#: What Drake's typed loader raises for a value of the wrong type or an unknown key.
_LOAD_ERRORS = (RuntimeError, TypeError, ValueError, KeyError, AssertionError)


def _load_problem(config: Any, data: dict[str, Any], error: Exception, prefix: str = "") -> str:
    """The typed loader's ``error`` for ``data`` merged into ``config`` (a settings
    dataclass), naming the setting it is about (``prefix``: the path of ``config`` in the
    experiment, ``arm.``): each setting of ``data`` is loaded alone until one fails
    (Drake's message names the value, not where it is)."""
    for path, value in _leaves(data):
        single: Any = value
        for depth in range(len(path), 0, -1):
            parent = _at(data, path[: depth - 1])
            single = {path[depth - 1]: single}
            if "_tag" in parent:
                single["_tag"] = parent["_tag"]
        try:
            yaml_load_typed(schema=type(config), data=yaml_dump(single), defaults=config)
        except _LOAD_ERRORS as failed:
            key, expected = prefix + ".".join(path), _field_type(config, path)
            if expected is None:
                return f"{key} is not a setting ({failed})"
            return f"{key} must be {expected}, got {value!r} ({failed})"
    return str(error)


def _leaves(data: dict[str, Any], path: tuple[str, ...] = ()):
    """(path, value) of every setting in ``data``, nested mappings walked (tags skipped)."""
    for key, value in data.items():
        if key == "_tag":
            continue
        if isinstance(value, dict) and value:
            yield from _leaves(value, (*path, key))
        else:
            yield (*path, key), value


def _at(data: dict[str, Any], path: tuple[str, ...]) -> dict[str, Any]:
    for part in path:
        data = data[part]
    return data


def _field_type(config: Any, path: tuple[str, ...]) -> str | None:
    """What the setting at ``path`` of ``config`` must be, from its dataclass field
    (``an integer``, ``a list of numbers``); None for a key that is not a setting."""
    for depth, part in enumerate(path):
        fields = (
            {f.name: f for f in dataclasses.fields(config)}
            if dataclasses.is_dataclass(config)
            else {}
        )
        if part not in fields:
            return None
        if depth + 1 == len(path):
            return _type_phrase(fields[part].type)
        config = getattr(config, part)
    return None


#: How a message names the value a field of each type takes.
_TYPE_PHRASES = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}


def _type_phrase(kind: Any) -> str:
    if kind in _TYPE_PHRASES:
        return _TYPE_PHRASES[kind]
    args = [a for a in typing.get_args(kind) if a is not type(None)]
    if typing.get_origin(kind) is list and len(args) == 1:
        return f"a list of {_TYPE_PHRASES.get(args[0], str(args[0])).split(' ', 1)[-1]}s"
    if len(args) < len(typing.get_args(kind)) and len(args) == 1:
        return f"{_type_phrase(args[0])} or null"
    if dataclasses.is_dataclass(kind):
        return f"a mapping of its settings ({', '.join(f.name for f in dataclasses.fields(kind))})"
    return f"of type {getattr(kind, '__name__', kind)}"


def _resolve_variant(
    config: ExperimentConfig,
    data: dict[str, Any],
    path: tuple[str, ...],
    kinds: dict[str, type],
    what: str,
    origin: str,
) -> ExperimentConfig:
    """Make the tagged setting at ``path`` of ``data`` a mapping tagged with its class, and
    ``config``'s value there one of that class (the system's settings of it when the kind
    changes), so that Drake merges the mapping into it field by field."""
    parent = data
    for part in path[:-1]:
        parent = parent.get(part)
        if not isinstance(parent, dict):
            return config
    if path[-1] not in parent:
        return config
    dotted = ".".join(path)
    value, current = parent[path[-1]], setting_at(config, path)
    settings_class = _variant_class(value, kinds, type(current), dotted, what, origin)
    if type(current) is not settings_class:
        system = SYSTEMS.get(data.get("system", config.system), SYSTEMS["double-pendulum"])
        config = _replaced(config, path, system.block(settings_class))
    mapping = {} if isinstance(value, str) else dict(value)
    mapping.pop("_tag", None)
    names = [f.name for f in dataclasses.fields(settings_class)]
    for key in mapping:
        if key not in names:
            raise checks.ConfigError(
                _not_applying(origin, dotted, key, settings_class, kinds, what)
            )
    parent[path[-1]] = {**mapping, "_tag": "!" + settings_class.__name__}
    return config


def _variant_class(
    value: Any, kinds: dict[str, type], current: type, dotted: str, what: str, origin: str
) -> type:
    if isinstance(value, str):
        if value not in kinds:
            raise checks.ConfigError(
                f"{origin}: {dotted} {value!r} unknown; expected one of {tuple(kinds)}"
            )
        return kinds[value]
    if isinstance(value, dict):
        tag = value.get("_tag")
        if tag is None:
            return current
        for cls in kinds.values():
            if tag == "!" + cls.__name__:
                return cls
        tags = ", ".join("!" + cls.__name__ for cls in kinds.values())
        raise checks.ConfigError(f"{origin}: {dotted} tag {tag} unknown; expected one of {tags}")
    raise checks.ConfigError(
        f"{origin}: {dotted} must be a {what} name (one of {tuple(kinds)}) or a mapping of "
        f"its settings, got {value!r}"
    )


def _not_applying(
    origin: str, dotted: str, key: str, settings_class: type, kinds: dict[str, type], what: str
) -> str:
    names = [f.name for f in dataclasses.fields(settings_class)]
    name = next(n for n, cls in kinds.items() if cls is settings_class)
    having = [n for n, cls in kinds.items() if key in {f.name for f in dataclasses.fields(cls)}]
    message = (
        f"{origin}: {dotted}.{key} does not apply to the {name} {what} "
        f"({settings_class.__name__} has {', '.join(names) or 'no settings'})"
    )
    if having:
        message += f"; {', '.join(having)} {'has' if len(having) == 1 else 'have'} it: " + (
            f"choose one first with -o {dotted}={having[0]}"
        )
    return message


def setting_at(config: Any, path: tuple[str, ...]) -> Any:
    """The setting of ``config`` at the dotted ``path`` (``("tracking", "reference")``)."""
    for part in path:
        config = getattr(config, part)
    return config


def _replaced(config: Any, path: tuple[str, ...], value: Any) -> Any:
    if len(path) == 1:
        return dataclasses.replace(config, **{path[0]: value})
    inner = _replaced(getattr(config, path[0]), path[1:], value)
    return dataclasses.replace(config, **{path[0]: inner})


def _flow(mapping: dict[str, Any]) -> str:
    return yaml.safe_dump(mapping, default_flow_style=True, width=10**6).strip()


def _reject_old_style(data: dict[str, Any], origin: str) -> None:
    """Raise ConfigError, saying how to write it now, for a setting written the way it was
    before the learner, basis and reference became tagged settings."""
    for block, name in _OLD_LEARNER_BLOCKS.items():
        if block in data:
            _reject_old_learner_block(block, name, data[block], origin)
    basis = data.get("basis")
    if isinstance(basis, dict) and "kind" in basis and "_tag" not in basis:
        _reject_old_basis(basis, origin)
    tracking = data.get("tracking")
    if isinstance(tracking, dict) and set(_OLD_REFERENCE_SETTINGS) & set(tracking):
        _reject_old_tracking(tracking, origin)


def _reject_old_learner_block(block: str, name: str, settings: Any, origin: str) -> None:
    settings = settings if isinstance(settings, dict) else {}
    tag = LEARNERS[name].settings_class.__name__
    command = " ".join(f"-o learner.{k}={_flow({'v': v})[4:-1]}" for k, v in settings.items())
    raise checks.ConfigError(
        f"{origin}: the `{block}:` block is gone: a learner's settings are the tagged "
        f"`learner`; write `-o learner={name} {command or '-o learner.SETTING=VALUE'}`, "
        f"or in YAML `learner: !{tag} {_flow(settings)}` (and no `learner: {name}` beside it)"
    )


def _reject_old_basis(basis: dict[str, Any], origin: str) -> None:
    kind, rest = basis["kind"], {k: v for k, v in basis.items() if k != "kind"}
    if kind not in BASES:
        raise checks.ConfigError(
            f"{origin}: basis.kind is gone, and basis kind {kind!r} is unknown; choose one "
            f"of {tuple(BASES)} with -o basis=KIND (YAML: basis: !PolynomialConfig {{...}})"
        )
    raise checks.ConfigError(
        f"{origin}: basis.kind is gone: the basis's tag is its kind; write `-o basis={kind}` "
        f"(then -o basis.SETTING=VALUE), or in YAML "
        f"`basis: !{BASES[kind].__name__} {_flow(rest)}`"
    )


def _reject_old_tracking(tracking: dict[str, Any], origin: str) -> None:
    moved = {k: tracking[k] for k in _OLD_REFERENCE_SETTINGS if k in tracking}
    reference = tracking.get("reference")
    if not isinstance(reference, str) or reference not in REFERENCE_KINDS:
        reference = "square-wave" if "period" in moved else "sinusoid"
    settings_class = REFERENCE_KINDS[reference]
    keys = ", ".join(f"tracking.{k}" for k in moved)
    command = " ".join(f"-o tracking.reference.{k}={v}" for k, v in moved.items())
    kinds = "; ".join(
        f"{n}: {', '.join(f.name for f in dataclasses.fields(c)) or 'none'}"
        for n, c in REFERENCE_KINDS.items()
    )
    raise checks.ConfigError(
        f"{origin}: {keys} {'is a setting' if len(moved) == 1 else 'are settings'} of the "
        f"reference now, and each reference has only its own "
        f"({kinds}); write `-o tracking.reference={reference} {command}`, or in YAML "
        f"`tracking: {{reference: !{settings_class.__name__} {_flow(moved)}}}`"
    )
