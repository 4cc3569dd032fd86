"""Protocol cases a mutation campaign showed no other test pinned, on both engines: how long
an expired alarm's tombstone keeps late copies out, a detection in the same step as a
forwarded message, and a second activation within one heartbeat period."""

from __future__ import annotations

import pytest

from kernel_protocol import KernelProtocol
from shoal.onboard.protocol import AlarmProtocol, Message, Mode

D_E1, D_E2 = 8.0, 10.0


@pytest.fixture(params=["reference", "batch"])
def make(request):
    return AlarmProtocol if request.param == "reference" else KernelProtocol


def step(agent, t, dist=(), inbox=()):
    return agent.step(t, list(dist), list(inbox), D_E1, D_E2)


def alarm(sender, origin, ts):
    return Message(sender, origin, ts, True)


def clear(sender, origin, ts):
    return Message(sender, origin, ts, False)


@pytest.mark.parametrize("late", [3.2, 3.7, 4.5])
def test_late_copies_after_expiry_stay_out(make, late):
    a = make(1)  # origin_expiry 3 s
    step(a, 0.0)
    step(a, 0.1, inbox=[alarm(5, 5, 1.0)])
    step(a, 0.6, inbox=[clear(6, 6, 0.55)])  # a second, older record moves the oldest receipt
    t = 0.6
    while t < late - 0.15:  # steps go on, so that expiry passes run in between
        t = round(t + 0.1, 10)
        step(a, t)
        assert t < 3.1 or a.mode == Mode.NORMAL  # expired by 3.1
    mode, out, events = step(a, late, inbox=[alarm(7, 5, 1.0)])
    assert mode == Mode.NORMAL
    assert [m for m in out if m.origin == 5] == []
    assert [e.kind for e in events if e.origin == 5] == ["discarded"]


def test_detection_and_a_forwarded_alarm_in_one_step(make):
    a = make(0)
    step(a, 0.0)
    mode, out, events = step(a, 0.1, dist=[5.0], inbox=[alarm(4, 4, 0.05)])
    assert mode == Mode.ACTIVE
    assert out == [alarm(0, 4, 0.05), alarm(0, 0, 0.1)]
    assert [e.kind for e in events] == ["stored"]


def test_detection_and_a_forwarded_clear_in_one_step(make):
    a = make(0)
    step(a, 0.0)
    assert step(a, 0.1, inbox=[alarm(4, 4, 0.05)])[0] == Mode.PASSIVE
    mode, out, events = step(a, 0.2, dist=[5.0], inbox=[clear(4, 4, 0.15)])
    assert mode == Mode.ACTIVE
    assert out == [clear(0, 4, 0.15), alarm(0, 0, 0.2)]
    assert [e.kind for e in events] == ["cleared"]


def test_second_activation_within_a_heartbeat_period_alarms_at_once(make):
    a = make(0)
    step(a, 0.0)
    assert step(a, 0.1, dist=[5.0])[1] == [alarm(0, 0, 0.1)]
    mode, out, _ = step(a, 0.3, dist=[])
    assert mode == Mode.NORMAL and out == [clear(0, 0, 0.3)]
    mode, out, _ = step(a, 0.5, dist=[6.0])  # 0.4 s after the first alarm
    assert mode == Mode.ACTIVE
    assert out == [alarm(0, 0, 0.5)]
