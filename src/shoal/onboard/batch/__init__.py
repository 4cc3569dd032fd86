"""The batch engine: every agent's onboard controller in one compiled step over arrays.

:class:`BatchController` does for all N agents at once what N
:class:`~shoal.onboard.controller.SwarmController` s do one by one (the reference path, which stays
the specification). Its modules mirror the reference one to one, so the two can be read side
by side:

=================================  ==============================================
reference                          batch
=================================  ==============================================
:mod:`shoal.onboard.controller`            :mod:`shoal.onboard.batch.engine`
(:class:`BatchController`) ``controller.mode_forces``
:func:`shoal.onboard.batch.forces.mode_forces`
:mod:`shoal.onboard.protocol`              :mod:`shoal.onboard.batch.protocol`
``AlarmProtocol.records``          :mod:`shoal.onboard.batch.tables`
:mod:`shoal.onboard.estimation`            :mod:`shoal.onboard.batch.estimation`
=================================  ==============================================

Shared with the reference, not rewritten: the equations (:mod:`shoal.onboard.equations`) and the
filter arithmetic (:func:`shoal.onboard.estimation.kf_track`). Re-expressed over arrays and shown
equal to the reference by the tests: the filter bank, the protocol rules, the per-mode
composition of the forces.

Like the reference, it is onboard code: its inputs and outputs are the types of
:mod:`shoal.boundary`, and it imports nothing of the world (sensing, radio, physics; see
:mod:`shoal.sim.simulate`).
"""

from shoal.boundary import EVENT_KINDS, Decision, ProtocolEvents
from shoal.onboard.batch.engine import BatchController

__all__ = ["EVENT_KINDS", "BatchController", "Decision", "ProtocolEvents"]
