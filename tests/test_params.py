"""SwarmParams: calibrated defaults, nested access, validation messages, YAML loading."""

from __future__ import annotations

import pytest

import shoal
from shoal.onboard.params import (
    CohesionParams,
    ParamsError,
    PassiveParams,
    SeparationParams,
    SwarmParams,
)

# The defaults: the paper's starting parameter values (docs/parameters.md), with cohesion
# and separation as recalibrated in docs/calibration.md: (attribute path, value).
DEFAULTS_TABLE = [
    ("safety_distance", 1.0),  # l
    ("min_gap", 0.2),  # l_min
    ("neighbor_radius", 8.0),  # r_B
    ("cohesion.d_min", 2.5),
    ("cohesion.d_c", 3.5),
    ("cohesion.k1", 0.2),
    ("cohesion.k2", 0.4),
    ("cohesion.k3", 1.0),
    ("separation.d_max", 2.5),
    ("separation.d_s", 1.5),
    ("separation.k1", 15.0),
    ("separation.k2", 110.227),
    ("alignment.k", 0.1),
    ("escape.d_e1", 8.0),
    ("escape.d_e2", 10.0),
    ("escape.k", 16.0),
    ("following.k", 0.9),
    ("following.k_v", 1.0),
    ("following.d", 1.0),
    ("k_pa", 1.0),  # paper: k_pa = 1 m s^-2
    ("protocol.heartbeat_period", 1.0),  # problem statement: >= 1 message per second
]


def get(obj, path):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize(("path", "value"), DEFAULTS_TABLE)
def test_defaults_equal_calibrated_table(path, value):
    assert get(SwarmParams(), path) == pytest.approx(value, rel=0, abs=1e-3)


def test_default_smooth_join_relations_of_notes():
    p = SwarmParams()
    c, s = p.cohesion, p.separation
    assert c.k2 == pytest.approx(2 * c.k1 * (c.d_c - c.d_min) / c.k3)
    assert s.k2 == pytest.approx(4 * s.k1 * (s.d_max - s.d_s) * s.d_s**1.5)


def test_deltas():
    p = SwarmParams()
    c, s = p.cohesion, p.separation
    assert c.delta == pytest.approx(c.k1 * (c.d_c - c.d_min) ** 2)
    assert s.delta == pytest.approx(
        s.k1 * (s.d_s - s.d_max) ** 2 - s.k2 * (s.d_s**-0.5 - s.d_max**-0.5)
    )


def test_nested_access_and_overrides():
    p = SwarmParams.from_dict(
        {"cohesion": {"d_min": 1.5}, "escape": {"d_e1": 5.0}, "safety_distance": 0.5}
    )
    assert p.cohesion.d_min == 1.5
    assert p.cohesion.d_c == SwarmParams().cohesion.d_c  # untouched fields keep defaults
    assert p.escape.d_e1 == 5.0
    assert p.escape.d_e2 == 10.0
    assert p.safety_distance == 0.5
    assert isinstance(p.cohesion, CohesionParams)


def test_params_are_frozen():
    p = SwarmParams()
    with pytest.raises(Exception, match="frozen"):
        p.cohesion.d_min = 5.0  # type: ignore[misc]


def test_params_error_is_exported_and_a_value_error():
    assert shoal.ParamsError is ParamsError
    assert issubclass(ParamsError, ValueError)


def bad(data):
    with pytest.raises(ParamsError) as info:
        SwarmParams.from_dict(data)
    return str(info.value)


@pytest.mark.parametrize(
    ("data", "field", "value", "allowed"),
    [
        ({"cohesion": {"k1": -0.5}}, "cohesion.k1", "-0.5", "greater than or equal to 0"),
        ({"separation": {"k2": -1.0}}, "separation.k2", "-1.0", "greater than or equal to 0"),
        ({"alignment": {"k": -0.1}}, "alignment.k", "-0.1", "greater than or equal to 0"),
        ({"escape": {"k": -11}}, "escape.k", "-11", "greater than or equal to 0"),
        ({"following": {"k": -1}}, "following.k", "-1", "greater than or equal to 0"),
        ({"safety_distance": -1.0}, "safety_distance", "-1.0", "greater than or equal to 0"),
        ({"cohesion": {"d_min": -2.0}}, "cohesion.d_min", "-2.0", "greater than or equal to 0"),
        ({"separation": {"d_max": -2.0}}, "separation.d_max", "-2.0", "greater than 0"),
        ({"escape": {"d_e2": -3.0}}, "escape.d_e2", "-3.0", "greater than 0"),
        ({"neighbor_radius": 0.0}, "neighbor_radius", "0.0", "greater than 0"),
        ({"min_gap": 0.0}, "min_gap", "0.0", "greater than 0"),
        ({"min_gap": -0.2}, "min_gap", "-0.2", "greater than 0"),
        ({"k_pa": 0}, "k_pa", "0", "greater than 0"),
        ({"following": {"d": 0.5}}, "following.d", "0.5", "greater than or equal to 1"),
        ({"protocol": {"heartbeat_period": 0}}, "protocol.heartbeat_period", "0", "greater"),
    ],
)
def test_range_errors_name_field_value_and_range(data, field, value, allowed):
    msg = bad(data)
    assert f"{field} = {value}" in msg
    assert allowed in msg


