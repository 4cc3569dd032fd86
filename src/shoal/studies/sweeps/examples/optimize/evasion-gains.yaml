name: evasion-gains
description: >
  Tune the escape gain k_E and the Passive gain on the paper's 3-UAV evasion case, chased by a
  pursuing interferer at 95 % of the swarm's top speed, with the scenario's UVDAR sensing:
  maximise the 5th percentile over the seeds of the closest swarm-interferer approach,
  penalising collisions and a split swarm.
scenario: evasion
set:
  - 'interferers.0={"strategy": "pursue_nearest", "frame": "swarm", "start": [-40.0, 1.0, 0.0], "speed_ratio": 0.95, "stop_time": 45.0}'
parameters:
  - {path: escape.k, low: 4.0, high: 40.0}
  - {path: passive.gain, low: 1.0, high: 5.0}
objective:
  metric: min_interferer_distance
  statistic: p5
  goal: maximize
  penalties:
    - {metric: collisions, weight: 5.0}
    - {metric: max_groups, above: 1, weight: 2.0}
seeds: 16
budget: 31
popsize: 6
