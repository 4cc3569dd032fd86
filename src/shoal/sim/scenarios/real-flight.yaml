name: real-flight
description: >
  The paper's real-world experiment (section 5.5): three UAVs flocking at one altitude are
  approached and then chased for 176 s by a fourth UAV that pursues the nearest of them at
  90 % of their top speed; then the chase stops.
seed: 0
duration: 220.0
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
  settle: 20.0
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
  # the alarms share the detected interferer's position in a common GNSS frame, as in the
  # paper's flight (recorded in shared.parquet; the swarm rules do not use it)
  gnss: {}
interferers:
  - strategy: pursue_nearest
    frame: swarm
    start: [-30.0, 0.0, 0.0]
    speed_ratio: 0.9
    start_time: 0.0
    stop_time: 186.7  # about 176 s after the first detection (t_d 10.7 s over seeds 0-7)