def test_d_s_not_below_d_max_rejected():
    for d_s in (2.5, 3.0):
        msg = bad({"separation": {"d_s": d_s}})
        assert "separation" in msg
        assert f"d_s = {d_s}" in msg
        assert "must be smaller than d_max = 2.5" in msg


def test_d_c_not_above_d_min_rejected():
    for d_c in (2.5, 1.0):
        msg = bad({"cohesion": {"d_c": d_c}})
        assert "cohesion" in msg
        assert f"d_c = {d_c}" in msg
        assert "must be greater than d_min = 2.5" in msg


def test_d_e1_not_below_d_e2_rejected():
    for d_e1 in (10.0, 12.0):
        msg = bad({"escape": {"d_e1": d_e1}})
        assert "escape" in msg
        assert f"d_e1 = {d_e1}" in msg
        assert "must be smaller than d_e2 = 10.0" in msg


def test_origin_expiry_not_above_heartbeat_rejected():
    for expiry in (1.0, 0.5):
        msg = bad({"protocol": {"origin_expiry": expiry}})
        assert "protocol" in msg
        assert f"origin_expiry = {expiry}" in msg
        assert "must be greater than heartbeat_period = 1.0" in msg
    # a consistent pair is accepted
    p = SwarmParams.from_dict({"protocol": {"origin_expiry": 0.5, "heartbeat_period": 0.2}})
    assert p.protocol.origin_expiry == 0.5


def test_unknown_fields_rejected_with_their_name():
    msg = bad({"cohesion": {"dmin": 1.0}})
    assert "cohesion.dmin" in msg
    assert "unknown field" in msg
    msg = bad({"sepration": {}})
    assert "sepration" in msg
    assert "unknown field" in msg


def test_several_errors_reported_together():
    msg = bad({"min_gap": 0.0, "alignment": {"k": -1.0}, "foo": 1})
    assert "3 invalid field(s)" in msg
    assert "min_gap = 0.0" in msg
    assert "alignment.k = -1.0" in msg
    assert "foo: unknown field" in msg


def test_wrong_type_rejected():
    msg = bad({"escape": {"d_e1": "near"}})
    assert "escape.d_e1 = 'near'" in msg


def test_source_named_in_message():
    with pytest.raises(ParamsError, match=r"^my-config: "):
        SwarmParams.from_dict({"min_gap": 0}, source="my-config")


def test_python_constructor_also_validates():
    with pytest.raises(ValueError, match=r"d_s = 3\.0 must be smaller than d_max"):
        SeparationParams(d_s=3.0)


