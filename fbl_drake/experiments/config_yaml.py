"""An experiment config read from YAML (safely, with overrides) and written back."""

import dataclasses
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from pydrake.common.yaml import yaml_dump_typed, yaml_load_data

from fbl_drake import checks
from fbl_drake.experiments.config_overrides import (
    chosen_learner,
    merge,
    parse_override,
    setting_at,
    yaml_problem,
)
from fbl_drake.experiments.config_schema import VARIANTS, ExperimentConfig, defaults_for
from fbl_drake.experiments.systems import SYSTEMS

__all__ = ["dump_config", "load_config"]


def load_config(path: str | Path | None = None, overrides: Sequence[str] = ()) -> ExperimentConfig:
    """The system's defaults, then the YAML file at ``path``, then ``KEY=VALUE`` overrides
    (dotted keys, YAML values: ``learner.learning_rate=0.01``); validated.

    The system (``system=...``) and the learner (``learner=ppo``, or a tagged
    ``learner: !PPOConfig {...}``) are read first, from the last override that gives them,
    else from the file, so that the defaults are that system's with that learner (its
    learner settings, and the basis that learner uses on it).

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ConfigError: for malformed YAML, unknown keys, wrongly typed values, settings written
            the way older versions did (the message says how to write them now) or
            invalid settings.
    """
    layers = [] if path is None else [(f"config file {path}", _read_file(Path(path)))]
    layers += [(f"override {item!r}", parse_override(item)) for item in overrides]
    system, learner = ExperimentConfig.system, None
    for _, data in layers:
        if isinstance(data, dict):
            system = data.get("system", system)
            learner = chosen_learner(data.get("learner")) or learner
    config = defaults_for(system, learner)
    for origin, data in layers:
        config = merge(config, data, origin)
    return config.validate()


def _read_file(path: Path) -> Any:
    if not path.is_file():
        raise FileNotFoundError(f"no config file at {path}")
    text = path.read_text(encoding="utf-8")
    if not text.strip():
        raise checks.ConfigError(
            f"config file {path} is empty; expected a YAML mapping of settings"
        )
    try:
        return yaml_load_data(text, private=True)
    except yaml.YAMLError as error:
        raise checks.ConfigError(f"malformed config file {yaml_problem(error, path)}") from None


# Dumping -------------------------------------------------------------------------------


def dump_config(config: ExperimentConfig) -> str:
    """The config as YAML text that :func:`load_config` reads back to an equal config:
    every tagged setting shows its tag, and settings that only another plant family reads
    (``attitude``, ``arm``) are left out."""
    text = yaml_dump_typed(config)
    for path, _, _ in VARIANTS:
        text = _with_tag(text, path, setting_at(config, path))
    for system, entry in SYSTEMS.items():
        if system != config.system:
            for name in entry.own_settings:
                if name not in SYSTEMS[config.system].own_settings:
                    text = _without_top_level(text, name)
    return text


def _with_tag(text: str, path: tuple[str, ...], value: Any) -> str:
    """``text`` with the tag of ``value``, the mapping at ``path``, on its line
    (yaml_dump_typed leaves it off for a union's first option), and its settings that are
    None as ``null`` (yaml_dump_typed leaves them out: they would load as the defaults)."""
    lines = text.split("\n")
    start, indent = 0, ""
    for depth, part in enumerate(path):
        for i in range(start, len(lines)):
            line = lines[i]
            if line.startswith(indent) and not line[len(indent) :].startswith(" "):
                if line[len(indent) :].startswith(f"{part}:"):
                    start = i
                    break
                if depth and i > start and len(line) - len(line.lstrip()) < len(indent):
                    return text  # left the parent's block: not there
        else:
            return text
        if depth + 1 < len(path):
            start, indent = start + 1, indent + "  "
    head, rest = lines[start].split(":", 1)
    if not rest.strip().startswith("!"):
        tag = type(value).__name__
        lines[start] = f"{head}: !{tag}{(' ' + rest.strip()) if rest.strip() else ''}"
    nulls = [
        f"{indent}  {f.name}: null"
        for f in dataclasses.fields(value)
        if getattr(value, f.name) is None
    ]
    if nulls and lines[start].endswith("{}"):
        lines[start] = lines[start][:-3]
    lines[start + 1 : start + 1] = nulls
    return "\n".join(lines)


def _without_top_level(text: str, name: str) -> str:
    return re.sub(rf"^{name}:.*\n(?:[ -].*\n)*", "", text, count=1, flags=re.MULTILINE)
