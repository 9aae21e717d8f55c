"""Reading an experiment config: the YAML file (`load_config`), its ``--set KEY=VALUE``
overrides (`parse_override`) and a nested dict (`config_from_dict`), each validated into a
`geoal.config.ExperimentConfig` or refused with one `ConfigError` line."""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

import yaml
from pydantic import ValidationError

from geoal.config import ExperimentConfig, one_line
from geoal.errors import ConfigError
from geoal.registry import get_experiment


class _Loader(yaml.SafeLoader):
    """YAML 1.1 reads ``1e-3`` as a string (it wants ``1.0e-3``); read it as a float."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _yaml(text: str):
    return yaml.load(text, Loader=_Loader)  # noqa: S506 — a SafeLoader subclass


def _set_path(tree: dict, dotted: str, value: object) -> None:
    keys = dotted.split(".")
    node = tree
    for i, key in enumerate(keys[:-1]):
        child = node.setdefault(key, {})
        if not isinstance(child, dict):
            raise ConfigError(f"--set {dotted}: '{'.'.join(keys[: i + 1])}' is not a section")
        node = child
    node[keys[-1]] = value


def parse_override(text: str) -> tuple[str, object]:
    """Split ``a.b=value``; the value is parsed as YAML (``1e-3`` → float, ``[1, 2]`` → list)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. --set train.lr=1e-3")
    try:
        value = _yaml(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def config_from_dict(tree: dict, source: str = "config") -> ExperimentConfig:
    """Validate a nested dict into an `ExperimentConfig`; raises `ConfigError`."""
    try:
        return ExperimentConfig.model_validate(tree)
    except ValidationError as err:
        raise ConfigError(one_line(err, source)) from None


def _with_path(data: object, path: object) -> dict:
    """``--set data.path=FILE``: the config's experiment keeps its section if it reads a file
    (``kind: demos``, a plugin's); otherwise the section becomes a user's pool .npz (``kind: npz``)."""
    if isinstance(data, Mapping) and "kind" in data:
        try:
            if "path" in get_experiment(str(data["kind"])).Data.model_fields:
                return {**data, "path": path}
        except ConfigError:  # an unknown kind: validation names it
            pass
    return {"kind": "npz", "path": path}


def load_config(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> ExperimentConfig:
    """Read a YAML experiment file, apply ``--set a.b=value`` overrides, validate.

    Args:
        path: The YAML file.
        overrides: Items of the form ``a.b=value``. ``data.path=FILE.npz`` replaces the whole
            data section by a user's .npz (``kind: npz``), unless the config's experiment reads
            a file itself (``kind: demos``: a user's stream experiment).

    Returns:
        The validated config.

    Raises:
        ConfigError: one line naming the file, the field and the rule.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file (see configs/ for the shipped ones)")
    try:
        tree = _yaml(path.read_text(encoding="utf-8")) or {}
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text (byte {err.start}); give a YAML config file, "
                          "e.g. one of configs/") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML ({err.__class__.__name__})") from None
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return config_from_dict(apply_overrides(tree, overrides), source=str(path))


def apply_overrides(tree: dict, overrides: list[str] | tuple[str, ...]) -> dict:
    """``tree`` (a config as nested dicts, changed in place and returned) with ``--set
    a.b=value`` items applied; ``data.path=FILE`` as `load_config` describes."""
    for item in overrides:
        key, value = parse_override(item)
        if key == "data.path":  # a user's own data replace the config's data section
            tree["data"] = _with_path(tree.get("data"), value)
            continue
        _set_path(tree, key, value)
    return tree
