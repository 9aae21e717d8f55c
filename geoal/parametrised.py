"""A choice the config names — an acquisition strategy, a stopping rule, a stream decision rule:
a class with a registry name and its parameters as a nested ``Params``, built from its config
entry by `from_spec`.

A config entry is a registry name or ``module:ClassName`` (a user's own class, or an instance
of it), alone or as a mapping ``{name: ..., <its parameters>}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TypeVar

from pydantic import ValidationError

from geoal.config import Strict, one_line
from geoal.errors import ConfigError
from geoal.registry import import_object

P = TypeVar("P", bound="Parametrised")


class Parametrised:
    """A named choice of the config with its parameters.

    A subclass with parameters declares them as a nested ``Params`` (a `geoal.config.Strict`
    model, one documented field each); the config gives them beside the name.

    Args:
        params: the parameters (None: the defaults).
    """

    name: str = ""
    """The registry name (set by ``@register``, or by `from_spec` for a user's class)."""

    class Params(Strict):
        """No parameters."""

    def __init__(self, params: Strict | None = None):
        self.params = params if params is not None else self.Params()


def from_spec(spec: str | Mapping[str, object], registry: Mapping[str, type[P]], base: type[P],
              field: str, noun: str) -> P:
    """The ``base`` instance a config entry ``spec`` names, its parameters validated.

    Args:
        spec: the config entry: a name or ``module:attribute``, alone or as ``{name: ..., ...}``.
        registry: name → ``base`` subclass.
        base: the class every choice derives from.
        field: the config field, for messages (``acquisition.strategies``).
        noun: what a choice is called, for messages (``strategy``).

    Raises:
        ConfigError: an unknown name, an attribute that is not a ``base``, parameters given to
            an instance, or parameters the class's ``Params`` reject (one line naming the
            choice and the field).
    """
    params = dict(spec) if isinstance(spec, Mapping) else {"name": spec}
    name = str(params.pop("name", ""))
    if ":" in name:
        obj = import_object(name, field, f"a {base.__name__} subclass")
        if isinstance(obj, base):
            if params:
                raise ConfigError(f"{field}: {name!r} is a {base.__name__} instance, which takes no "
                                  "parameters from the config; name its class instead")
            obj.name = obj.name or name
            return obj
        if not (isinstance(obj, type) and issubclass(obj, base)):
            raise ConfigError(f"{field}: {name!r} is not a {base.__module__}.{base.__name__} subclass "
                              "or instance")
        cls = obj
    elif name in registry:
        cls = registry[name]
    else:
        raise ConfigError(f"{field}: unknown {noun} {name!r}; known: {', '.join(sorted(registry))} "
                          "(or 'module:ClassName' for your own)")
    try:
        choice = cls(cls.Params.model_validate(params))
    except ValidationError as err:
        raise ConfigError(one_line(err, f"{field}: {name}")) from None
    choice.name = choice.name or name
    return choice
