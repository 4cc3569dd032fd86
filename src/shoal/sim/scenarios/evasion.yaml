name: evasion
description: >
  The paper's Gazebo experiment with fast collective evasion (section 5.4): three UAVs flock
  at one altitude; one interferer flies at 90 % of their top speed straight through their
  position, then stops. Every UAV runs the Normal/Active/Passive modes and the alarm protocol.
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
  evasion: true
sensing:
  # The paper's Gazebo runs and real flight localise neighbours and interferer with UVDAR
  # (docs/uvdar.md); the ideal sensor: --set 'sensing.neighbors.uvdar=null' --set
  # 'sensing.interferers.uvdar=null'.
  neighbors:
    uvdar: {}
  interferers:
    range: 12.0
    uvdar: {}
interferers:
  - strategy: waypoints
    start: [-40.0, 1.0, 3.0]
    waypoints: [[12.0, 1.0, 3.0]]
    speed: 1.8
