"""The stale-alarm timeout (``controller.passive_timeout``).

A Passive agent whose newest stored alarm was accepted more than ``passive_timeout`` s ago by
its own clock flies as Normal (C + S + A, no Following) until a newer alarm comes or it
detects an interferer itself; its alarm records stay. Both engines decide it bit for bit alike.
"""

from __future__ import annotations

import numpy as np
import pytest

from shoal.boundary import Inbox, Message, Mode, Observations
from shoal.onboard.controller import ControllerConfig
from shoal.onboard.params import SwarmParams
from shoal.onboard.protocol import AlarmProtocol, stale_alarm
from shoal.sim.engines import BatchOnboard, PerAgentOnboard
from shoal.sim.scenario import load_scenario
from shoal.sim.simulate import run
from test_anticipation import SMALL, engines_agree_on, one_line_error
from test_rally import forest_engines_agree_on

TIMEOUT = 2.0
#: agents 0 and 1 flock 5 m apart, both flying +x at 1 m/s; agent 2 is far away, unseen
POSITIONS = np.array([[0.0, 0.0, 3.0], [5.0, 0.0, 3.0], [100.0, 0.0, 3.0]])
VELOCITIES = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


def observations(time: float, interferer: bool = False) -> Observations:
    """Agents 0 and 1 see each other (velocities given); with ``interferer`` agent 0 detects
    one 2 m behind it (Active)."""
    rel = np.array([POSITIONS[1] - POSITIONS[0], POSITIONS[0] - POSITIONS[1]])
    irel = np.array([[-2.0, 0.0, 0.0]]) if interferer else np.zeros((0, 3))
    owner = np.array([0] if interferer else [], dtype=np.intp)
    return Observations(
        time, 3, np.array([0, 1], dtype=np.intp), np.array([1, 0], dtype=np.intp), rel,
        owner, owner.copy(), irel, neighbor_vel=VELOCITIES[[1, 0]].copy(),
    )  # fmt: skip


def alarm(timestamp: float) -> Inbox:
    """Agent 2's alarm (origin 2) delivered to agents 0 and 1."""
    msg = Message(2, 2, timestamp, True)
    return Inbox.from_dict(3, {0: [msg], 1: [msg]})


def engines(timeout: float | None = TIMEOUT):
    cfg = ControllerConfig(passive_timeout=timeout)  # the paper model: no budget
    p = SwarmParams()
    return {"reference": PerAgentOnboard(3, p, cfg), "batch": BatchOnboard(3, p, cfg)}


def test_the_rule_compares_the_newest_alarm_against_the_timeout():
    assert not stale_alarm(True, 12.0, 10.0, 2.0)  # on the timeout: still Passive
    assert stale_alarm(True, 12.1, 10.0, 2.0)
    assert not stale_alarm(False, 100.0, 10.0, 2.0)  # Normal or Active: nothing to end
    proto = AlarmProtocol(0)
    assert proto.newest_alarm() == -np.inf
    proto.step(1.0, [], [Message(2, 2, 0.9, True)], 4.0, 8.0)
    proto.step(1.5, [], [Message(3, 3, 1.4, True), Message(3, 4, 1.4, False)], 4.0, 8.0)
    assert proto.newest_alarm() == 1.5  # the newest stored alarm; a clear counts for none
    proto.step(2.0, [], [Message(3, 3, 1.9, False)], 4.0, 8.0)  # origin 3 cleared
    assert proto.newest_alarm() == 1.0


