"""The interferers' plug-in point: the strategy interface, the registry, the template."""

from __future__ import annotations

import typing
from typing import Literal

import numpy as np
import pytest
from pydantic import Field, TypeAdapter, ValidationError

import shoal.world.interferers.strategy_template as template
from shoal.world.interferers import (
    STRATEGIES,
    GoalCommand,
    InterfererConfig,
    Interferers,
    OwnState,
    Strategy,
    StrategyConfig,
    SwarmView,
    VelocityCommand,
    config_union,
)
from shoal.world.interferers.base import Vec3, acceleration_bound
from shoal.world.interferers.strategy_template import TemplateInterferer, TemplateStrategy

T, DT = 0.1, 0.01  # control period, physics step, s
SWARM_VMAX, SWARM_AMAX = 2.0, 2.0


# -- a strategy written here, as a newcomer would -----------------------------------------------


class AboveInterferer(StrategyConfig):
    strategy: Literal["above"] = Field(description="strategy tag [-]")
    start: Vec3 = Field(description="initial position (frame: see `frame`) [m]")
    frame: Literal["world", "swarm"] = Field("world", description="frame of `start` [-]")
    height: float = Field(gt=0, description="height above the swarm centroid [m]")
    speed: float = Field(gt=0, description="speed bound [m/s]")


class Above(Strategy):
    """Goes to ``height`` above the current swarm centroid and stops there."""

    config_type = AboveInterferer
    config: AboveInterferer

    def limits(self, swarm_max_speed, swarm_max_acceleration):
        return self.config.speed, swarm_max_acceleration

    def command(self, time, own_state, swarm_view):
        if len(swarm_view.positions) == 0:
            return VelocityCommand(np.zeros(3))
        return GoalCommand(
            swarm_view.positions.mean(axis=0) + np.array([0.0, 0.0, self.config.height])
        )


class Recorder(Strategy):
    """Records every call the container makes, to check the call protocol."""

    config_type = AboveInterferer

    def __init__(self, *args):
        super().__init__(*args)
        self.calls: list[tuple[str, float, OwnState | SwarmView]] = []

    def limits(self, swarm_max_speed, swarm_max_acceleration):
        return self.config.speed, swarm_max_acceleration

    def command(self, time, own_state, swarm_view):
        self.calls.append(("command", time, swarm_view))
        return VelocityCommand(np.array([1.0, 0.0, 0.0]))

    def before_step(self, time, own_state):
        self.calls.append(("before", time, own_state))
        return None

    def after_step(self, time, own_state):
        self.calls.append(("after", time, own_state))


MINE = (*STRATEGIES, Above)
ABOVE = dict(strategy="above", start=(0.0, 0.0, 0.0), height=5.0, speed=1.5)


def fly(it, t0, t1, swarm, velocities=None):
    """Control steps from ``t0`` to ``t1`` s, each followed by its physics steps."""
    for k in range(round(t0 / T), round(t1 / T)):
        it.command(k * T, swarm, velocities)
        it.advance(DT, round(T / DT))


def test_a_strategy_passed_in_is_validated_and_flown():
    swarm = np.array([[10.0, 0.0, 2.0], [12.0, 2.0, 2.0]])
    it = Interferers([ABOVE], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=MINE)
    assert isinstance(it.configs[0], AboveInterferer)
    assert isinstance(it.strategies[0], Above)
    fly(it, 0.0, 20.0, swarm)
    np.testing.assert_allclose(it.state.position[0], [11.0, 1.0, 7.0], atol=1e-6)
    assert it.max_speed[0] == 1.5


def test_its_config_is_validated_through_the_union_with_good_messages():
    adapter = TypeAdapter(config_union(MINE))
    assert isinstance(adapter.validate_python(ABOVE), AboveInterferer)
    with pytest.raises(ValidationError) as err:
        adapter.validate_python(dict(ABOVE, height=-1.0))
    assert "height" in str(err.value) and "-1.0" in str(err.value)
    with pytest.raises(ValidationError) as err:
        adapter.validate_python(dict(strategy="ambush", start=(0, 0, 0)))
    for tag in ("ambush", "waypoints", "pursue_nearest", "above"):
        assert tag in str(err.value)
    with pytest.raises(ValidationError, match="heigth"):
        adapter.validate_python(dict(ABOVE, heigth=2.0))


