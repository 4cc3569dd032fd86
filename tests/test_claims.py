"""How a reproduction judges a published claim over the seeds (shoal.studies.claims)."""

from __future__ import annotations

import pytest

from shoal.studies.claims import (
    Above,
    Below,
    Between,
    Claim,
    Equals,
    Exceeds,
    Near,
    Undercuts,
    judge,
    summary,
)


@pytest.mark.parametrize(
    ("check", "values", "holds"),
    [
        (Near(5.0, 0.5), [4.8, 5.4], True),
        (Near(5.0, 0.5), [4.0, 5.0], True),  # mean 4.5: at the edge, inside
        (Near(5.0, 0.4), [4.0, 5.0], False),
        (Above(2.0), [2.1, 3.0], True),
        (Above(2.0), [2.1, 2.0], False),  # one seed at the bound fails "always above"
        (Below(8.0), [7.9, 1.0], True),
        (Below(8.0), [7.9, 8.1], False),
        (Between(1, 3), [1, 2, 3], True),
        (Between(1, 3), [0.99, 2], False),
        (Equals("no"), ["no", "no"], True),
        (Equals("no"), ["no", "yes"], False),
        (Above(0.0), [1.0, None], False),  # a seed without a value fails
        (Near(1.0, 1.0), [], False),
    ],
)
def test_checks_over_the_seeds(check, values, holds):
    assert check.holds(values, {}) is holds


def test_near_includes_its_tolerance():
    assert Near(5.0, 0.5).holds([4.5], {})


def test_comparisons_between_experiments():
    others = {"base": [{"d": 3.0}, {"d": 4.0}]}
    assert Exceeds("base", "d").holds([3.6, 3.6], others)
    assert not Exceeds("base", "d").holds([3.4, 3.5], others)
    assert Undercuts("base", "d").holds([3.0, 3.9], others)
    assert not Exceeds("missing", "d").holds([9.0], others)  # nothing to compare with


def test_verdict_gives_the_reason_only_when_not_matched():
    claim = Claim("min distance", 2.0, "d", "m", Above(2.0), why="softer separation")
    ok = judge(claim, [2.5, 3.0])
    bad = judge(claim, [1.5, 3.0])
    assert ok.matched is True and "softer" not in ok.text
    assert bad.matched is False and bad.text.endswith("softer separation")
    assert judge(Claim("x", None, "d"), [1.0]).matched is None
    unjudged = judge(Claim("x", 1, "d", check=Exceeds("base", "d")), [1.0], {})
    assert unjudged.matched is None and "base" in unjudged.text
    assert "no known cause" in judge(Claim("x", 1, "d", check=Above(5)), [1]).text


def test_summary_formats():
    assert summary([5, 5, 5]) == "5"
    assert summary([2.0, 4.0]) == "3.000 ± 1.000"
    assert summary(["no", "no"]) == "no"
    assert summary([None, None]) == "-"
    assert summary([1.5, None]) == "1.500 (1 of 2 seeds undefined)"
