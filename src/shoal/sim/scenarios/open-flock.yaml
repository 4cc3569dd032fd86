name: open-flock
description: >
  A flock of N agents (set it with --set swarm.n=...) in open space, chased by one interferer
  that pursues the nearest agent at 90 % of the swarm's top speed. Evasion on. The interferer
  starts 60 m beyond the farthest agent on the swarm's -x side, so outside the swarm for any N.
  The flock starts settled: hovering on a square lattice at 3.4 m, next to the pair equilibrium
  l + d_min = 3.5 m, so without an interferer it stays one group at N = 1,000 to 10,000
  (docs/evasion-at-scale.md; the random disc start of earlier versions: generator.kind=disc).
  Safe at scale by default: the `scale-barrier` model preset (speed-dependent spacing, an
  acceleration budget that keeps escape first, and the barrier safety filter) and UVDAR-like
  sensing; the paper's model: --set controller.preset=paper.
seed: 0
duration: 60.0
dimensions: 2
swarm:
  n: 100
  generator:
    kind: lattice
    spacing: 3.4
    center: [0.0, 0.0, 3.0]
  vehicle:
    model: tracker
    max_speed: 2.0
    max_acceleration: 2.0
controller:
  # the model measured best at keeping large swarms out of contact (docs/evasion-at-scale.md); the
  # paper's model: preset: paper
  # (`scale`) and the barrier safety filter on the final command, with its two guards against
  # the UVDAR-like velocity estimates: no collision on any must-show seed at N = 1,000 to
  # 10,000 (docs/evasion-at-scale.md, "A safety filter"); without the filter: preset: scale
  preset: scale-barrier
  # neighbour velocity filter tuned for UVDAR's range errors (docs/calibration.md)
  estimator:
    process_noise: 0.5
sensing:
  # UVDAR-like relative localisation of neighbours and interferer (docs/uvdar.md); the ideal
  # sensor: --set 'sensing.neighbors.uvdar=null' --set 'sensing.interferers.uvdar=null'
  neighbors:
    uvdar: {}
  interferers:
    range: 12.0
    uvdar: {}
interferers:
  - strategy: pursue_nearest
    frame: swarm
    start: [-1.0, 0.0, 0.0]
    outside: 60.0
    speed_ratio: 0.9
