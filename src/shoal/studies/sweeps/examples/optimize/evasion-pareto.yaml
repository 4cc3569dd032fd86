name: evasion-pareto
description: >
  The trade-off between the closest swarm-interferer approach and fragmentation on the
  paper's 3-UAV evasion case (the scenario's UVDAR sensing, 20 % message loss), chased by a
  pursuing interferer at 90 % of the swarm's top speed: the escape gain k_E and the Passive
  gain, Optuna's multi-objective TPE. Evaluation 0 is shoal's defaults (k_E = 16, calibrated
  against the paper's figures, and a Passive gain of 2; the paper gives no Passive values),
  the star on the front's figure; the paper's published k_E = 11 is evaluated on the same
  seeds and marked beside it.
scenario: evasion
set:
  - radio.drop_probability=0.2
  - 'interferers.0={"strategy": "pursue_nearest", "frame": "swarm", "start": [-40.0, 1.0, 0.0], "speed_ratio": 0.9, "stop_time": 45.0}'
parameters:
  - {path: escape.k, low: 2.0, high: 60.0}
  - {path: passive.gain, low: 0.5, high: 6.0}
objectives:
  - {metric: min_interferer_distance, statistic: mean, goal: maximize}
  - {metric: max_groups, statistic: mean, goal: minimize}
searcher: tpe
seeds: 8
budget: 40
marks:                           # evaluated on the same seeds, marked on the figure
  - label: "the paper's k_E = 11 (Passive gain 2)"
    values: {escape.k: 11.0}
