import numpy as np
import pytest

from shoal.boundary import MessageBatch
from shoal.onboard.protocol import AlarmProtocol, Message
from shoal.world.radio import ArrayRadio, Radio, RadioConfig


def _chain(n, spacing=3.0):
    return np.column_stack([np.arange(n) * spacing, np.zeros(n), np.zeros(n)])


def test_delivery_after_latency_and_only_within_range():
    pos = _chain(3)
    radio = Radio(RadioConfig(range=4.0, latency=0.1), 3, 8.0, 0.1, np.random.default_rng(0))
    radio.send(0, pos, [Message(0, 0, 0.0, True)])
    assert radio.deliver(0).as_dict() == {}
    inbox = radio.deliver(1).as_dict()
    assert list(inbox) == [1]  # agent 2 is 6 m away, out of range
    assert inbox[1] == [Message(0, 0, 0.0, True)]


def test_zero_latency_still_costs_one_step():
    radio = Radio(RadioConfig(range=4.0, latency=0.0), 2, 8.0, 0.1, np.random.default_rng(0))
    assert radio.delay == 1
    radio.send(5, _chain(2), [Message(0, 0, 0.5, True)])
    assert radio.deliver(5).as_dict() == {}
    assert 1 in radio.deliver(6).as_dict()


def test_latency_rounds_up_to_control_steps():
    radio = Radio(RadioConfig(latency=0.25), 2, 8.0, 0.1, np.random.default_rng(0))
    assert radio.delay == 3


def test_drop_probability_drops_about_that_fraction():
    n = 200
    pos = np.zeros((n, 3))
    pos[:, 0] = np.linspace(0, 1, n)
    radio = Radio(RadioConfig(drop_probability=0.3), n, 8.0, 0.1, np.random.default_rng(1))
    radio.send(0, pos, [Message(0, 0, 0.0, True)])
    got = sum(len(v) for v in radio.deliver(1).as_dict().values())
    assert radio.dropped + got == n - 1
    assert 0.2 < radio.dropped / (n - 1) < 0.4


def test_alarm_reaches_agent_k_after_k_deliveries_on_a_frozen_chain():
    n = 8
    pos = _chain(n)
    radio = Radio(RadioConfig(range=3.5), n, 8.0, 0.1, np.random.default_rng(0))
    agents = [AlarmProtocol(k) for k in range(n)]
    first_alarmed = {}
    for step in range(n + 3):
        t = step * 0.1
        inbox = radio.deliver(step).as_dict()
        out = []
        for k, a in enumerate(agents):
            dist = [2.0] if (k == 0 and step >= 1) else []
            mode, msgs, _ = a.step(t, dist, inbox.get(k, []), 8.0, 10.0)
            if mode != 0 and k not in first_alarmed:
                first_alarmed[k] = step
            out.extend(msgs)
        radio.send(step, pos, out)
    assert first_alarmed[0] == 1
    for k in range(1, n):
        assert first_alarmed[k] - first_alarmed[0] == k


def test_bandwidth_serialises_messages_of_one_sender():
    cfg = RadioConfig(range=5.0, latency=0.1, bandwidth_bps=0.5)
    n = 2
    radio = Radio(cfg, n, 8.0, 0.1, np.random.default_rng(0))
    bits = cfg.bits_per_message(n)
    assert bits == 1 + 16 + 1  # origin id (1 bit for 2 agents), timestamp, present
    radio.send(0, _chain(n), [Message(0, 0, 0.0, True), Message(0, 1, 0.0, True)])
    arrivals = []
    for step in range(800):
        for m in radio.deliver(step).as_dict().get(1, []):
            arrivals.append((step, m.origin))
    # first message takes 36 s at 0.5 bit/s, the second queues behind it
    assert arrivals == [(360, 0), (720, 1)]


def test_message_bits_grow_with_log2_n():
    cfg = RadioConfig(sender_implicit=False)
    assert cfg.bits_per_message(50) == 6 * 2 + 16 + 1
    assert RadioConfig().bits_per_message(50) == 6 + 16 + 1


def test_array_radio_groups_copies_by_receiver_in_send_order_and_rejects_a_sender_not_an_agent():
    """ArrayRadio's delivery: every copy of a message for each neighbour of its sender, grouped
    by receiver, each receiver's copies in send order; a message whose sender is not an agent
    id (negative, or N and above) is refused by the send with a ValueError."""
    pos = np.array([[0.0, 0, 0], [3.0, 0, 0], [9.0, 0, 0], [50.0, 0, 0]])  # 0-1, 1-2 in range
    radio = ArrayRadio(RadioConfig(), 4, 8.0, 0.1, np.random.default_rng(0))
    batch = MessageBatch(
        np.array([1, 0, 2, 1]), np.array([1, 0, 2, 3]), np.array([0.5, 1.0, 1.5, 2.0]),
        np.array([True, False, True, False]),
    )  # fmt: skip
    radio.send(0, pos, batch)
    inbox = radio.deliver(1)
    assert inbox.start.tolist() == [0, 2, 4, 6, 6]
    got = {r: [(m.sender, m.timestamp) for m in ms] for r, ms in inbox.as_dict().items()}
    assert got == {
        0: [(1, 0.5), (1, 2.0)], 1: [(0, 1.0), (2, 1.5)], 2: [(1, 0.5), (1, 2.0)],
    }  # fmt: skip
    reference = Radio(RadioConfig(), 4, 8.0, 0.1, np.random.default_rng(0))
    reference.send(0, pos, batch)
    assert reference.deliver(1).as_dict() == inbox.as_dict()
    for sender in (-1, 4, 7):
        bad = MessageBatch(np.array([0, sender]), np.array([0, 0]), np.array([0.5, 0.5]),
                           np.array([True, True]))  # fmt: skip
        with pytest.raises(ValueError, match="sender is not an agent id"):
            radio.send(1, pos, bad)
