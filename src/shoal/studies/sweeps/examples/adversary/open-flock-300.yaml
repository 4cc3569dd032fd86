name: open-flock-300
description: >
  The worst pair of interferers for open-flock at N = 300 (as shipped: the scale-barrier
  preset and UVDAR-like sensing):
  pursue_nearest, intercept or a pincer from any two directions at up to 90 % of the swarm's
  top speed, 30 s runs; the search drives down the mean closest approach minus l over 2 seeds
  and the worst is flown on 4 held-out seeds beside pursue_nearest and intercept.
scenario: open-flock
set:
  - swarm.n=300
  - duration=30
  - record.events=false
interferers: 2
space:
  strategies: [pursue_nearest, intercept, pincer]
  bearing: {low: -180.0, high: 180.0}
  distance: 70.0
  speed_ratio: {low: 0.5, high: 0.9}
  standoff: {low: 3.0, high: 20.0}
  close_time: {low: 0.0, high: 15.0}
requirement: approach
statistic: mean
seeds: 2
held_out: {first: 1000000, count: 4}
compare:
  strategies: [pursue_nearest, intercept]
  start: [-70.0, 0.0, 0.0]
searcher: tpe
budget: 16
