"""Stopping rules of the pool loop (``acquisition.stop``; beyond the paper, whose toy runs a
fixed number of rounds).

A rule reads a lane's history — its rounds so far, as rounds.csv holds them — and says whether
the lane should stop after the last of them, without acquiring again. A lane stops when any of
its rules says so. The same rules judge a finished lane after the fact (`first_stop`), which is
how a run of all rounds reports the labels each rule would have saved.

Columns a rule may read (`geoal.pool.lane_round` writes them every round): ``round``,
``n_train``, ``tau``, ``test_recon_error``, ``pool_max_mf`` (the highest MF over the pool
points not acquired yet) and ``pool_neg_bound`` (their mean negative IWAE bound: the loss on
the unlabelled pool, no test set needed).

Rules are registered by name (`STOP_RULES`), each a small class with its own ``Params``, given
in the config as the strategies are: ``stop: [mf, {name: budget, labels: 40}]``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Annotated, Literal

import pandas as pd
from pydantic import Field

from geoal.config import Strict
from geoal.parametrised import Parametrised, from_spec
from geoal.registry import registrar


class StopRule(Parametrised, ABC):
    """Whether a lane stops after its latest round. Parameters, if any, as a nested ``Params``
    (`geoal.parametrised.Parametrised`)."""

    @abstractmethod
    def stop(self, history: pd.DataFrame) -> bool:
        """True when the lane should not acquire after the last row of ``history`` (its rounds
        0..r in order, one row each)."""


STOP_RULES: dict[str, type[StopRule]] = {}
"""The stopping-rule registry: name → `StopRule` subclass."""

register = registrar(STOP_RULES, "stopping rule")


@register("mf")
class MagnificationBelowThreshold(StopRule):
    """The paper's trigger turned into a rule to stop: no pool point left with MF above τ, so
    the magnification factor asks for nothing more (the stream loop's stop, paper Section
    methods-active-learning)."""

    def stop(self, history):
        last = history.iloc[-1]
        return bool(last["pool_max_mf"] < last["tau"])


@register("plateau")
class Plateau(StopRule):
    """The error has stopped falling: the best value of the last ``rounds`` rounds is not
    ``tolerance`` (relative) below the best before them."""

    class Params(Strict):
        metric: Literal["pool_neg_bound", "test_recon_error"] = "pool_neg_bound"
        """What must keep falling: the negative bound on the unlabelled pool (needs nothing but
        the pool) or the test reconstruction error (needs a labelled test set)."""
        rounds: Annotated[int, Field(gt=0)] = 2
        """m: rounds without improvement before the lane stops."""
        tolerance: Annotated[float, Field(ge=0)] = 0.01
        """Smallest relative fall of the best value that counts as an improvement."""

    def stop(self, history):
        values = history[self.params.metric].to_numpy(dtype=float)
        m = self.params.rounds
        if len(values) <= m:
            return False
        before, recent = values[:-m].min(), values[-m:].min()
        return bool(recent > before - self.params.tolerance * abs(before))


@register("budget")
class LabelBudget(StopRule):
    """A label budget: stop once ``labels`` points have been acquired."""

    class Params(Strict):
        labels: Annotated[int, Field(gt=0)] = 50
        """Acquired points after which the lane stops."""

    def stop(self, history):
        acquired = history["n_train"].iloc[-1] - history["n_train"].iloc[0]
        return bool(acquired >= self.params.labels)


def get_stop_rule(spec: str | Mapping[str, object]) -> StopRule:
    """A stopping rule from its config entry (`geoal.parametrised.from_spec`): a registry name
    or ``module:ClassName``, alone or as ``{name: ..., <its parameters>}``.

    Raises:
        ConfigError: an unknown name or parameters the rule's ``Params`` reject.
    """
    return from_spec(spec, STOP_RULES, StopRule, "acquisition.stop", "stopping rule")


def named(column: pd.Series) -> pd.Series:
    """Which cells of a rounds table's ``stopped_by`` column name a rule (an empty cell is NaN
    when read back from a csv, "" in memory)."""
    return column.notna() & (column.astype(str) != "")


def first_stop(rule: StopRule, history: pd.DataFrame) -> int | None:
    """The first round after which ``rule`` stops the lane ``history`` (rows 0..R), or None if
    it never does before the last round."""
    for r in range(len(history) - 1):
        if rule.stop(history.iloc[: r + 1]):
            return int(history["round"].iloc[r])
    return None
