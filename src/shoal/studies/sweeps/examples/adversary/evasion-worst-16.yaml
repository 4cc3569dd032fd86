name: evasion-worst-16
description: >
  The worst single chaser for the paper's 3-UAV evasion case with the scenario's UVDAR
  sensing and 20 % message loss: pursue_nearest or intercept from any direction 25-45 m out,
  starting within 10 s, at up to 90 % of the swarm's top speed; CMA-ES drives down the mean
  closest approach to any UAV minus the safety distance l over 16 seeds (48 evaluations);
  the worst found is then flown on 50 held-out seeds beside pursue_nearest and intercept.
scenario: evasion
set:
  - radio.drop_probability=0.2
interferers: 1
space:
  strategies: [pursue_nearest, intercept]
  bearing: {low: -180.0, high: 180.0}
  distance: {low: 25.0, high: 45.0}
  speed_ratio: {low: 0.5, high: 0.9}
  start_time: {low: 0.0, high: 10.0}
  stop_time: 45.0
  waypoints: 2
  waypoint_radius: {low: 0.0, high: 15.0}
requirement: approach
statistic: mean
seeds: 16
held_out: {first: 1000000, count: 50}
compare:
  strategies: [pursue_nearest, intercept]
  start: [-40.0, 1.0, 0.0]
searcher: cma
budget: 48
popsize: 8