@pytest.mark.parametrize("engine", ["reference", "batch"])
def test_a_passive_agent_flies_as_normal_once_its_newest_alarm_is_stale(engine):
    onboard, plain = engines()[engine], engines(None)[engine]
    # (time, inbox, interferer): the alarm at 0.1 s, then silence, a refresh at 3.0 s, silence,
    # and agent 0 detecting an interferer at 5.2 s
    steps = [(0.1, alarm(0.1), False), (1.0, None, False), (2.1, None, False),
             (2.2, None, False), (3.0, alarm(3.0), False), (5.0, None, False),
             (5.1, None, False), (5.2, None, True)]  # fmt: skip
    modes, following = [], []
    for time, inbox, seen in steps:
        box = inbox or Inbox.empty(3)
        obs = observations(time, seen)
        out = onboard.decide(POSITIONS, VELOCITIES, obs, box)
        ref = plain.decide(POSITIONS, VELOCITIES, obs, box)  # the same without the timeout
        modes.append(int(out.modes[0]))
        following.append(not np.array_equal(out.forces[0], ref.forces[0]))
    P, N, A = int(Mode.PASSIVE), int(Mode.NORMAL), int(Mode.ACTIVE)
    # 2.1 s: 2.0 s after the alarm (not more); 2.2 s: stale; a newer alarm: Passive again
    assert modes == [P, P, P, N, P, P, N, A]
    assert following == [False, False, False, True, False, False, True, False]
    # flying as Normal: the force of a Normal agent, the Following term gone
    normal = engines(None)[engine]
    out = normal.decide(POSITIONS, VELOCITIES, observations(5.1), Inbox.empty(3))
    stale = engines()[engine]
    stale.decide(POSITIONS, VELOCITIES, observations(0.1), alarm(0.1))
    late = stale.decide(POSITIONS, VELOCITIES, observations(5.1), Inbox.empty(3))
    assert late.modes[0] == N and out.modes[0] == N
    np.testing.assert_array_equal(late.forces, out.forces)
    np.testing.assert_array_equal(late.desired_positions, out.desired_positions)


def test_the_records_stay_and_both_engines_decide_alike():
    both = engines()
    decided = {}
    for name, onboard in both.items():
        outs = [onboard.decide(POSITIONS, VELOCITIES, observations(t), box)
                for t, box in ((0.1, alarm(0.1)), (2.5, Inbox.empty(3)), (2.6, Inbox.empty(3)))]
        decided[name] = outs
    for ref, bat in zip(decided["reference"], decided["batch"], strict=True):
        np.testing.assert_array_equal(bat.modes, ref.modes)
        np.testing.assert_array_equal(bat.forces, ref.forces)
        np.testing.assert_array_equal(bat.desired_positions, ref.desired_positions)
    assert list(decided["batch"][-1].modes) == [int(Mode.NORMAL)] * 3
    # the alarm is still stored: flying as Normal does not clear it
    assert both["reference"].controllers[0].protocol.alarmed_origins == [2]
    assert both["batch"].controller.protocol.tables.records(0)[2][1]
    assert both["reference"].controllers[0].mode == Mode.NORMAL
    assert both["batch"].controller.modes[0] == Mode.NORMAL


@pytest.mark.slow  # over 10 s on a loaded machine
def test_both_engines_run_the_timeout_bit_for_bit():
    engines_agree_on(["controller.passive_timeout=1.0"])


def test_both_engines_run_the_timeout_in_the_forest_bit_for_bit():
    """Under the forest's paper alarm rules, with the rally of Normal agents round the poles."""
    rally = ["controller.rally=1.0", "controller.rally_radius=2.0",
             "controller.rally_point=[0,0,3]"]  # fmt: skip
    forest_engines_agree_on(["controller.passive_timeout=5.0", *rally], rally)


@pytest.mark.parametrize("override", ["controller.passive_timeout=0",
                                      "controller.passive_timeout=-1",
                                      "controller.passive_timeout=abc"])  # fmt: skip
def test_bad_timeouts_are_one_line_naming_the_field(override):
    one_line_error(override, "passive_timeout")


def test_under_the_robust_rules_a_timeout_of_the_expiry_never_acts():
    """An alarm not refreshed for origin_expiry expires before it can be stale."""
    expiry = SwarmParams().protocol.origin_expiry
    plain = run(load_scenario("open-flock", SMALL))
    timed = run(load_scenario("open-flock", [*SMALL, f"controller.passive_timeout={expiry}"]))
    assert plain.metrics["t_e"] is not None and timed.metrics["t_e"] is not None
    np.testing.assert_array_equal(timed.final_positions, plain.final_positions)
    np.testing.assert_array_equal(timed.timeseries["n_passive"], plain.timeseries["n_passive"])
