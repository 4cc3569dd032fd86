"""The batch engine: every agent's onboard controller in one compiled step over arrays.

:class:`BatchController` does for all N agents at once what N
:class:`~shoal.controller.SwarmController` s do one by one (the reference path, which stays
the specification). Its modules mirror the reference one to one, so the two can be read side
by side:

=================================  ==============================================
reference                          batch
=================================  ==============================================
:mod:`shoal.controller`            :mod:`shoal.batch.engine` (:class:`BatchController`)
``controller.mode_forces``         :func:`shoal.batch.forces.mode_forces`
:mod:`shoal.protocol`              :mod:`shoal.batch.protocol`
``AlarmProtocol.records``          :mod:`shoal.batch.tables`
:mod:`shoal.estimation`            :mod:`shoal.batch.estimation`
=================================  ==============================================

Shared with the reference, not rewritten: the equations (:mod:`shoal.equations`) and the
filter arithmetic (:func:`shoal.estimation.kf_track`). Re-expressed over arrays and shown
equal to the reference by the tests: the filter bank, the protocol rules, the per-mode
composition of the forces.

Like the reference, it is onboard code: its inputs and outputs are the types of
:mod:`shoal.boundary`, and it imports nothing of the world (sensing, radio, physics; see
:mod:`shoal.simulate`).
"""

from shoal.batch.engine import BatchController
from shoal.boundary import EVENT_KINDS, Decision, ProtocolEvents

__all__ = ["EVENT_KINDS", "BatchController", "Decision", "ProtocolEvents"]
