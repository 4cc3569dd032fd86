name: enlarged-detection
description: >
  Baseline of the paper's section 5.3: evasion off, the interferer detected at twice the
  range (24 m) and repelled by its own, strengthened separation set, as a static obstacle in
  Petracek et al. (2020): the repulsion starts where the interferer is detected (d_max + l =
  24 m) with a weak quadratic tail, and its steep branch acts up to 4 m, stronger than the
  agents' own set from 2.55 m out (whose reach ends at 3.5 m). Calibration:
  docs/calibration.md.
seed: 0
duration: 60.0
dimensions: 2
params:
  # the paper's own protocol rules: a stored name is not forwarded, no heartbeat, no
  # expiry (docs/protocol.md, "Rule sets")
  protocol:
    rules: paper
swarm:
  positions:
    - [0.0, 0.0, 3.0]
    - [3.0, 0.0, 3.0]
    - [1.5, 2.6, 3.0]
  vehicle:
    model: tracker
    max_speed: 2.0
    max_acceleration: 2.0
controller:
  # the paper's model (controller.preset: paper), pinned: the mean over the neighbours, no
  # acceleration budget, no braking (docs/evasion-at-scale.md: the options beside it)
  preset: paper
  separation_aggregation: mean
  separation_priority: null
  # neighbour velocity filter tuned for UVDAR's range errors: a smaller process noise than
  # the default (4 m^2 s^-3) keeps the 10 % range noise out of the velocity estimates
  # (docs/calibration.md)
  estimator:
    process_noise: 0.5
  evasion: false
  interferer_as_obstacle: true
  obstacle_separation:
    d_max: 23.0   # p_S where the repulsion ends: l + d_max = 24 m, the detection range
    d_s: 3.0      # the steep branch below p_S = 3 m (4 m centre to centre)
    k1: 0.0005    # the tail: 0.2 at 4 m, 0.07 at 12 m, 0 at 24 m
    k2: 60.0      # the steep branch: 60 (p^-1/2 - d_s^-1/2) + 0.2
sensing:
  # The paper's Gazebo runs and real flight localise neighbours and interferer with UVDAR
  # (docs/uvdar.md); the ideal sensor: --set 'sensing.neighbors.uvdar=null' --set
  # 'sensing.interferers.uvdar=null'.
  neighbors:
    uvdar: {}
  interferers:
    range: 24.0
    uvdar: {}
interferers:
  - strategy: waypoints
    start: [-40.0, 1.0, 3.0]
    waypoints: [[12.0, 1.0, 3.0]]
    speed: 1.8
