"""Property tests of the scenario schema: valid documents load and round-trip; broken ones
(random values at random places, random text) give ParamsError and never another exception."""

from __future__ import annotations

import copy
import math
from typing import Any

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shoal.inputs import load_yaml
from shoal.onboard.params import ParamsError
from shoal.sim.scenario import Scenario

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def swarms(draw, dims: int) -> dict[str, Any]:
    body = draw(st.floats(0.05, 0.5))
    if draw(st.booleans()):
        # distinct cells of a 3 m grid, jittered by less than 1 m: never closer than 1 m
        cells = draw(
            st.lists(st.tuples(st.integers(-5, 5), st.integers(-5, 5)), min_size=1, max_size=8,
                     unique=True)
        )  # fmt: skip
        jitter = st.floats(-0.5, 0.5)
        positions = [[3.0 * i + draw(jitter), 3.0 * j + draw(jitter), 3.0] for i, j in cells]
        swarm: dict[str, Any] = {"positions": positions}
        if draw(st.booleans()):
            speed = st.floats(-2, 2)
            swarm["velocities"] = [[draw(speed), draw(speed), 0.0] for _ in positions]
    else:
        kind = draw(st.sampled_from(["disc", "lattice"] + (["ball"] if dims == 3 else [])))
        swarm = {
            "n": draw(st.integers(1, 30)),
            "generator": {"kind": kind, "min_spacing": draw(st.floats(1.2, 4.0)),
                          "spacing": draw(st.floats(1.2, 4.0)), "center": [0.0, 0.0, 5.0]},
        }  # fmt: skip
    swarm["body_radius"] = body
    model = draw(st.sampled_from(["tracker", "ideal"]))
    swarm["vehicle"] = {"model": model, "max_speed": draw(st.floats(0.5, 20.0)),
                        "max_acceleration": draw(st.floats(0.5, 20.0))}  # fmt: skip
    return swarm


@st.composite
def scenarios(draw) -> dict[str, Any]:
    """A valid scenario document (a mapping, as read from YAML)."""
    dims = draw(st.sampled_from([2, 3]))
    d_e1 = draw(st.floats(1.0, 20.0))
    d_min = draw(st.floats(0.0, 5.0))
    doc: dict[str, Any] = {
        "name": draw(st.text(st.characters(codec="utf-8", categories=["L", "N", "P"],
                                           include_characters=" "), min_size=1, max_size=40)),
        "seed": draw(st.integers(0, 2**63 - 1)),
        "duration": draw(st.floats(0.2, 120.0)),
        "dimensions": dims,
        "swarm": draw(swarms(dims)),
        "params": {
            "escape": {"d_e1": d_e1, "d_e2": d_e1 + draw(st.floats(0.1, 10.0)),
                       "k": draw(st.floats(0.0, 100.0))},
            "cohesion": {"d_min": d_min, "d_c": d_min + draw(st.floats(0.1, 5.0))},
            "neighbor_radius": draw(st.floats(1.0, 20.0)),
        },
        "radio": {"latency": draw(st.floats(0.0, 2.0)),
                  "drop_probability": draw(st.floats(0.0, 0.9))},
        "sensing": {"neighbors": {"dropout": draw(st.floats(0.0, 0.5))},
                    "interferers": {"range": draw(st.floats(1.0, 30.0))}},
    }  # fmt: skip
    if draw(st.booleans()):
        start = [draw(st.floats(60.0, 200.0)), draw(st.floats(-50.0, 50.0)), 5.0]
        doc["interferers"] = [
            draw(st.sampled_from([
                {"strategy": "pursue_nearest", "start": start},
                {"strategy": "intercept", "start": start, "speed_ratio": 0.5},
                {"strategy": "waypoints", "start": start, "waypoints": [[0.0, 0.0, 5.0]],
                 "speed": 1.0},
            ]))
        ]  # fmt: skip
    return doc


@SETTINGS
@given(scenarios())
def test_valid_documents_load_and_round_trip(doc):
    text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
    sc = Scenario.from_dict(load_yaml(text, "doc"))
    again = Scenario.from_dict(load_yaml(sc.to_yaml(), "dump"))
    assert again == sc
    assert sc.memory_estimate() > 0


def _leaves(value: Any, path: tuple = ()) -> list[tuple]:
    if isinstance(value, dict) and value:
        return [p for k, v in value.items() for p in _leaves(v, (*path, k))]
    if isinstance(value, list) and value:
        return [p for k, v in enumerate(value) for p in _leaves(v, (*path, k))]
    return [path]


def _put(doc: Any, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        doc = doc[k]
    doc[path[-1]] = value


junk = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.booleans(),
    st.none(),
    st.integers(-(10**30), 10**30),
    st.floats(),
    st.text(max_size=30),
    st.lists(st.integers(), max_size=4),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)


@SETTINGS
@given(scenarios(), st.data())
def test_broken_documents_give_params_error(doc, data):
    broken = copy.deepcopy(doc)
    leaves = _leaves(broken)
    for _ in range(data.draw(st.integers(1, 3))):
        _put(broken, data.draw(st.sampled_from(leaves)), data.draw(junk))
    try:
        Scenario.from_dict(broken)
    except ParamsError as err:
        assert "\n" not in str(err) and len(str(err)) < 2500
    else:
        assert _all_finite(broken)  # an accepted document holds no NaN and no inf


def _all_finite(doc: Any) -> bool:
    if isinstance(doc, float):
        return math.isfinite(doc)
    if isinstance(doc, dict):
        return all(_all_finite(v) for v in doc.values())
    if isinstance(doc, list):
        return all(_all_finite(v) for v in doc)
    return True


@SETTINGS
@given(st.one_of(st.text(max_size=300), st.binary(max_size=300).map(lambda b: b.decode("latin-1"))))
def test_random_text_gives_params_error_or_a_scenario(text):
    try:
        data = load_yaml(text, "text")
        if isinstance(data, dict):
            Scenario.from_dict(data)
    except ParamsError as err:
        assert "\n" not in str(err)
