"""A GNSS-like position fix for every agent: the common frame of shared interferer positions.

In the paper's real flight the UAVs shared the position of a detected interferer, which needs
a common frame: "This was provided by the GNSS module." The swarm rules never use it (they run
on relative localisation only); it exists so that an alarm can say *where* the interferer is.

Model (world side: it reads the true positions), per agent ``j`` and control step ``k``::

    fix_j(k) = p_j(k) + b_j(k) + w_j(k)
    b_j(k+1) = a b_j(k) + sqrt(1 - a^2) bias_std n_j(k),     a = exp(-dt / bias_time)

a slowly wandering bias ``b`` (a first-order Gauss-Markov process of standard deviation
``bias_std`` and correlation time ``bias_time``: the error of a standalone receiver, which
drifts over tens of seconds to minutes) plus white noise ``w`` of standard deviation
``noise_std``. The bias starts from its stationary distribution. In 2-D scenarios the error is
horizontal. The defaults (1.5 m, 60 s, 0.2 m) are shoal's assumptions for a single-frequency
receiver without RTK corrections, not numbers from the paper.

Draws per step (the GNSS generator, its own stream of the scenario seed): ``w`` (N, 3), then
``n`` (N, 3); the initial bias (N, 3) at construction.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from pydantic import Field

from shoal.config import ConfigModel

__all__ = ["Gnss", "GnssConfig"]


class GnssConfig(ConfigModel):
    """The GNSS-like fix (module docstring)."""

    bias_std: float = Field(
        1.5, ge=0, le=1000.0, description="standard deviation of the slowly varying bias [m]"
    )
    bias_time: float = Field(
        60.0, gt=0, le=86_400.0, description="correlation time of the bias [s]"
    )
    noise_std: float = Field(
        0.2, ge=0, le=1000.0, description="standard deviation of the white noise of a fix [m]"
    )


class Gnss:
    """Every agent's GNSS-like fix; call :meth:`fix` once per control step.

    Parameters
    ----------
    config : GnssConfig
        Error model.
    n_agents : int
        N.
    control_period : float
        Time between two fixes, s.
    rng : numpy.random.Generator
        The GNSS stream.
    planar : bool
        2-D scenario: the error stays horizontal.
    """

    def __init__(
        self,
        config: GnssConfig,
        n_agents: int,
        control_period: float,
        rng: np.random.Generator,
        planar: bool,
    ) -> None:
        self.config = config
        self.rng = rng
        self.planar = planar
        self.a = math.exp(-control_period / config.bias_time)
        self.bias = self._flat(config.bias_std * rng.standard_normal((n_agents, 3)))

    def _flat(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        if self.planar:
            v[:, 2] = 0.0
        return v

    def fix(self, positions: NDArray[np.float64]) -> NDArray[np.float64]:
        """The fixes now, (N, 3) m, from the true ``positions`` (N, 3) m; then the bias moves
        on one step."""
        cfg = self.config
        n = len(positions)
        noise = self._flat(cfg.noise_std * self.rng.standard_normal((n, 3)))
        out = positions + self.bias + noise
        step = self._flat(self.rng.standard_normal((n, 3)))
        self.bias = self.a * self.bias + math.sqrt(1.0 - self.a**2) * cfg.bias_std * step
        return out
