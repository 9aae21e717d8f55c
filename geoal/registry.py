"""Plugins by name: the experiment registry that `geoal.config` validates ``data`` through, and
the ``module:ClassName`` import that both registries (experiments, `geoal.acquisition`'s
strategies) use.

Below the config in the import order: it imports no experiment module and no config — a
built-in experiment's module is imported by name when its ``kind`` is first asked for, and
registers itself (`geoal.experiments.register`) as it is imported.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from geoal.errors import ConfigError

EXPERIMENTS: dict[str, type] = {}
"""``data.kind`` → experiment class (`geoal.experiments.Experiment`; built-ins appear once
first asked for)."""

BUILTIN = {"toy": "geoal.experiments.toy", "npz": "geoal.experiments.npz",
           "pendulum": "geoal.experiments.pendulum", "panda": "geoal.experiments.panda",
           "demos": "geoal.experiments.demos"}
"""Built-in experiments by kind → the module that registers them (imported on first use)."""


def import_object(spec: str, field: str, what: str) -> object:
    """The object ``module:Name`` names, its module imported.

    Args:
        spec: ``module:Name``.
        field: the config field that named it (for the message).
        what: what it should be, e.g. ``a Strategy subclass``.

    Raises:
        ConfigError: the module or the name cannot be imported.
    """
    module, _, attr = spec.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"{field}: cannot import {spec!r} ({err.__class__.__name__}: {err}); "
                          f"give 'module:ClassName' of {what} importable from here") from None


def _is_experiment(obj: object) -> bool:
    """Whether ``obj`` subclasses `geoal.experiments.Experiment` (by its MRO: this module
    imports no experiment)."""
    return isinstance(obj, type) and any(
        c.__module__ == "geoal.experiments.base" and c.__qualname__ == "Experiment"
        for c in obj.__mro__)


def add_experiment(cls: type) -> type:
    """Add ``cls`` to `EXPERIMENTS` under its ``kind``.

    Raises:
        TypeError: no ``kind``, or no nested ``Data`` section whose ``kind`` defaults to it.
        ValueError: another class is registered under that kind.
    """
    kind = getattr(cls, "kind", None)
    data = getattr(cls, "Data", None)
    fields = getattr(data, "model_fields", {})
    if not kind or "kind" not in fields or fields["kind"].default != kind:
        raise TypeError(f"{cls.__name__}: an experiment needs a kind and a nested Data section "
                        "whose kind field defaults to it")
    if kind in EXPERIMENTS and EXPERIMENTS[kind].__qualname__ != cls.__qualname__:
        raise ValueError(f"an experiment named {kind!r} is already registered")
    EXPERIMENTS[kind] = cls
    return cls


def get_experiment(kind: str) -> type:
    """The experiment class registered as ``kind`` (a built-in is imported on first use), or
    ``module:ClassName`` of a user's experiment (the module is imported, which registers it).

    Raises:
        ConfigError: no experiment of that name.
    """
    if ":" in kind:
        cls = import_object(kind, "data.kind", "an Experiment")
        if not _is_experiment(cls):
            raise ConfigError(f"data.kind: {kind!r} is not a geoal.experiments.Experiment")
        return add_experiment(cls)
    if kind not in EXPERIMENTS and kind in BUILTIN:
        importlib.import_module(BUILTIN[kind])
    if kind not in EXPERIMENTS:
        known = ", ".join(sorted(set(EXPERIMENTS) | set(BUILTIN)))
        raise ConfigError(f"data.kind: unknown experiment {kind!r}; known: {known} (a plugin "
                          "registers itself with @geoal.experiments.register when imported)")
    return EXPERIMENTS[kind]


def registrar(table: dict[str, type], what: str) -> Callable[[str], Callable[[type], type]]:
    """The ``@register("name")`` class decorator of one registry ``table`` (strategies, decision
    rules): it sets the class's ``name`` and refuses a second class under a taken name."""

    def register(name: str) -> Callable[[type], type]:
        def add(cls: type) -> type:
            if name in table and table[name] is not cls:
                raise ValueError(f"a {what} named {name!r} is already registered")
            cls.name = name
            table[name] = cls
            return cls

        return add

    register.__doc__ = f"Class decorator adding a {what} class to its registry under ``name``."
    return register