def test_from_yaml_good(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text(
        "safety_distance: 0.8\n"
        "cohesion:\n  k1: 0.2\n"
        "passive:\n  separation:\n    d_max: 3.0\n    d_s: 1.5\n"
        "protocol:\n  origin_expiry: 5.0\n"
    )
    p = SwarmParams.from_yaml(path)
    assert p.safety_distance == 0.8
    assert p.cohesion.k1 == 0.2
    assert p.passive_separation.d_max == 3.0
    assert p.passive_separation.d_s == 1.5
    assert p.protocol.origin_expiry == 5.0
    assert SwarmParams.from_yaml(str(path)) == p


def test_from_yaml_empty_file_gives_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert SwarmParams.from_yaml(path) == SwarmParams()


def test_from_yaml_bad_value_names_file_and_field(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("escape:\n  d_e1: 11.0\n")
    with pytest.raises(ParamsError) as info:
        SwarmParams.from_yaml(path)
    msg = str(info.value)
    assert str(path) in msg
    assert "d_e1 = 11.0" in msg
    assert "d_e2 = 10.0" in msg


def test_from_yaml_unknown_field(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("separation:\n  kone: 3\n")
    with pytest.raises(ParamsError, match=r"separation\.kone: unknown field"):
        SwarmParams.from_yaml(path)


def test_from_yaml_not_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ParamsError, match="expected a mapping of parameters, got list"):
        SwarmParams.from_yaml(path)


def test_from_yaml_syntax_error_and_missing_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("cohesion: [1, 2\n")
    with pytest.raises(ParamsError, match="cannot read parameters"):
        SwarmParams.from_yaml(path)
    missing = tmp_path / "nope.yaml"
    with pytest.raises(ParamsError, match=r"nope\.yaml: cannot read parameters"):
        SwarmParams.from_yaml(missing)


def test_passive_default_scales_the_normal_gains():
    p = SwarmParams()
    assert p.passive.cohesion is None and p.passive.gain == 2.0
    c, s = p.passive_cohesion, p.passive_separation
    assert (c.k1, c.k2) == (2 * p.cohesion.k1, 2 * p.cohesion.k2)
    assert (s.k1, s.k2) == (2 * p.separation.k1, 2 * p.separation.k2)
    assert (c.d_min, c.d_c, s.d_max, s.d_s) == (
        p.cohesion.d_min,
        p.cohesion.d_c,
        p.separation.d_max,
        p.separation.d_s,
    )
    # scaling both gains keeps the smooth joins of the Normal set
    assert c.k2 == pytest.approx(2 * c.k1 * (c.d_c - c.d_min) / c.k3)
    assert s.k2 == pytest.approx(4 * s.k1 * (s.d_max - s.d_s) * s.d_s**1.5)
    same = SwarmParams.from_dict({"passive": {"gain": 1.0}})
    assert same.passive_cohesion == same.cohesion
    assert same.passive_separation == same.separation


def test_passive_overrides_used_when_set():
    coh = CohesionParams(d_min=1.0, d_c=2.0, k1=0.3)
    p = SwarmParams(passive=PassiveParams(cohesion=coh))
    assert p.passive_cohesion == coh
    assert p.passive_cohesion != p.cohesion
    assert p.passive_separation.k1 == 2 * p.separation.k1  # only cohesion was given
    p2 = SwarmParams.from_dict({"passive": {"separation": {"k1": 30.0}}})
    assert p2.passive_separation.k1 == 30.0
    assert p2.separation.k1 == 15.0
    assert p2.passive_cohesion.k1 == 2 * p2.cohesion.k1


def test_passive_overrides_validated():
    msg = bad({"passive": {"cohesion": {"d_c": 1.0}}})
    assert "passive.cohesion" in msg
    assert "d_c = 1.0 must be greater than d_min" in msg


def test_partial_passive_override_inherits_the_normal_set():
    p = SwarmParams.from_dict(
        {"cohesion": {"d_min": 2.0, "d_c": 3.0}, "passive": {"cohesion": {"k1": 0.5}}}
    )
    assert p.passive_cohesion.k1 == 0.5
    assert p.passive_cohesion.d_min == 2.0 and p.passive_cohesion.d_c == 3.0
    assert p.cohesion.k1 == SwarmParams().cohesion.k1


def test_docs_parameters_lists_every_field():
    import re
    from pathlib import Path

    from pydantic import BaseModel

    from shoal.onboard.controller import ControllerConfig

    doc = (Path(__file__).parents[1] / "docs" / "parameters.md").read_text()

    def paths(model, prefix=""):
        for name in type(model).model_fields:
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                yield from paths(value, f"{prefix}{name}.")
            else:
                yield f"{prefix}{name}"

    missing = [p for p in paths(SwarmParams()) if f"`{p}`" not in doc]
    assert not missing, f"docs/parameters.md lacks {missing}"
    # and its tables name no field the models lack: the fields of SwarmParams, then the
    # controller options (ControllerConfig)
    fields, options = doc.split("## Controller options", 1)
    options = options.split("| field | default |", 1)[1].split("\n## ", 1)[0]

    def rows(table):
        return re.findall(r"^\| `([\w.]+)` \|", table, re.M)

    assert set(rows(fields)) == set(paths(SwarmParams()))
    assert len(rows(options)) > 30
    def known(row):  # a field of ControllerConfig, or of one of its sections (`estimator.gate`)
        model = ControllerConfig()
        for part in row.split("."):
            if not isinstance(model, BaseModel) or part not in type(model).model_fields:
                return False
            model = getattr(model, part)
        return True

    assert [row for row in rows(options) if not known(row)] == []
    assert "estimator.gate" in rows(options)