def test_an_unregistered_strategy_is_rejected_by_default():
    with pytest.raises(ValidationError, match="above"):
        Interferers([ABOVE], SWARM_VMAX, SWARM_AMAX, np.zeros(3))
    config = AboveInterferer(**ABOVE)
    with pytest.raises(TypeError, match="AboveInterferer"):
        Interferers([config], SWARM_VMAX, SWARM_AMAX, np.zeros(3))
    it = Interferers([config], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=MINE)
    assert it.configs[0] is config


def test_bounds_above_the_swarms_are_capped_and_written_back():
    it = Interferers([dict(ABOVE, speed=9.0)], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=MINE)
    assert it.max_speed[0] == SWARM_VMAX
    assert it.strategies[0].max_speed == SWARM_VMAX
    assert acceleration_bound(None, 2.0) == 2.0
    assert acceleration_bound(0.5, 2.0) == 0.5
    assert acceleration_bound(5.0, 2.0) == 2.0


def test_call_protocol_times_and_copies():
    it = Interferers(
        [dict(ABOVE, speed=1.0)], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=(Recorder,)
    )
    rec = it.strategies[0]
    swarm = np.array([[1.0, 2.0, 3.0]])
    it.command(0.5, swarm, np.array([[0.1, 0.2, 0.3]]))
    it.advance(DT, 3)
    kinds = [c[0] for c in rec.calls]
    assert kinds == ["command"] + ["before", "after"] * 3  # the hooks run even in advance()
    view = rec.calls[0][2]
    np.testing.assert_array_equal(view.positions, swarm)
    np.testing.assert_array_equal(view.velocities, [[0.1, 0.2, 0.3]])
    times = [c[1] for c in rec.calls[1:]]
    assert times[0] == 0.5 and times[1] == 0.5 + DT  # after_step: time already advanced
    assert times[2] == times[1]  # the next step starts where the last one ended
    np.testing.assert_array_equal(rec.calls[-1][2].position, it.state.position[0])
    rec.calls[-1][2].position[:] = 99.0  # a copy: the container's state is untouched
    assert np.all(it.state.position[0] < 99.0)


def test_swarm_velocities_default_to_zeros_and_must_match():
    it = Interferers([ABOVE], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=(Recorder,))
    it.command(0.0, np.ones((4, 3)))
    np.testing.assert_array_equal(it.strategies[0].calls[0][2].velocities, np.zeros((4, 3)))
    with pytest.raises(ValueError, match="swarm_velocities"):
        it.command(0.0, np.ones((4, 3)), np.ones((3, 3)))


def test_a_command_of_the_wrong_type_is_reported():
    class Broken(Above):
        def command(self, time, own_state, swarm_view):
            return np.zeros(3)

    it = Interferers([ABOVE], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=(Broken,))
    with pytest.raises(TypeError, match=r"^interferer 0: Broken\.command"):
        it.command(0.0, np.zeros((1, 3)))


def test_a_bad_command_in_a_pool_of_replicas_names_the_replica_and_interferer():
    class Broken(Above):
        def command(self, time, own_state, swarm_view):
            if self.config.height == 9.0:
                return VelocityCommand(np.array([np.nan, 0.0, 0.0]))
            return super().command(time, own_state, swarm_view)

    bad = {**ABOVE, "height": 9.0}
    containers = [
        Interferers(configs, SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=(Broken,))
        for configs in ([ABOVE, ABOVE], [ABOVE, bad])
    ]
    pool = Interferers.pooled(containers)
    swarm = np.zeros((2, 3))
    lo, hi = np.array([0, 0, 1, 1]), np.array([1, 1, 2, 2])
    with pytest.raises(ValueError, match=r"^replica 1's interferer 1: Broken\.command returned"):
        pool.command_views(0.0, swarm, swarm, lo, hi)


def test_advance_equals_step_by_step_with_and_without_hooks():
    configs = [
        dict(strategy="pursue_nearest", start=(-5.0, 1.0, 2.0)),
        dict(strategy="pursue_centroid", start=(4.0, -3.0, 2.0), start_time=0.4),
    ]
    swarm = lambda t: np.array([[1.5 * t, 0.0, 2.0], [1.5 * t + 3.0, 1.0, 2.0]])  # noqa: E731
    for extra in (
        [],
        [dict(strategy="waypoints", start=(0, 0, 0), waypoints=[(3, 0, 0)], speed=1)],
    ):
        a = Interferers(configs + extra, SWARM_VMAX, SWARM_AMAX, np.zeros(3))
        b = Interferers(configs + extra, SWARM_VMAX, SWARM_AMAX, np.zeros(3))
        for k in range(20):
            a.command(k * T, swarm(k * T))
            b.command(k * T, swarm(k * T))
            a.advance(DT, 10)
            for _ in range(10):
                b.step(DT)
        np.testing.assert_array_equal(a.state.position, b.state.position)
        np.testing.assert_array_equal(a.state.velocity, b.state.velocity)
        assert a.time == b.time


