name: no-evasion
description: >
  Baseline of the paper's section 5.2: the same three UAVs and interferer, evasion off; each
  UAV treats a detected interferer as a static obstacle in its Separation force, with the
  separation parameters it uses for its neighbours.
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
