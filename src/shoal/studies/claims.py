"""The paper's published claims, and how a reproduction judges shoal against each one.

A :class:`Claim` is one statement of the paper's section 5 (a number, a bound, a yes/no) with
the quantity of a run that answers it (a key of :func:`shoal.studies.reproduce.derived_quantities`),
a :class:`Check` that says when shoal's values over the seeds match it, and the known reason
when they do not. :func:`judge` applies the check to the values of every seed; nothing is
judged from a stored number.

Checks over the values ``v_1 .. v_K`` of K seeds (``None`` where a seed has no value, e.g. no
alarm happened):

* :class:`Near` ``(target, tolerance)``: the mean is within ``tolerance`` of ``target``;
* :class:`Above` / :class:`Below` ``(bound)``: every seed's value is above / below ``bound``
  (a claim such as "always above 2 m" must hold in every run);
* :class:`Between` ``(low, high)``: every seed's value lies in ``[low, high]``;
* :class:`Equals` ``(value)``: every seed's value equals ``value`` (a yes/no or a count);
* :class:`Exceeds` / :class:`Undercuts` ``(experiment, key)``: the mean is greater / smaller
  than the mean of ``key`` in another experiment (the paper's comparisons between cases).

A seed without a value fails every check except when all are missing and the paper's value is
itself missing (no claim to judge).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "NO_CAUSE",
    "Above",
    "Below",
    "Between",
    "Check",
    "Claim",
    "Equals",
    "Exceeds",
    "Near",
    "Undercuts",
    "Verdict",
    "judge",
    "numbers",
    "summary",
]


def numbers(values: Sequence[Any]) -> list[float]:
    """The finite numbers among ``values`` (booleans and strings left out)."""
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            continue
        if math.isfinite(float(v)):
            out.append(float(v))
    return out


def _fmt(x: float, integer: bool) -> str:
    return f"{x:.0f}" if integer else f"{x:.3g}" if abs(x) >= 100 else f"{x:.3f}"


def summary(values: Sequence[Any]) -> str:
    """Mean ± standard deviation over the seeds (the value alone when all agree), strings
    joined by '/', and how many seeds had no value."""
    if not values or all(v is None for v in values):
        return "-"
    nums = numbers(values)
    missing = sum(v is None for v in values)
    if not nums:
        text = "/".join(sorted({str(v) for v in values if v is not None}))
    else:
        integer = all(float(v).is_integer() for v in nums)
        mean = float(np.mean(nums))
        spread = float(np.std(nums))
        text = _fmt(mean, integer and spread == 0)
        if spread > 0:
            text = f"{_fmt(mean, False)} ± {_fmt(spread, False)}"
    if missing:
        text += f" ({missing} of {len(values)} seeds undefined)"
    return text


@dataclass(frozen=True)
class Verdict:
    """The outcome of one claim: ``matched`` (None: nothing to judge), and why."""

    matched: bool | None
    text: str


class Check(ABC):
    """When shoal's values over the seeds match a claim (subclasses below)."""

    @abstractmethod
    def holds(self, values: Sequence[Any], others: Mapping[str, Sequence[Mapping]]) -> bool:
        """Whether the values of every seed (``others``: every experiment's) match."""

    @abstractmethod
    def describe(self) -> str:
        """The check in a few words, for the verdict."""


def _complete(values: Sequence[Any]) -> list[float] | None:
    nums = numbers(values)
    return nums if values and len(nums) == len(values) else None


@dataclass(frozen=True)
class Near(Check):
    target: float
    tolerance: float

    def holds(self, values, others) -> bool:
        nums = _complete(values)
        return nums is not None and abs(float(np.mean(nums)) - self.target) <= self.tolerance

    def describe(self) -> str:
        return f"mean within {self.tolerance:g} of {self.target:g}"


@dataclass(frozen=True)
class Above(Check):
    bound: float

    def holds(self, values, others) -> bool:
        nums = _complete(values)
        return nums is not None and min(nums) > self.bound

    def describe(self) -> str:
        return f"every seed above {self.bound:g}"


@dataclass(frozen=True)
class Below(Check):
    bound: float

    def holds(self, values, others) -> bool:
        nums = _complete(values)
        return nums is not None and max(nums) < self.bound

    def describe(self) -> str:
        return f"every seed below {self.bound:g}"


@dataclass(frozen=True)
class Between(Check):
    low: float
    high: float

    def holds(self, values, others) -> bool:
        nums = _complete(values)
        return nums is not None and self.low <= min(nums) and max(nums) <= self.high

    def describe(self) -> str:
        return f"every seed in [{self.low:g}, {self.high:g}]"


@dataclass(frozen=True)
class Equals(Check):
    value: Any

    def holds(self, values, others) -> bool:
        return bool(values) and all(v == self.value for v in values)

    def describe(self) -> str:
        return f"every seed {self.value}"


@dataclass(frozen=True)
class Exceeds(Check):
    """The mean is greater than the mean of ``key`` in ``experiment``."""

    experiment: str
    key: str

    def _other(self, others) -> list[float] | None:
        rows = others.get(self.experiment)
        return None if not rows else _complete([r.get(self.key) for r in rows])

    def holds(self, values, others) -> bool:
        mine, theirs = _complete(values), self._other(others)
        return mine is not None and theirs is not None and np.mean(mine) > np.mean(theirs)

    def describe(self) -> str:
        return f"mean above {self.experiment}'s"


@dataclass(frozen=True)
class Undercuts(Exceeds):
    """The mean is smaller than the mean of ``key`` in ``experiment``."""

    def holds(self, values, others) -> bool:
        mine, theirs = _complete(values), self._other(others)
        return mine is not None and theirs is not None and np.mean(mine) < np.mean(theirs)

    def describe(self) -> str:
        return f"mean below {self.experiment}'s"


@dataclass(frozen=True)
class Claim:
    """One published statement: ``label``, the paper's value as printed (None: shoal reports
    the quantity without a published counterpart), the derived quantity ``key`` and its
    ``unit``, the ``check`` (None: reported only), and ``why``: the known reason shoal does
    not match, shown only when the check fails."""

    label: str
    paper: float | str | None
    key: str
    unit: str = ""
    check: Check | None = None
    why: str = ""


#: The reason of a claim that is not matched and has no known one.
NO_CAUSE = "no known cause"


def judge(
    claim: Claim, values: Sequence[Any], others: Mapping[str, Sequence[Mapping]] | None = None
) -> Verdict:
    """Judge ``claim`` on the values of every seed; ``others``: every experiment's derived
    quantities per seed (for the checks that compare experiments)."""
    if claim.check is None:
        return Verdict(None, "reported")
    if isinstance(claim.check, Exceeds) and not (others or {}).get(claim.check.experiment):
        return Verdict(None, f"not judged: needs the {claim.check.experiment} experiment")
    if claim.check.holds(values, others or {}):
        return Verdict(True, f"matched ({claim.check.describe()})")
    return Verdict(
        False, f"not matched ({claim.check.describe()}): {claim.why or NO_CAUSE}"
    )