# -- the registry -------------------------------------------------------------------------------


def test_every_registered_strategy_follows_the_conventions():
    tags = []
    for s in STRATEGIES:
        cfg = s.config_type
        assert issubclass(s, Strategy) and issubclass(cfg, StrategyConfig)
        assert cfg.model_config["extra"] == "forbid" and cfg.model_config["frozen"]
        assert next(iter(cfg.model_fields)) == "strategy"
        assert {"start", "frame"} <= set(cfg.model_fields)
        for name, field in cfg.model_fields.items():
            assert field.description and field.description.rstrip().endswith("]"), name
        tags += typing.get_args(cfg.model_fields["strategy"].annotation)
        assert s.__doc__
    assert len(tags) == len(set(tags))  # one class per tag
    msg = str(_error(dict(strategy="nope", start=(0, 0, 0))))
    assert all(tag in msg for tag in tags)


def _error(data):
    with pytest.raises(ValidationError) as err:
        TypeAdapter(InterfererConfig).validate_python(data)
    return err.value


def test_scenarios_validate_against_the_registry():
    from shoal.onboard.params import ParamsError
    from shoal.sim.scenario import Scenario

    with pytest.raises(ParamsError) as err:
        Scenario.from_dict(
            {
                "name": "x",
                "duration": 1.0,
                "swarm": {"positions": [[0.0, 0.0, 2.0], [3.0, 0.0, 2.0]]},
                "interferers": [{"strategy": "nope", "start": [0.0, 0.0, 0.0]}],
            }
        )
    for s in STRATEGIES:
        for tag in typing.get_args(s.config_type.model_fields["strategy"].annotation):
            assert tag in str(err.value)


# -- the template -------------------------------------------------------------------------------


def test_the_template_documents_the_steps_and_every_unit():
    doc = template.__doc__
    assert doc is not None
    for words in ("Copy this file", "STRATEGIES", "tests/test_<name>.py"):
        assert words in doc
    for io in (
        "time",
        "own_state.position",
        "own_state.velocity",
        "swarm_view.positions",
        "swarm_view.velocities",
        "VelocityCommand",
        "GoalCommand",
        "before_step",
        "after_step",
        "swarm_max_speed",
        "swarm_max_acceleration",
    ):
        assert io in doc, io
    for unit in ("m/s^2", "m/s", " m", " s"):
        assert unit in doc


def test_the_template_is_not_registered_but_flies_when_passed():
    assert TemplateStrategy not in STRATEGIES
    assert "template" in str(_error(dict(strategy="template", start=(0, 0, 0), velocity=(1, 0, 0))))
    cfg = dict(strategy="template", start=(0.0, 0.0, 2.0), velocity=(1.0, 0.5, 0.0), start_time=1.0)
    it = Interferers(
        [cfg], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=(*STRATEGIES, TemplateStrategy)
    )
    assert isinstance(it.configs[0], TemplateInterferer)
    fly(it, 0.0, 1.0, np.zeros((2, 3)))
    np.testing.assert_array_equal(it.state.position[0], [0.0, 0.0, 2.0])  # held
    fly(it, 1.0, 4.0, np.zeros((2, 3)))
    np.testing.assert_allclose(it.state.velocity[0], [1.0, 0.5, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    "steer",
    [
        VelocityCommand(np.array([np.nan, 0.0, 0.0])),
        VelocityCommand(np.array([1.0, 0.0])),
        GoalCommand(np.array([0.0, np.inf, 0.0])),
        GoalCommand(np.array(["a", "b", "c"])),
    ],
)
def test_a_command_that_is_not_three_finite_numbers_is_reported(steer):
    class Broken(Above):
        def command(self, time, own_state, swarm_view):
            return steer

    it = Interferers([ABOVE], SWARM_VMAX, SWARM_AMAX, np.zeros(3), strategies=(Broken,))
    with pytest.raises(ValueError, match=r"Broken\.command returned .*must be 3 finite numbers"):
        it.command(0.0, np.zeros((1, 3)))
    assert np.isfinite(it.state.position).all()
