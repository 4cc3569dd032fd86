"""The decide phase's plug-in points: a user's controller run per agent, and plug-in metrics."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

import shoal.sim.metrics
from shoal.boundary import Mode
from shoal.onboard.controller import ControllerOutput
from shoal.onboard.controller_template import TemplateController
from shoal.onboard.params import ParamsError
from shoal.sim.metrics.metric_template import TemplateMetric
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import Simulation, run


def test_a_user_controller_flies_every_agent():
    sc = load_scenario("evasion", ["duration=8"])
    result = run(sc, controller=TemplateController)
    sim = Simulation(sc, controller=TemplateController)
    assert sim.engine == "custom"
    assert all(isinstance(c, TemplateController) for c in sim.onboard.controllers)
    # separation only: no alarm, no message, agents pushed apart and braked towards rest
    assert result.metrics["messages_sent"] == 0
    assert result.metrics["t_e"] is None and np.all(result.final_modes == Mode.NORMAL)
    assert result.metrics["min_agent_distance"] > 2.0
    assert result.metrics["controller"] == "TemplateController"
    assert result.timeseries["n_normal"].min() == sim.n


def test_the_user_controller_sees_only_its_own_inputs():
    seen = []

    class Spy(TemplateController):
        def step(self, odometry, perception, inbox):
            seen.append((self.agent_id, odometry.position.shape, perception.neighbor_ids.copy()))
            assert self.agent_id not in perception.neighbor_ids
            return super().step(odometry, perception, inbox)

    run(load_scenario("evasion", ["duration=0.3"]), controller=Spy)
    assert {a for a, _, _ in seen} == {0, 1, 2} and len(seen) == 9
    assert all(shape == (3,) for _, shape, _ in seen)


def test_a_controller_returning_nonsense_is_named():
    class Broken(TemplateController):
        def step(self, odometry, perception, inbox):
            out = super().step(odometry, perception, inbox)
            bad = np.array([np.nan, 0.0, 0.0]) if self.agent_id == 1 else out.desired_position
            return ControllerOutput(bad, out.mode, (), out.force, out.terms)

    with pytest.raises(ParamsError, match="controller of agent 1 returned desired_position"):
        run(load_scenario("evasion", ["duration=1"]), controller=Broken)


@pytest.mark.parametrize(
    ("field", "value", "said"),
    [
        (None, 5, "5: expected an output with desired_position, mode and messages"),
        ("desired_position", "abc", "desired_position 'abc': expected 3 finite numbers"),
        ("messages", None, "messages None: expected a sequence of Message"),
        ("messages", [5], "messages [5]: expected a sequence of Message"),
        ("events", [1, 2], "events [1, 2]: expected a sequence of ProtocolEvent"),
        ("force", [1.0, 2.0], "force [1.0, 2.0]: expected 3 numbers"),
        ("mode", None, "mode None: expected a Mode"),
    ],
)
def test_a_controller_output_of_the_wrong_kind_is_named(field, value, said):
    class Broken(TemplateController):
        def step(self, odometry, perception, inbox):
            out = super().step(odometry, perception, inbox)
            if self.agent_id != 2:
                return out
            if field is None:
                return value
            fields = {"desired_position": out.desired_position, "mode": out.mode,
                      "messages": out.messages, "force": out.force}  # fmt: skip
            return SimpleNamespace(**{**fields, field: value})

    with pytest.raises(ParamsError) as err:
        run(load_scenario("evasion", ["duration=0.5"]), controller=Broken)
    assert str(err.value).startswith(f"the controller of agent 2 returned {said}")


def test_the_timeseries_parts_hold_every_step_once_with_the_plug_in_series(tmp_path):
    from shoal.sim.recording import read_table

    sc = load_scenario(
        "evasion", ["duration=5", "record.metrics=[message_load]", "record.chunk_steps=7"]
    )
    result = run(sc, out_dir=tmp_path)
    parts = sorted((tmp_path / "timeseries.parquet").glob("part-*.parquet"))
    assert len(parts) == 8  # 50 steps in parts of 7
    table = read_table(tmp_path, "timeseries")
    assert table.column("step").to_pylist() == list(range(50))
    for name, values in result.timeseries.items():
        np.testing.assert_array_equal(table.column(name).to_numpy(), values, err_msg=name)


def test_plug_in_metric_message_load(tmp_path):
    sc = load_scenario(
        "evasion", ["duration=20", "record.metrics=[message_load]", "protocol.rules=robust"]
    )
    result = run(sc, out_dir=tmp_path)
    ts = result.timeseries
    assert ts["messages_sent"].dtype == np.int64 and len(ts["messages_sent"]) == 200
    assert ts["messages_sent"].sum() == result.metrics["messages_sent"]
    assert ts["messages_delivered"].sum() == result.metrics["messages_delivered"]
    per_agent_s = ts["messages_sent"].sum() / (3 * 20.0)
    assert result.metrics["messages_per_agent_s"] == pytest.approx(per_agent_s)
    # the heartbeat alone is one message per agent and second; alarms add to it
    assert per_agent_s >= 1.0
    peak = int(np.argmax(ts["messages_sent"]))
    assert result.metrics["peak_messages_step"] == peak
    doc = json.loads((tmp_path / "metrics.json").read_text())
    assert doc["metrics"]["peak_messages_sent"] == ts["messages_sent"][peak]
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "timeseries.parquet")
    assert table.column_names[-2:] == ["messages_sent", "messages_delivered"]


def test_plug_in_metrics_are_off_by_default_and_names_are_checked():
    result = run(load_scenario("evasion", ["duration=1"]))
    assert "messages_sent" not in result.timeseries
    with pytest.raises(ParamsError, match=r"unknown metric.*'nope'.*message_load"):
        load_scenario("evasion", ["record.metrics=[nope]"])


def test_a_metric_registered_from_the_template(monkeypatch):
    monkeypatch.setitem(shoal.sim.metrics.METRICS, TemplateMetric.name, TemplateMetric)
    result = run(load_scenario("evasion", ["duration=10", "record.metrics=[template]"]))
    speed = result.timeseries["mean_speed"]
    assert len(speed) == 100 and speed[0] == 0.0  # the swarm starts at rest
    assert result.metrics["max_mean_speed"] == pytest.approx(speed.max())
    assert result.metrics["max_mean_speed"] > 0.1
