"""Learning environments on shoal's world (the ``learn`` extra: gymnasium, pettingzoo).

* :class:`InterfererEnv` (Gymnasium ``Env``): the learner is an interferer. It observes the
  swarm as a pursuer could, the K nearest agents' positions and velocities relative to it
  (padded or truncated), and commands a velocity within its speed bound; its reward is the
  decrease of its closest approach to any agent (the episode's return is the adversary
  objective of :mod:`shoal.studies.sweeps.adversary`, the closest approach's drop from the start).
* :class:`InterfererVectorEnv` (Gymnasium ``VectorEnv``): R such environments as replicas of
  one simulation (:class:`EnsembleReplicas`, one :class:`shoal.sim.simulate.Simulation` of R
  replicas), or as R single simulations (:class:`LoopReplicas`); :class:`Replicas` is the
  seam between the environment and the engine that steps the replicas.
* :class:`SwarmParallelEnv` (PettingZoo ``ParallelEnv``): every UAV is an agent; it observes
  exactly what its onboard controller receives (odometry, ``Perception`` and inbox, as
  padded arrays) and acts with an additive correction to the paper controller's desired
  position, or with the desired position itself. :func:`policy_controller` turns a policy of
  that observation into an onboard controller factory for ``shoal run --controller``.

Episodes end on a capture (an interferer within the capture radius of an agent), a collision
(two agents closer than twice the body radius) or at the scenario's duration (truncation).
Seeding follows Gymnasium: ``reset(seed=s)`` seeds the environment's generator, from which
each episode's scenario seed is drawn; the same seed gives the same episode.
"""

from __future__ import annotations

try:
    import gymnasium  # noqa: F401
except ImportError as err:  # pragma: no cover - the extra missing
    raise ImportError(
        f"shoal.studies.envs needs the learn extra: pip install 'shoal[learn]' ({err})"
    ) from None

from shoal.studies.envs.interferer import (
    EnsembleReplicas,
    InterfererEnv,
    InterfererVectorEnv,
    LoopReplicas,
    Replicas,
    nearest_view,
)
from shoal.studies.envs.swarm import (
    CorrectedController,
    LinearPolicy,
    SwarmParallelEnv,
    perception_arrays,
    policy_controller,
)

__all__ = [
    "CorrectedController",
    "EnsembleReplicas",
    "InterfererEnv",
    "InterfererVectorEnv",
    "LinearPolicy",
    "LoopReplicas",
    "Replicas",
    "SwarmParallelEnv",
    "nearest_view",
    "perception_arrays",
    "policy_controller",
]
