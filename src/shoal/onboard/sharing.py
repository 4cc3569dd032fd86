"""Where the interferer is: the position an alarm shares in the common (GNSS) frame.

In the paper's real flight "the swarm UAVs need a common global frame" to share the position
of the detected interferer, "provided by the GNSS module". When an agent's perception carries
its GNSS-like fix (``Perception.gnss_position``, scenarios with ``sensing.gnss``), its
messages say where the interferer is:

* its own alarm (``origin == sender``, ``present``) carries ``fix + p_r``, ``p_r`` the
  relative position of the nearest interferer its sensing reports now (none reported: the
  alarm carries nothing);
* a forwarded alarm carries what the copy it forwards carried (the first delivered message of
  the same origin, timestamp and kind), so every hop repeats the origin's measurement;
* a clear carries nothing.

The position is recorded (``shared.parquet``) and does not enter the swarm rules: the paper
uses it to share the detection, its forces run on relative localisation only. Both engines
call the functions here, so they share the same positions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from shoal.boundary import Inbox, Message, MessageBatch

__all__ = ["alarm_position", "share", "share_batch"]


def alarm_position(
    gnss: NDArray[np.float64], interferer_rel: NDArray[np.float64]
) -> tuple[float, float, float] | None:
    """``gnss`` (3,) m plus the nearest row of ``interferer_rel`` (m, 3) m (the first on
    ties); None when ``m = 0``."""
    if len(interferer_rel) == 0:
        return None
    k = int(np.argmin(np.einsum("ij,ij->i", interferer_rel, interferer_rel)))
    p = np.asarray(gnss, dtype=float) + interferer_rel[k]
    return (float(p[0]), float(p[1]), float(p[2]))


def share(
    me: int,
    messages: list[Message],
    gnss: NDArray[np.float64],
    interferer_rel: NDArray[np.float64],
    inbox: list[Message],
) -> list[Message]:
    """Agent ``me``'s outgoing ``messages`` with the positions they share (module docstring);
    ``inbox`` in delivery order."""
    heard: dict[tuple[int, float, bool], tuple[float, float, float] | None] = {}
    for m in inbox:
        heard.setdefault((m.origin, m.timestamp, m.present), m.info)
    own = alarm_position(gnss, np.asarray(interferer_rel, dtype=float).reshape(-1, 3))
    out = []
    for m in messages:
        if not m.present:
            info = None
        elif m.origin == me:
            info = own
        else:
            info = heard.get((m.origin, m.timestamp, m.present))
        out.append(Message(m.sender, m.origin, m.timestamp, m.present, info))
    return out


def share_batch(
    messages: MessageBatch,
    gnss: NDArray[np.float64],
    interferer_start: NDArray[np.int64],
    interferer_rel: NDArray[np.float64],
    inbox: Inbox,
) -> MessageBatch:
    """:func:`share` for every agent at once: ``messages`` of all agents, ``gnss`` (N, 3) m,
    the interferer rows of agent ``j`` at ``interferer_start[j]:interferer_start[j + 1]`` of
    ``interferer_rel`` (Q, 3) m, and the ``inbox`` of all agents."""
    if not len(messages):
        return messages
    got = inbox.messages
    receivers = inbox.receivers()
    heard: dict[tuple[int, int, float, bool], tuple[float, float, float] | None] = {}
    for k in range(len(got)):
        key = (int(receivers[k]), int(got.origin[k]), float(got.timestamp[k]), bool(got.present[k]))
        heard.setdefault(key, got.info_of(k))
    info = np.full((len(messages), 3), np.nan)
    for k in range(len(messages)):
        s, o = int(messages.sender[k]), int(messages.origin[k])
        if not messages.present[k]:
            continue
        if o == s:
            rows = interferer_rel[interferer_start[s] : interferer_start[s + 1]]
            p = alarm_position(gnss[s], rows)
        else:
            p = heard.get((s, o, float(messages.timestamp[k]), True))
        if p is not None:
            info[k] = p
    return MessageBatch(
        messages.sender, messages.origin, messages.timestamp, messages.present, info
    )
