"""How UVDAR's pipeline delays the detection of an approaching interferer, stage by stage.

    python scripts/detection_latency.py [--trials 2000] [--seed 0]

An interferer closes in on an observer at 1.8 m/s (0.9 v_max) from 12 m, head-on; the
observer's controller reacts at the first control step (10 Hz) at which what it receives puts
the interferer inside d_E1 = 8 m. The delay is that step minus the first step at which the
true distance is inside d_E1 (one observer's t_ds). The readings carry the calibrated errors
(the public UVDAR simulator's spread: 4.47 % / 8.94 % of the distance along the line of sight
with three / two markers, 5.4 mrad across), each stage is switched on in turn:

* ``raw``: the readings themselves, identified after ``decode_time`` (0.3 s);
* ``filter``: UVDAR's constant-position Kalman filter (``uvdar.filter``, 10 validation updates);
* ``filter + match level``: the same with UVDAR's match-level weighting (``match_level``);
* ``+ transport``: one control step between the filter's output and the controller (two
  unsynchronised 10 Hz stages, the filter's output timer and the controller's loop, each
  waiting 0.05 s on average).

Printed per stage: the noise-free delay (the filter's lag alone), then over ``--trials`` noisy
approaches the mean and standard deviation of the delay, the share of trials with a delay
> 0, and the same for the first of three observers (the paper's swarm: the reaction is the
first member's; three independent observers at the same distance, a bound on the early side).
docs/uvdar.md ("Detection latency") records the result.
"""

from __future__ import annotations

import argparse

import numpy as np

from shoal.world.sensors import UvdarFilterConfig, UvdarTracks
from shoal.world.sensors.uvdar import UvdarError, UvdarErrorConfig

DT, SPEED, START, D_E1 = 0.1, 1.8, 12.0, 8.0
DECODE_STEPS = 3  # decode_time 0.3 s: reported from the 4th step of sighting
ERRORS = UvdarErrorConfig(range_fraction=0.0447, range_fraction_two=0.0894, bearing_std=0.0054)


def delays(
    stage: str, three: bool, trials: int, rng: np.random.Generator, noise: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Per trial, the delay (s) of the first received distance inside d_E1 after the true
    crossing (negative: before it), for one observer, and the lag (s) of what it receives at
    the crossing: (received - true distance) / closing speed."""
    steps = int((START - 2.0) / (SPEED * DT))
    truth = START - SPEED * DT * np.arange(steps)
    crossing = int(np.argmax(truth < D_E1))
    err = UvdarError(ERRORS, planar=True)
    filtered = stage != "raw"
    transport = 1 if stage.endswith("transport") else 0
    out, lag = np.empty(trials), np.empty(trials)
    for t in range(trials):
        tracks = (
            UvdarTracks(UvdarFilterConfig(match_level="match" in stage), ERRORS, DT)
            if filtered
            else None
        )
        received = []
        for k in range(steps):
            rel = np.array([[truth[k], 0.0, 0.0]])
            reading = err.apply_markers(rel, np.array([three]), rng) if noise else rel.copy()
            if k < DECODE_STEPS:  # not identified yet: nothing reported
                received.append(np.inf)
                continue
            if tracks is None:
                received.append(float(np.linalg.norm(reading[0])))
                continue
            _, _, est = tracks.step(
                np.zeros(1, dtype=np.intp), np.zeros(1, dtype=np.intp), reading,
                np.array([three]), np.zeros((1, 3)), 1,
            )  # fmt: skip
            received.append(float(np.linalg.norm(est[0])) if len(est) else np.inf)
        seen = np.array([np.inf] * transport + received[: steps - transport])
        out[t] = (int(np.argmax(seen < D_E1)) - crossing) * DT
        lag[t] = (seen[crossing] - truth[crossing]) / SPEED
    return out, lag


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    stages = ("raw", "filter", "filter + match level", "filter + match level + transport")
    print(f"{'stage':34s} {'markers':7s} {'lag':>6s} {'mean':>6s} {'std':>5s} {'> 0':>5s}"
          f" | first of 3: {'mean':>6s} {'std':>5s} {'> 0':>5s}")  # fmt: skip
    for three in (True, False):
        for stage in stages:
            lag = delays(stage, three, 1, rng, noise=False)[1][0]
            one = delays(stage, three, args.trials, rng)[0]
            first = one[: len(one) // 3 * 3].reshape(-1, 3).min(axis=1)
            print(
                f"{stage:34s} {'three' if three else 'two':7s} {lag:6.2f} {one.mean():6.2f} "
                f"{one.std():5.2f} {(one > 0).mean():5.2f} |             {first.mean():6.2f} "
                f"{first.std():5.2f} {(first > 0).mean():5.2f}"
            )


if __name__ == "__main__":
    main()
